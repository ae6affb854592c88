"""The RL way of scoring the two RL tasks (cube_reorientation, cube_stacking): reward terms against slow
references, drops never paying, consecutive successes and new goals, the face90 goals, the latched stacking flag,
seeded reset noise, the RL observations and an exact state round trip."""

from __future__ import annotations

import vqace.envs  # noqa: F401  (isort: skip) loads triton before MuJoCo's OSMesa; see vqace/envs/__init__.py

import math
import warnings

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv, VecNorm, check_env_specs

from vqace import keys as K
from vqace.envs import arm, make_env
from vqace.envs.base import Physics, quat_mul
from vqace.envs.tasks import cube_reorientation as CR
from vqace.envs.tasks import cube_stacking as CS
from vqace.hand import joints as J

RL_TASKS = ["cube_reorientation", "cube_stacking"]


@pytest.fixture(scope="module")
def reo():
    e = make_env("cube_reorientation", num_envs=3, seed=0, nthread=1)
    yield e
    e.close()


@pytest.fixture(scope="module")
def stack():
    e = make_env("cube_stacking", num_envs=3, seed=0, nthread=1)
    yield e
    e.close()


def _step(env, action) -> TensorDict:
    action = torch.as_tensor(np.asarray(action), dtype=torch.float32).expand(env.num_envs, -1)
    return env.step(TensorDict({K.ACTION: action}, batch_size=env.batch_size))["next"]


def _hold_action(env) -> np.ndarray:
    return env.ctrl.copy()  # the reset targets


def _slow_quat_mul(a, b):
    # Hamilton product written out term by term (wxyz), one quaternion at a time
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _slow_angle(q, g):
    # IsaacGym's form: 2 asin(|vec(q * conj(g))|)
    d = _slow_quat_mul(q, g * np.array([1.0, -1.0, -1.0, -1.0]))
    return 2.0 * math.asin(min(1.0, float(np.linalg.norm(d[1:]))))


def _slow_normalised(env, ctrl):
    out = np.empty(env.nu)
    for i in range(env.nu):
        lo, hi = env.model.actuator_ctrlrange[i]
        out[i] = min(1.0, max(-1.0, 2.0 * (ctrl[i] - lo) / (hi - lo) - 1.0))
    return out


def _reo_reference(env, qpos, goal, ctrl, success, terminated) -> dict[str, float]:
    pos, quat = qpos[env._obj_qadr : env._obj_qadr + 3], qpos[env._obj_qadr + 3 : env._obj_qadr + 7]
    d = math.dist(pos, env.rest_position)
    a = _slow_normalised(env, ctrl)
    return {
        "distance": max(-10.0 * d, -1.0 / (math.pi + 0.1)),
        "rotation": 1.0 / (_slow_angle(quat, goal) + 0.1),
        "action": -0.0002 * float(a @ a),
        "goal_bonus": 250.0 * success,
        "fall": -50.0 * terminated,
    }


def _random_reo_states(env, k, rng):
    """k states (K, nq) around the rest pose: cube offsets up to 6 cm, any orientation; goals, controls."""
    qpos = np.repeat(env.rest_qpos[None], k, axis=0)
    qpos[:, env._obj_qadr : env._obj_qadr + 3] += rng.uniform(-0.06, 0.06, size=(k, 3))
    q = rng.normal(size=(k, 4))
    qpos[:, env._obj_qadr + 3 : env._obj_qadr + 7] = q / np.linalg.norm(q, axis=1, keepdims=True)
    g = rng.normal(size=(k, 4))
    goal = g / np.linalg.norm(g, axis=1, keepdims=True)
    ctrl = rng.uniform(env.ctrl_low - 0.1, env.ctrl_high + 0.1, size=(k, env.nu))  # a little outside too
    return qpos, goal, ctrl


def test_reorientation_reward_terms_match_slow_reference(reo):
    rng = np.random.default_rng(0)
    k = 12
    qpos, goal, ctrl = _random_reo_states(reo, k, rng)
    goal[0] = qpos[0, reo._obj_qadr + 3 : reo._obj_qadr + 7]  # one at its goal
    success, terminated = rng.random(k) < 0.3, rng.random(k) < 0.3
    phys = Physics(qpos, np.zeros((k, reo.model.nv)), ctrl, np.zeros((k, reo.model.nsensordata)))
    terms = reo.reward_terms(phys, goal, reo.normalized_action(ctrl), success, terminated)
    assert set(terms) == set(reo.REWARD_TERMS)
    for i in range(k):
        ref = _reo_reference(reo, qpos[i], goal[i], ctrl[i], success[i], terminated[i])
        for name, value in ref.items():
            assert terms[name][i] == pytest.approx(value, rel=1e-9, abs=1e-9), (name, i)
    assert terms["rotation"][0] == pytest.approx(10.0)


def test_reorientation_step_reward_is_the_sum_of_observed_terms(reo):
    reo.set_seed(1)
    reo.reset()
    rng = np.random.default_rng(1)
    for _ in range(5):
        action = rng.uniform(reo.ctrl_low, reo.ctrl_high, size=(reo.num_envs, reo.nu))
        goal = reo.goal.copy()
        out = reo.step(TensorDict({K.ACTION: torch.as_tensor(action, dtype=torch.float32)}, batch_size=[3]))["next"]
        total = sum(out[K.REWARD_TERMS, name] for name in reo.REWARD_TERMS)
        torch.testing.assert_close(out[K.REWARD], total, rtol=1e-5, atol=1e-5)
        for i in range(reo.num_envs):  # and the terms are those of the step's end state, scored against its goal
            ref = _reo_reference(reo, reo.qpos[i], goal[i], action[i].astype(np.float32), bool(out[K.SUCCESS][i]),
                                 bool(out[K.TERMINATED][i]))
            for name, value in ref.items():
                assert float(out[K.REWARD_TERMS, name][i]) == pytest.approx(value, rel=1e-4, abs=1e-5), name
        if out[K.DONE].any():
            reo.reset()


def test_reorientation_inside_an_episode_no_step_pays_less_than_the_action_penalty(reo):
    """So ending the episode early (the fall penalty, then nothing) never beats staying in it."""
    rng = np.random.default_rng(2)
    k = 4000
    qpos, goal, ctrl = _random_reo_states(reo, k, rng)
    qpos[:, reo._obj_qadr + 2] += rng.uniform(0.0, 0.3, size=k)  # thrown up too: the distance term is capped
    phys = Physics(qpos, np.zeros((k, reo.model.nv)), ctrl, np.zeros((k, reo.model.nsensordata)))
    no = np.zeros(k, dtype=bool)
    terms = reo.reward_terms(phys, goal, reo.normalized_action(ctrl), no, no)
    reward = sum(terms[name] for name in reo.REWARD_TERMS)
    floor = CR.ACTION_PENALTY_SCALE * reo.nu
    assert reward.min() >= floor - 1e-12
    assert CR.FALL_PENALTY + reo.max_episode_steps * floor < 0.0


def test_reorientation_an_episode_that_drops_scores_less_than_one_that_holds():
    held = make_env("cube_reorientation", num_envs=2, seed=4, nthread=1)
    held.reset()
    hold = _hold_action(held)
    returns, dropped_at = np.zeros(2), None
    alive = np.ones(2, dtype=bool)
    for t in range(held.max_episode_steps):
        if t == 100:  # env 1 drops the cube: it falls 10 cm below the palm
            state = held.get_state([1])
            state["physics"][:, 1 + held._obj_qadr + 2] -= 0.1
            held.set_state(state, env_ids=[1])
        out = _step(held, hold)
        returns += out[K.REWARD][:, 0].numpy() * alive
        if out[K.TERMINATED][1, 0] and dropped_at is None:
            dropped_at = t
        alive &= ~out[K.DONE][:, 0].numpy()
    assert dropped_at == 100 and not alive.any()
    assert returns[1] < returns[0] - 100, returns
    held.close()


def test_consecutive_successes_new_goals_and_max_successes():
    env = make_env("cube_reorientation", num_envs=2, seed=5, nthread=1, goals="face90", max_consecutive_successes=2)
    env.reset()
    hold = _hold_action(env)
    sl = slice(env._obj_qadr + 3, env._obj_qadr + 7)
    for count in (1, 2):
        goals = env.goal.copy()
        env.qpos[0, sl] = goals[0]  # cube 0 onto its goal
        env.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
        out = _step(env, hold)
        assert bool(out[K.SUCCESS][0, 0]) and int(out[K.SUCCESS_COUNT][0, 0]) == count
        assert not out[K.SUCCESS][1, 0] and int(out[K.SUCCESS_COUNT][1, 0]) == 0
        assert float(out[K.REWARD_TERMS, "goal_bonus"][0, 0]) == CR.REACH_GOAL_BONUS
        # a new face90 goal for env 0 only, drawn from the cube's orientation now
        np.testing.assert_array_equal(env.goal[1], goals[1])
        rel = quat_mul(env.qpos[0, sl] * np.array([1.0, -1.0, -1.0, -1.0]), env.goal[0])
        angle = 2 * math.atan2(np.linalg.norm(rel[1:]), abs(rel[0]))
        assert CR.FACE90_MIN_ANGLE - 1e-9 <= angle <= math.pi / 2 + 1e-9
        np.testing.assert_allclose(out[K.GOAL][0].numpy(), env.goal[0], atol=1e-6)
        assert bool(out[K.TERMINATED][0, 0]) == (count == 2)  # max_consecutive_successes ends the episode
        assert float(out[K.REWARD_TERMS, "fall"][0, 0]) == 0.0  # ending by success is no fall
    env.close()


def test_face90_goals_turn_about_one_face_axis_within_90_degrees():
    env = make_env("cube_reorientation", num_envs=256, seed=6, nthread=1, goals="face90")
    env.reset()
    cube = env.qpos[:, env._obj_qadr + 3 : env._obj_qadr + 7]
    rel = quat_mul(cube * np.array([1.0, -1.0, -1.0, -1.0]), env.goal)  # the turn in the cube's own frame
    rel *= np.where(rel[:, :1] < 0, -1.0, 1.0)
    angle = 2 * np.arctan2(np.linalg.norm(rel[:, 1:], axis=1), rel[:, 0])
    assert angle.min() >= CR.FACE90_MIN_ANGLE - 1e-9 and angle.max() <= math.pi / 2 + 1e-9
    axes = np.abs(rel[:, 1:]) > 1e-9
    assert np.all(axes.sum(axis=1) == 1)  # about exactly one face axis
    counts = axes.sum(axis=0)
    assert counts.min() > 50  # all three axes drawn
    np.testing.assert_allclose(np.linalg.norm(env.goal, axis=1), 1.0, atol=1e-12)
    assert np.all(env.goal[:, 0] >= 0)
    uniform = make_env("cube_reorientation", num_envs=256, seed=6, nthread=1)
    uniform.reset()  # the default stays SO(3): mean angle to the cube pi/2 + 2/pi, far above face90's
    u = quat_mul(uniform.qpos[:, env._obj_qadr + 3 : env._obj_qadr + 7] * np.array([1.0, -1, -1, -1]), uniform.goal)
    assert (2 * np.arctan2(np.linalg.norm(u[:, 1:], axis=1), np.abs(u[:, 0]))).mean() > 1.8
    env.close()
    uniform.close()


def _stack_reference(env, i, ctrl, success, terminated) -> dict[str, float]:
    m, d = env.model, mujoco.MjData(env.model)
    d.qpos[:] = env.qpos[i]
    mujoco.mj_kinematics(m, d)
    cube = d.xpos[m.body("cube").id].copy()
    # the fingertips' framepos sensors of a body measure its centre of mass (xipos)
    points = [d.site_xpos[m.site(arm.GRASP_SITE).id]] + [d.xipos[m.body(b).id] for b in J.FINGERTIP_BODIES]
    dist = sum(math.dist(p, cube) for p in points) / len(points)
    base = d.xpos[m.body("base_cube").id]
    stacked = base + np.array([0.0, 0.0, 0.035 + 0.025])
    lifted = cube[2] - arm.TABLE_TOP_Z - 0.05 > 0.04
    align = (1 - math.tanh(10 * math.dist(cube, stacked))) * lifted
    a = _slow_normalised(env, ctrl)
    shaping = 0.0 if success else 1.0
    return {
        "reach": 0.1 * max(1 - math.tanh(10 * dist), align) * shaping,
        "lift": 1.5 * lifted * shaping,
        "align": 2.0 * align * shaping,
        "stack": 16.0 * success,
        "action": -0.0002 * float(a @ a),
        "fall": -50.0 * terminated,
    }


def _place_cube(env, i, pos):
    env.qpos[i, env._obj_qadr : env._obj_qadr + 3] = pos
    env.qpos[i, env._obj_qadr + 3 : env._obj_qadr + 7] = [1.0, 0.0, 0.0, 0.0]
    env.qvel[i] = 0.0


def test_stacking_reward_terms_match_slow_reference(stack):
    stack.set_seed(2)
    stack.reset()
    rng = np.random.default_rng(3)
    # env 0 on the table as reset, env 1 lifted 2 cm above and beside the stacked position, env 2 stacked
    top = stack.stacked_position(stack.physics())
    _place_cube(stack, 1, top[1] + [0.01, 0.0, 0.02])
    _place_cube(stack, 2, top[2])
    stack.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
    ctrl = rng.uniform(stack.ctrl_low, stack.ctrl_high, size=(3, stack.nu))
    success = np.array([False, False, True])
    terminated = np.array([False, True, False])
    terms = stack.reward_terms(stack.physics(), stack.goal, stack.normalized_action(ctrl), success, terminated)
    assert terms["lift"][1] > 0 and terms["align"][1] > 1.0 and terms["stack"][2] == 16.0
    for i in range(3):
        ref = _stack_reference(stack, i, ctrl[i], success[i], terminated[i])
        for name, value in ref.items():
            assert terms[name][i] == pytest.approx(value, rel=1e-7, abs=1e-9), (name, i)


def test_stacking_success_latches_episode_success_and_end_on_success():
    env = make_env("cube_stacking", num_envs=2, seed=3, nthread=1)
    env.reset()
    hold = _hold_action(env)
    _place_cube(env, 0, env.stacked_position(env.physics())[0])
    env.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
    out = _step(env, hold)
    assert out[K.SUCCESS][:, 0].tolist() == [True, False]
    assert out[K.EPISODE_SUCCESS][:, 0].tolist() == [True, False]
    assert float(out[K.REWARD][0, 0]) > CS.STACK_REWARD_SCALE - 0.01 and not out[K.TERMINATED].any()
    # knock the cube off the stack: success goes, the episode's flag stays until the episode ends
    _place_cube(env, 0, env.qpos[0, env._obj_qadr : env._obj_qadr + 3] + [0.15, 0.0, -0.07])
    env.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
    out = _step(env, hold)
    assert not out[K.SUCCESS][0, 0] and out[K.EPISODE_SUCCESS][0, 0]
    reset = env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    assert not reset[K.EPISODE_SUCCESS].any()
    env.close()
    ended = make_env("cube_stacking", num_envs=1, seed=3, nthread=1, end_on_success=True)
    ended.reset()
    _place_cube(ended, 0, ended.stacked_position(ended.physics())[0])
    ended.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
    out = _step(ended, _hold_action(ended))
    assert out[K.SUCCESS][0, 0] and out[K.TERMINATED][0, 0] and float(out[K.REWARD_TERMS, "fall"][0, 0]) == 0.0
    ended.close()


@pytest.mark.parametrize("task", RL_TASKS)
def test_reset_noise_is_seeded_and_within_its_interval(task):
    a = make_env(task, num_envs=16, seed=7, nthread=1)
    b = make_env(task, num_envs=16, seed=7, nthread=1)
    c = make_env(task, num_envs=16, seed=8, nthread=1)
    for e in (a, b, c):
        e.reset()
    np.testing.assert_array_equal(a.qpos, b.qpos)
    np.testing.assert_array_equal(a.ctrl, b.ctrl)
    assert not np.allclose(a.ctrl[:, :11], c.ctrl[:, :11])
    center = a.u_neutral if task == "cube_reorientation" else a.open_hand
    lo = center + a.reset_dof_interval * (J.CTRL_LOW - center)
    hi = center + a.reset_dof_interval * (J.CTRL_HIGH - center)
    hand = a.ctrl[:, :11]
    assert np.all(hand >= lo - 1e-12) and np.all(hand <= hi + 1e-12)
    assert np.all(hand.std(axis=0)[hi > lo] > 0.0)
    # the joints start at the noisy targets (cube_reorientation: its settled cup moved by the same offsets)
    q = a.qpos[:, a._act_qposadr[:11]]
    start = a.q_rest if task == "cube_reorientation" else 0.0
    np.testing.assert_allclose(q - start, hand - (center if task == "cube_reorientation" else 0.0), atol=1e-12)
    if task == "cube_reorientation":
        off = a.qpos[:, a._obj_qadr : a._obj_qadr + 2] - a.rest_qpos[a._obj_qadr : a._obj_qadr + 2]
        assert np.abs(off).max() <= a.reset_position_noise and np.abs(off).max() > 0.5 * a.reset_position_noise
        quiet = make_env(task, num_envs=2, seed=7, nthread=1, reset_position_noise=0.0, reset_dof_interval=0.0)
        quiet.reset()
        np.testing.assert_array_equal(quiet.qpos, np.repeat(quiet.rest_qpos[None], 2, axis=0))
        quiet.close()
    for e in (a, b, c):
        e.close()


@pytest.mark.parametrize("task", RL_TASKS)
def test_rl_observations(task, reo, stack):
    env = reo if task == "cube_reorientation" else stack
    env.set_seed(9)
    td = env.reset()
    layout = env._obs_layout()
    assert [k for k, _ in layout[-3:]] == [K.PREV_ACTION, K.GOAL_RELATIVE, K.FINGERTIP_POS]
    torch.testing.assert_close(td[K.OBSERVATION], torch.cat([td[k] for k, _ in layout], dim=-1))
    for i in range(env.num_envs):  # after a reset the previous action is the reset targets
        np.testing.assert_allclose(td[K.PREV_ACTION][i].numpy(), _slow_normalised(env, env.ctrl[i]), atol=1e-6)
    action = env.action_spec.rand()
    out = env.step(TensorDict({K.ACTION: action}, batch_size=env.batch_size))["next"]
    m, d = env.model, mujoco.MjData(env.model)
    for i in range(env.num_envs):
        np.testing.assert_allclose(out[K.PREV_ACTION][i].numpy(), _slow_normalised(env, action[i].numpy()),
                                   atol=1e-6)
        d.qpos[:] = env.qpos[i]
        mujoco.mj_kinematics(m, d)
        tips = np.concatenate([d.xipos[m.body(b).id] for b in J.FINGERTIP_BODIES])  # centres of mass
        np.testing.assert_allclose(out[K.FINGERTIP_POS][i].numpy(), tips, atol=1e-6)  # world frame
        cube = d.xpos[m.body("cube").id]
        if task == "cube_reorientation":
            rel = _slow_quat_mul(d.xquat[m.body("cube").id], env.goal[i] * np.array([1.0, -1, -1, -1]))
            np.testing.assert_allclose(out[K.GOAL_RELATIVE][i].numpy(), rel * np.sign(rel[0]), atol=1e-6)
        else:
            stacked = d.xpos[m.body("base_cube").id] + [0.0, 0.0, 0.06]
            np.testing.assert_allclose(out[K.GOAL_RELATIVE][i].numpy(), stacked - cube, atol=1e-6)


@pytest.mark.parametrize("task", RL_TASKS)
def test_state_round_trip_continues_exactly(task):
    opts = {"goals": "face90"} if task == "cube_reorientation" else {}
    env = make_env(task, num_envs=2, seed=10, nthread=1, **opts)
    env.reset()
    rng = np.random.default_rng(4)
    for _ in range(3):
        _step(env, rng.uniform(env.ctrl_low, env.ctrl_high, size=(2, env.nu)))
    if task == "cube_stacking":  # latch env 0's episode flag so that the snapshot carries it
        _place_cube(env, 0, env.stacked_position(env.physics())[0])
        env.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
        assert _step(env, env.ctrl.copy())[K.EPISODE_SUCCESS][0, 0]
    state, generator = env.get_state(), env.np_random.bit_generator.state
    actions = rng.uniform(env.ctrl_low, env.ctrl_high, size=(6, 2, env.nu))
    first = [_step(env, a) for a in actions]
    env.set_state(state)
    env.np_random.bit_generator.state = generator
    again = [_step(env, a) for a in actions]
    keys = [K.OBSERVATION, K.PREV_ACTION, K.GOAL_RELATIVE, K.FINGERTIP_POS, K.REWARD, K.EPISODE_SUCCESS,
            K.SUCCESS_COUNT, K.DONE]
    for x, y in zip(first, again):
        for key in keys:
            torch.testing.assert_close(x[key], y[key], rtol=0, atol=0)
        for name in env.REWARD_TERMS:
            torch.testing.assert_close(x[K.REWARD_TERMS, name], y[K.REWARD_TERMS, name], rtol=0, atol=0)
    env.close()


@pytest.mark.parametrize("task,opts", [("cube_reorientation", {}), ("cube_reorientation", {"goals": "face90"}),
                                       ("cube_stacking", {"end_on_success": True})])
def test_check_env_specs(task, opts):
    env = make_env(task, num_envs=2, seed=11, nthread=1, **opts)
    check_env_specs(env, seed=0)
    assert set(env.observation_spec[K.REWARD_TERMS].keys()) == set(env.REWARD_TERMS)
    # observation normalisation through TorchRL, as the RL recipe does it
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*VecNormV2.*")
        normed = TransformedEnv(env, VecNorm(in_keys=[K.OBSERVATION], new_api=True))
        check_env_specs(normed, seed=0)
    normed.close()


def test_mpc_tasks_keep_the_cost_reward():
    env = make_env("ball_rolling", num_envs=2, seed=0, nthread=1)
    env.reset()
    out = env.rand_step()["next"]
    assert env.REWARD_TERMS == ("neg_cost", "success_bonus")
    torch.testing.assert_close(out[K.REWARD_TERMS, "neg_cost"], -out[K.COST])
    expected = -out[K.COST] + env.SUCCESS_BONUS * out[K.SUCCESS].float()
    torch.testing.assert_close(out[K.REWARD], expected, rtol=1e-6, atol=1e-6)
    assert K.PREV_ACTION not in out.keys()  # the MPC tasks' observation is unchanged
    env.close()


@pytest.mark.parametrize("task,opts", [("cube_reorientation", {"goals": "sphere"}),
                                       ("cube_reorientation", {"max_consecutive_successes": -1}),
                                       ("cube_reorientation", {"reset_dof_interval": 2.0}),
                                       ("cube_stacking", {"reset_dof_interval": -0.1})])
def test_bad_options_name_the_option(task, opts):
    from vqace.errors import InputError

    with pytest.raises(InputError, match=next(iter(opts))):
        make_env(task, num_envs=1, **opts)
