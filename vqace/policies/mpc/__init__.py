"""Sampling MPC planners as TorchRL policies: MuJoCo MPC's predictive sampling and the paper's latent sampling."""

from vqace.policies.mpc.config import LatentSamplingConfig, PlannerConfig, PredictiveSamplingConfig
from vqace.policies.mpc.latent_sampling import LatentSampling
from vqace.policies.mpc.predictive_sampling import PredictiveSampling

__all__ = ["LatentSampling", "LatentSamplingConfig", "PlannerConfig", "PredictiveSampling", "PredictiveSamplingConfig"]
