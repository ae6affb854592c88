"""Configuration dataclasses of the sampling planners; each validates itself and round-trips through JSON.

:class:`PredictiveSamplingConfig` is MuJoCo MPC's sampling planner (the paper's baseline);
:class:`LatentSamplingConfig` is the paper's latent-space planner (section III-C) over a VQ-ACE tokenizer, and
with a VAE tokenizer its continuous ablation. Both share :class:`PlannerConfig` (the task, the planning model,
the horizon, the protocol).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from vqace.errors import InputError, reject_unknown_fields
from vqace.policies.mpc.splines import INTERPOLATIONS

#: Ways the latent plan follows time, see :class:`LatentSamplingConfig`.
TIME_SHIFTS = ("slide", "reanchor")
#: How a sliding plan moves its tokens by one token period.
TOKEN_SHIFTS = ("auto", "roll", "encode")


def _fail(cls: type, name: str, what: str) -> None:
    raise InputError(f"{cls.__name__}.{name}: {what}")


@dataclass
class PlannerConfig:
    """What every sampling planner needs.

    Attributes:
        task: registry name of the task (the planner builds its own planning model of it).
        num_samples: N, candidates per iteration, the nominal included.
        horizon: planning horizon (s); a whole number of control periods.
        control_hz: control rate of the env the planner drives (its actions are held this long).
        planning_timestep: physics timestep of the planning model (s); ``None``: the task's own. MJPC plans at
            5-10 ms; the env keeps its own timestep.
        compute_penalty: protocol (b) of the paper: after an iteration that took ``t_plan`` the env advances
            ``max(1, round(R * t_plan / control period))`` steps on that plan before the next iteration.
            ``None``: protocol (a), one iteration per control step.
        nthread: threads of the batched rollouts (``None``: all cores).
        seed: seed of the candidate noise (``None``: random).
        env_kwargs: more keyword arguments of :func:`vqace.envs.make_env` for the planning model (e.g.
            ``hand_model``, ``cost_weights``); they must describe the same task as the env it drives.
    """

    task: str = "ball_rolling"
    num_samples: int = 40
    horizon: float = 1.0
    control_hz: float = 50.0
    planning_timestep: float | None = None
    compute_penalty: float | None = None
    nthread: int | None = None
    seed: int | None = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cls = type(self)
        if not isinstance(self.task, str) or not self.task:
            _fail(cls, "task", f"expected a task name, got {self.task!r}")
        if not isinstance(self.num_samples, int) or isinstance(self.num_samples, bool) or self.num_samples < 1:
            _fail(cls, "num_samples", f"expected an integer >= 1, got {self.num_samples!r}")
        for name in ("horizon", "control_hz"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
                _fail(cls, name, f"expected a number > 0, got {value!r}")
        steps = self.horizon * self.control_hz
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            _fail(cls, "horizon", f"{self.horizon} s is not a whole number of {1 / self.control_hz} s control periods")
        if self.planning_timestep is not None and not self.planning_timestep > 0:
            _fail(cls, "planning_timestep", f"expected a number > 0 or None, got {self.planning_timestep!r}")
        if self.compute_penalty is not None and not self.compute_penalty >= 0:
            _fail(cls, "compute_penalty", f"expected a number >= 0 or None, got {self.compute_penalty!r}")
        if self.nthread is not None and (not isinstance(self.nthread, int) or self.nthread < 1):
            _fail(cls, "nthread", f"expected an integer >= 1 or None, got {self.nthread!r}")
        if not isinstance(self.env_kwargs, dict):
            _fail(cls, "env_kwargs", f"expected a dict, got {type(self.env_kwargs).__name__}")
        for reserved in ("num_envs", "seed", "emit_state", "control_hz", "timestep"):
            if reserved in self.env_kwargs:
                _fail(cls, "env_kwargs", f"{reserved!r} is set by the planner (use the config field instead)")

    @property
    def horizon_steps(self) -> int:
        """H, control steps in the horizon."""
        return int(round(self.horizon * self.control_hz))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str | None = None):
        """Build from a dict (a parsed JSON / YAML file); an unknown field raises :class:`InputError` naming it."""
        where = where or cls.__name__
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping of config fields, got {type(data).__name__}")
        reject_unknown_fields(cls, data, where)
        try:
            return cls(**data)
        except InputError as exc:
            if where == cls.__name__:
                raise
            raise InputError(f"{where}: {exc}") from None


def _check_knots(cls: type, name: str, value: Any) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        _fail(cls, name, f"expected an integer >= 1, got {value!r}")


def _check_sigma(cls: type, name: str, value: Any) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not (value >= 0 and math.isfinite(value)):
        _fail(cls, name, f"expected a finite number >= 0, got {value!r}")


@dataclass
class PredictiveSamplingConfig(PlannerConfig):
    """MuJoCo MPC's predictive sampling (``mjpc/planners/sampling``): one spline per actuator.

    Attributes:
        num_knots: P, spline knots over the horizon (MJPC: ``sampling_spline_points``, 10).
        interpolation: ``zero``, ``linear`` or ``cubic`` (MJPC's default).
        sigma: noise scale: candidate knots get N(0, (sigma * 0.5 * ctrl range)^2) noise, clamped to the range
            (MJPC: ``sampling_exploration``, 0.1).
    """

    num_knots: int = 10
    interpolation: str = "cubic"
    sigma: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        cls = type(self)
        _check_knots(cls, "num_knots", self.num_knots)
        if self.interpolation not in INTERPOLATIONS:
            _fail(cls, "interpolation", f"expected one of {list(INTERPOLATIONS)}, got {self.interpolation!r}")
        _check_sigma(cls, "sigma", self.sigma)


@dataclass
class LatentSamplingConfig(PlannerConfig):
    """The paper's latent-space sampling: hand plan = tokens z + a noise spline theta, other DoF = splines.

    ``u_hand(t) = decode(q_a, z)(t - t_a) + s(t; theta)`` with ``q_a`` the hand position when the plan was
    anchored at time ``t_a``. A candidate replaces each token with probability ``flip_prob`` by a uniformly drawn
    code; its ``theta ~ N(theta, sigma^2)`` when its tokens equal the plan's, ``N(0, sigma^2)`` when they changed
    (the old offset belongs to the old tokens). With a VAE tokenizer the latents are continuous: every candidate
    gets ``z + N(0, latent_sigma^2)`` (each latent dimension is a spline with the m tokens as knots) and
    ``theta ~ N(theta, sigma^2)``. The wrist / arm actuators are planned as in predictive sampling.

    Attributes:
        tokenizer: a folder or hub id of a VQ-ACE tokenizer; ``None``: ``vqace.policies.vqace.REFERENCE``.
        flip_prob: p, probability that a candidate replaces one token.
        sigma: noise spline scale, as :attr:`PredictiveSamplingConfig.sigma` (a fraction of half the ctrl range).
        num_knots: knots of the hand's noise spline theta.
        interpolation: of theta and of the other DoF's splines.
        other_sigma: noise scale of the wrist / arm splines.
        other_knots: knots of the wrist / arm splines.
        latent_sigma: noise std of the continuous latents (VAE tokenizers only).
        time_shift: ``slide``: the plan keeps its anchor and moves along its decoded chunk (window decode
            ``[t - t_a, n)``) until a whole token period has passed, then slides its tokens by one period and
            re-anchors on the current ``q_t``; ``reanchor``: the chunk is re-decoded from the current ``q_t``
            every iteration (the plan starts over at each step). See docs/mpc.md.
        token_shift: how ``slide`` moves the tokens by a period: ``roll`` (drop the first, repeat the last:
            meaningful for a causal encoder, whose token k stands for time k n / m), ``encode`` (encode the
            shifted decoded chunk from the current ``q_t``: any tokenizer), ``auto`` (``roll`` if
            ``encoder_causal`` else ``encode``).
    """

    tokenizer: str | None = None
    flip_prob: float = 0.1
    sigma: float = 0.05
    num_knots: int = 4
    interpolation: str = "cubic"
    other_sigma: float = 0.1
    other_knots: int = 10
    latent_sigma: float = 0.3
    time_shift: str = "slide"
    token_shift: str = "auto"

    def __post_init__(self) -> None:
        super().__post_init__()
        cls = type(self)
        if not (isinstance(self.flip_prob, (int, float)) and 0.0 <= self.flip_prob <= 1.0):
            _fail(cls, "flip_prob", f"expected a probability in [0, 1], got {self.flip_prob!r}")
        for name in ("sigma", "other_sigma", "latent_sigma"):
            _check_sigma(cls, name, getattr(self, name))
        for name in ("num_knots", "other_knots"):
            _check_knots(cls, name, getattr(self, name))
        if self.interpolation not in INTERPOLATIONS:
            _fail(cls, "interpolation", f"expected one of {list(INTERPOLATIONS)}, got {self.interpolation!r}")
        if self.time_shift not in TIME_SHIFTS:
            _fail(cls, "time_shift", f"expected one of {list(TIME_SHIFTS)}, got {self.time_shift!r}")
        if self.token_shift not in TOKEN_SHIFTS:
            _fail(cls, "token_shift", f"expected one of {list(TOKEN_SHIFTS)}, got {self.token_shift!r}")
        if self.tokenizer is not None and not isinstance(self.tokenizer, str):
            self.tokenizer = str(self.tokenizer)
