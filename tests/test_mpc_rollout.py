"""The planners as TorchRL policies: env.rollout, the Collector, per-env plans that start over at a reset,
the compute-penalty protocol."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv

from vqace import keys as K
from vqace.envs import make_env
from vqace.errors import InputError
from vqace.policies.mpc import LatentSampling, LatentSamplingConfig, PredictiveSampling, PredictiveSamplingConfig
from vqace.policies.vqace import VQACEConfig, VQACETokenizer

TASK = "ball_rolling"
FAST = dict(task=TASK, num_samples=3, horizon=0.04, nthread=1)  # 2-step horizon


def spline_planner(**kw):
    return PredictiveSampling(PredictiveSamplingConfig(**dict(FAST, **kw)))


def latent_planner(**kw):
    torch.manual_seed(0)
    return LatentSampling(LatentSamplingConfig(**dict(FAST, **kw)), tokenizer=VQACETokenizer(VQACEConfig.small()))


@pytest.mark.parametrize("make", [spline_planner, latent_planner])
def test_env_rollout_with_a_planner(make):
    env = make_env(TASK, num_envs=2, seed=0, emit_state=True)
    planner = make()
    td = env.rollout(3, policy=planner)
    assert td.batch_size == (2, 3)
    assert td[K.ACTION].shape == (2, 3, env.nu)
    assert torch.isfinite(td[K.MPC_COST]).all() and (td[K.MPC_PLANNING_MS] > 0).all()
    assert td[K.MPC_REPLANNED].all()
    if isinstance(planner, LatentSampling):
        assert td[K.MPC_TOKENS].shape == (2, 3, planner.num_tokens)
    low, high = env.action_spec.space.low[:, None], env.action_spec.space.high[:, None]
    assert (td[K.ACTION] >= low).all() and (td[K.ACTION] <= high).all()
    planner.close()
    env.close()


def test_without_sim_state_the_planner_says_how_to_get_it():
    env = make_env(TASK, num_envs=1, seed=0)
    with pytest.raises(InputError, match="emit_state=True"):
        spline_planner()(env.reset())


def test_collector_runs_and_plans_start_over_at_resets():
    env = TransformedEnv(make_env(TASK, num_envs=2, seed=0, emit_state=True, max_episode_steps=3), InitTracker())
    planner = spline_planner()
    collector = Collector(env, planner, frames_per_batch=8, total_frames=16)
    probe = planner.episode_starts  # the collector runs the policy once on a reset while it builds its buffers
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].batch_size == (2, 4)
    # 8 steps per env, episodes of 3 steps: starts at steps 0, 3, 6 of each env
    assert planner.episode_starts - probe == 2 * 3
    assert sum(int(b["is_init"].sum()) for b in batches) == 2 * 3
    assert all(b[K.MPC_REPLANNED].all() for b in batches)


def test_reset_detected_from_sim_time_without_init_tracker():
    env = make_env(TASK, num_envs=1, seed=0, emit_state=True)
    planner = spline_planner(sigma=0.5)
    td = env.reset()
    for _ in range(3):
        td = env.step(planner(td))["next"]
    assert planner.episode_starts == 1
    td = env.reset()
    reset_ctrl = td[K.SIM_STATE][0, planner.env.ctrl_columns].numpy()
    planner(td)
    assert planner.episode_starts == 2
    # the new episode's nominal holds the reset controls, not the previous episode's plan
    np.testing.assert_allclose(planner.last_controls[0, 0], np.broadcast_to(reset_ctrl, (2, env.nu)), atol=1e-12)
    planner.close()


def test_is_init_marks_the_resets():
    env = make_env(TASK, num_envs=2, seed=0, emit_state=True)
    planner = spline_planner()
    td = env.step(planner(env.reset()))["next"]
    td["is_init"] = torch.tensor([[True], [False]])
    planner(td)
    assert planner.episode_starts == 3  # two at the first call, then env 0


@pytest.mark.parametrize("make", [spline_planner, latent_planner])
def test_compute_penalty_executes_the_plan_between_iterations(make):
    env = make_env(TASK, num_envs=1, seed=0, emit_state=True)
    planner = make(compute_penalty=1e6)  # any iteration takes longer than the episode
    td = env.reset()
    td = env.rollout(4, policy=planner, tensordict=td, auto_reset=False)
    assert td[K.MPC_REPLANNED].flatten().tolist() == [True, False, False, False]
    assert planner.iterations == 1
    # the executed actions are the plan's controls at 0, 1, 2, 3 steps after it was made
    planner_actions = np.stack([planner.clip(planner._control(np.array([0]), np.array([j])))[0] for j in range(4)])
    np.testing.assert_allclose(td[K.ACTION][0].numpy(), planner_actions, atol=1e-6)
    planner.close()
    none = make(compute_penalty=0.0)
    td = env.rollout(3, policy=none)
    assert td[K.MPC_REPLANNED].all()  # max(1, round(0)) = 1 step per iteration
    none.close()


@pytest.mark.parametrize("make", [spline_planner, latent_planner])
def test_a_pickled_planner_builds_its_own_planning_model(make):
    import pickle

    planner = make()
    env = make_env(TASK, num_envs=1, seed=0, emit_state=True)
    td = env.reset()
    copy = pickle.loads(pickle.dumps(planner))  # what a multi-process collector sends to its workers
    assert copy._planning is None
    a = planner(td.clone())[K.ACTION]
    b = copy(td.clone())[K.ACTION]
    torch.testing.assert_close(a, b)  # same seed, same state: the same plan
    planner.close()
    copy.close()


@pytest.mark.slow  # starts two worker processes: about 30 s here
def test_multi_process_collector():
    import functools

    from torchrl.collectors import MultiSyncCollector

    make = functools.partial(make_env, TASK, num_envs=1, seed=0, emit_state=True, max_episode_steps=4)
    collector = MultiSyncCollector([make, make], spline_planner(), frames_per_batch=8, total_frames=16)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and all(torch.isfinite(b[K.ACTION]).all() for b in batches)
    assert all((b[K.MPC_PLANNING_MS] > 0).all() for b in batches)
