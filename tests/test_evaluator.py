"""The batched open-loop evaluator against a slow reference loop (one MjData, mj_step, Python loops)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from vqace import keys as K
from vqace.envs import available_tasks, make_env
from vqace.envs.base import Physics
from vqace.envs.evaluator import OpenLoopEvaluator
from vqace.errors import InputError


def _reference(env, state: np.ndarray, controls: np.ndarray, goal: np.ndarray):
    """Per candidate, per control step: hold the control for frame_skip mj_steps, then mj_forward and score against
    the goal advanced by that many steps (ball rolling's reference turns; the other goals stay)."""
    m = env.model
    d = mujoco.MjData(m)
    k, h, _ = controls.shape
    costs = np.zeros((k, h))
    qpos = np.zeros((k, h, m.nq))
    for i in range(k):
        mujoco.mj_setState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        for t in range(h):
            d.ctrl[:] = controls[i, t]
            for _ in range(env.frame_skip):
                mujoco.mj_step(m, d)
            qpos[i, t] = d.qpos
            mujoco.mj_forward(m, d)
            phys = Physics(d.qpos[None].copy(), d.qvel[None].copy(), d.ctrl[None].copy(), d.sensordata[None].copy())
            goal_t = env.advance_goal(goal[None], t + 1)
            costs[i, t] = env.total_cost(env.cost_terms(phys, goal_t))[0]
    return costs, qpos


def _controls(env, rng, k, h):
    low, high = env.ctrl_low, env.ctrl_high
    return rng.uniform(low, high, size=(k, h, env.model.nu))


@pytest.mark.parametrize("task", ["ball_rolling", "cube_reorientation", "object_picking"])
def test_evaluator_matches_reference_loop(task):
    if task not in available_tasks():
        pytest.skip(f"{task} is not available")
    env = make_env(task, num_envs=2, seed=0)
    if task == "object_picking":
        assert env.model.nsensordata > 0  # exercises the one-row sensor shift
    env.reset()
    for _ in range(3):
        env.rand_step()
    st = env.get_state([1])
    state, goal = st["physics"].numpy()[0], st["goal"].numpy()[0]
    rng = np.random.default_rng(0)
    controls = _controls(env, rng, 5, 6)
    with OpenLoopEvaluator(env, nthread=2) as ev:
        out = ev.evaluate(state, controls, goal)
    ref_costs, ref_qpos = _reference(env, state, controls, goal)
    assert out.costs.shape == (5, 6) and out.success.shape == (5, 6)
    np.testing.assert_allclose(out.qpos, ref_qpos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.costs, ref_costs, rtol=1e-7, atol=1e-9)
    for name in env.cost_weights:
        assert out.terms[name].shape == (5, 6)


def test_evaluator_agrees_with_env_steps():
    """Stepping the env with one candidate's controls gives the evaluator's costs for that candidate."""
    env = make_env("ball_rolling", num_envs=1, seed=0)
    env.reset()
    st = env.get_state()
    rng = np.random.default_rng(1)
    controls = _controls(env, rng, 3, 8)
    with OpenLoopEvaluator(env) as ev:
        out = ev.evaluate_env(0, controls)
    env.set_state(st)
    costs = []
    for t in range(8):
        a = torch.as_tensor(controls[2, t], dtype=torch.float32)[None]
        td = env.step(TensorDict({K.ACTION: a}, batch_size=[1]))["next"]
        costs.append(float(td[K.COST][0, 0]))
    # the env acts in float32: compare loosely
    np.testing.assert_allclose(out.costs[2], costs, rtol=2e-3, atol=2e-3)
    # the final state continues like the env: positions agree
    np.testing.assert_allclose(out.final_state[2, env.full_state_columns][1 : 1 + env.model.nq],
                               env.qpos[0], atol=1e-3)


def test_evaluator_final_state_restarts_the_rollout():
    env = make_env("ball_rolling", num_envs=1, seed=0)
    env.reset()
    st = env.get_state()
    rng = np.random.default_rng(2)
    controls = _controls(env, rng, 2, 10)
    with OpenLoopEvaluator(env) as ev:
        whole = ev.evaluate(st["physics"].numpy()[0], controls, st["goal"].numpy()[0])
        first = ev.evaluate(st["physics"].numpy()[0], controls[:, :4], st["goal"].numpy()[0])
        rest = ev.evaluate(first.final_state, controls[:, 4:], env.advance_goal(st["goal"].numpy()[0], 4))
    np.testing.assert_allclose(np.concatenate([first.costs, rest.costs], 1), whole.costs, rtol=1e-4, atol=1e-4)


def test_evaluator_rejects_bad_shapes():
    env = make_env("ball_rolling", num_envs=1, seed=0)
    env.reset()
    st = env.get_state()
    with OpenLoopEvaluator(env) as ev:
        with pytest.raises(InputError, match="controls"):
            ev.evaluate(st["physics"].numpy()[0], np.zeros((2, 3, 5)), st["goal"].numpy()[0])
        with pytest.raises(InputError, match="state"):
            ev.evaluate(np.zeros(7), np.zeros((2, 3, env.model.nu)), st["goal"].numpy()[0])
        with pytest.raises(InputError, match="goal"):
            ev.evaluate(st["physics"].numpy()[0], np.zeros((2, 3, env.model.nu)), np.zeros(2))


def test_evaluator_takes_a_get_state_tensordict():
    env = make_env("cube_reorientation", num_envs=2, seed=0)
    env.reset()
    controls = np.repeat(env.ctrl[1][None, None], 2, axis=1).repeat(3, axis=0)  # (3, 2, nu): hold the pose
    with OpenLoopEvaluator(env, nthread=1) as ev:
        a = ev.evaluate(env.get_state([1]), controls)
        b = ev.evaluate(env.get_state()["physics"][1].numpy(), controls, env.goal[1])
        c = ev.evaluate_env(1, controls)
        with pytest.raises(InputError, match="one env"):
            ev.evaluate(env.get_state(), controls)
        with pytest.raises(InputError, match="goal"):
            ev.evaluate(env.get_state()["physics"][1].numpy(), controls)
    np.testing.assert_array_equal(a.costs, b.costs)
    np.testing.assert_array_equal(a.costs, c.costs)
    # holding the neutral pose from rest: the cube stays, and the orientation term (0.5 theta^2) barely changes
    np.testing.assert_allclose(a.terms["orientation"][:, 0],
                               env.current_observation()[K.COST_TERMS]["orientation"][1, 0].item(), atol=5e-3)


def test_per_step_goals_equal_stepping_the_env():
    """Ball rolling's goal moves: the evaluator's default (the start goal advanced per step), explicit per-step goals
    (H, G) and (K, H, G), and stepping the env with the same controls all score the same goals."""
    env = make_env("ball_rolling", num_envs=1, seed=3)
    env.reset()
    for _ in range(2):
        env.rand_step()
    st = env.get_state()
    goal = st["goal"].numpy()[0]
    rng = np.random.default_rng(4)
    controls = _controls(env, rng, 3, 7)
    seq = env.goal_sequence(goal, 7)
    assert seq.shape == (7, env.GOAL_DIM)
    with OpenLoopEvaluator(env, nthread=1) as ev:
        default = ev.evaluate(st["physics"].numpy()[0], controls, goal)
        per_step = ev.evaluate(st["physics"].numpy()[0], controls, goals=seq)
        per_cand = ev.evaluate(st["physics"].numpy()[0], controls, goals=np.repeat(seq[None], 3, axis=0))
        fixed = ev.evaluate(st["physics"].numpy()[0], controls, goals=np.repeat(goal[None], 7, axis=0))
        with pytest.raises(InputError, match="goals"):
            ev.evaluate(st["physics"].numpy()[0], controls, goals=seq[:3])
    np.testing.assert_array_equal(default.costs, per_step.costs)
    np.testing.assert_array_equal(default.costs, per_cand.costs)
    assert not np.allclose(fixed.terms["orientation"], default.terms["orientation"])  # the reference does turn
    env.set_state(st)
    goals, costs = [], []
    for t in range(7):
        a = torch.as_tensor(controls[1, t], dtype=torch.float32)[None]
        td = env.step(TensorDict({K.ACTION: a}, batch_size=[1]))["next"]
        goals.append(td[K.GOAL][0].double().numpy())
        costs.append(float(td[K.COST][0, 0]))
    np.testing.assert_allclose(np.stack(goals), seq, atol=1e-6)  # the observed goal is the one each step scored
    np.testing.assert_allclose(default.costs[1], costs, rtol=2e-3, atol=2e-3)


def test_planning_model_with_its_own_timestep():
    """A 10 ms model with frame skip 2 has the 2 ms env's 20 ms control period and state layout: its evaluator
    scores candidates from the 2 ms env's states, and its hold-still costs stay close to the fine model's."""
    fine = make_env("ball_rolling", num_envs=1, seed=0)
    coarse = make_env("ball_rolling", num_envs=1, seed=0, timestep=0.01)
    assert coarse.model.opt.timestep == 0.01 and coarse.frame_skip == 2 and coarse.dt == pytest.approx(fine.dt)
    assert coarse.nstate == fine.nstate
    fine.reset()
    st = fine.get_state()
    hold = np.repeat(fine.ctrl[0][None, None], 25, axis=1)  # (1, 25, nu): hold the neutral pose for 0.5 s
    with OpenLoopEvaluator(fine, nthread=1) as a, OpenLoopEvaluator(coarse, nthread=1) as b:
        ca = a.evaluate(st, hold)
        cb = b.evaluate(st, hold)
    assert np.isfinite(cb.costs).all() and not cb.terminated.any()
    np.testing.assert_allclose(cb.terms["orientation"], ca.terms["orientation"], rtol=0.05, atol=1e-3)
    with pytest.raises(InputError, match="timestep"):
        make_env("ball_rolling", timestep=0.0)
