"""Physics sanity of the palm-up hand tasks: ball_rolling and cube_reorientation."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from vqace import keys as K
from vqace.envs import make_env
from vqace.envs.base import UNSTABLE_WARNINGS, rotation_distance


def _hold(env, action: np.ndarray, steps: int) -> TensorDict:
    td = env.reset()
    act = torch.as_tensor(action, dtype=torch.float32).expand(env.num_envs, -1)
    for _ in range(steps):
        td = env.step(TensorDict({K.ACTION: act}, batch_size=env.batch_size))["next"]
    return td


def test_ball_rolling_neutral_hand_holds_ball_for_2s():
    env = make_env("ball_rolling", num_envs=8, seed=0)
    start = env.reset()[K.OBJECT_POS].clone()
    td = _hold(env, env.u_neutral, steps=int(2.0 / env.dt))
    drift = (td[K.OBJECT_POS] - start).norm(dim=-1)
    assert not td[K.TERMINATED].any()
    assert drift.max() < 0.02, drift  # still in the palm: within 2 cm of where it started
    assert (td[K.OBJECT_POS][:, 2] > env.target[2] - 0.01).all()


def test_ball_rolling_drop_terminates():
    env = make_env("ball_rolling", num_envs=2, seed=0)
    env.reset()
    state = env.get_state()
    state["physics"][:, 1 + env._obj_qadr + 2] -= 0.2  # qpos follows time in the state row: ball far below palm
    env.set_state(state)
    td = env.rand_step()["next"]
    assert td[K.TERMINATED].all() and td[K.DONE].all()


def test_ball_rolling_reference_turns_about_x_and_success_tracks_it():
    """The goal's reference orientation turns by rate * dt about world x every step; a ball turned with it
    succeeds, one left behind by more than the tolerance does not; the orientation term is 0.5 * angle^2."""
    env = make_env("ball_rolling", num_envs=2, seed=0, spin_rate=1.5)
    td = env.reset()
    np.testing.assert_allclose(td[K.GOAL][:, 3:7].numpy(), [[1, 0, 0, 0]] * 2, atol=1e-7)
    steps = 20
    act = torch.as_tensor(env.u_neutral, dtype=torch.float32).expand(2, -1)
    for _ in range(steps):
        td = env.step(TensorDict({K.ACTION: act}, batch_size=[2]))["next"]
    angle = 1.5 * steps * env.dt
    np.testing.assert_allclose(env.goal[:, 3:7], [[np.cos(angle / 2), np.sin(angle / 2), 0, 0]] * 2, atol=1e-9)
    np.testing.assert_allclose(td[K.GOAL].numpy(), env.goal, atol=1e-6)
    assert not td[K.SUCCESS].any()  # held still for 0.4 s: the reference is 0.6 rad ahead
    # turn ball 0 onto the reference, ball 1 to 0.5 rad behind it
    behind = np.array([np.cos(0.25), -np.sin(0.25), 0.0, 0.0])
    from vqace.envs.base import quat_mul

    env.qpos[0, env._obj_qadr + 3 : env._obj_qadr + 7] = env.goal[0, 3:7]
    env.qpos[1, env._obj_qadr + 3 : env._obj_qadr + 7] = quat_mul(behind, env.goal[1, 3:7])
    env.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
    obs = env.current_observation()
    assert obs[K.SUCCESS][:, 0].tolist() == [True, False]
    np.testing.assert_allclose(obs[K.COST_TERMS]["orientation"][:, 0].numpy(), [0.0, 0.5 * 0.5**2], atol=1e-5)


def test_ball_rolling_neutral_pose_ball_touches_fingers():
    """In the neutral pose the ball rests against finger geoms (the middle and ring fingers' proximal phalanges),
    not only on the palm."""
    env = make_env("ball_rolling", num_envs=1, seed=0)
    m = env.model
    d = mujoco.MjData(m)
    d.qpos[:] = env.neutral_qpos
    d.ctrl[:] = env.u_neutral
    mujoco.mj_forward(m, d)
    ball = m.geom("ball").id
    hand_bodies = {m.body(b).name for b in range(m.nbody) if m.body(b).name not in ("world", "ball")}
    touching = set()
    for c in d.contact[: d.ncon]:
        if ball in (c.geom1, c.geom2):
            other = c.geom2 if c.geom1 == ball else c.geom1
            touching.add(m.body(m.geom_bodyid[other]).name)
    fingers = {b for b in touching if b in hand_bodies and b not in ("palm", "root")}
    assert len(fingers) >= 2, touching


def test_ball_rolling_wrist_does_not_sag():
    """The hand's weight does not pull the wrist off its command (the hand is gravity-compensated): after 2 s at
    the neutral command and at a zero wrist command the wrist joints are within 5 mrad of their targets."""
    env = make_env("ball_rolling", num_envs=2, seed=0)
    zero = env.u_neutral.copy()
    zero[11:] = 0.0
    td = env.reset()
    act = torch.as_tensor(np.stack([env.u_neutral, zero]), dtype=torch.float32)
    for _ in range(int(2.0 / env.dt)):
        td = env.step(TensorDict({K.ACTION: act}, batch_size=[2]))["next"]
    err = env.qpos[:, env._wrist_qadr] - act[:, 11:].numpy()
    assert np.abs(err).max() < 5e-3, err


def test_cube_reorientation_neutral_hand_holds_cube():
    env = make_env("cube_reorientation", num_envs=4, seed=0)
    start = env.reset()[K.OBJECT_POS].clone()
    td = _hold(env, env.u_neutral, steps=int(2.0 / env.dt))
    assert not td[K.TERMINATED].any()
    assert (td[K.OBJECT_POS] - start).norm(dim=-1).max() < 0.01


def test_cube_reorientation_cube_at_goal_succeeds_and_gets_new_goal():
    env = make_env("cube_reorientation", num_envs=3, seed=0)
    td = env.reset()
    goals = env.goal.copy()
    assert not td[K.SUCCESS].any()
    # turn cube 0 to its goal (same position), cube 1 to 0.2 rad away from it
    env.qpos[0, env._obj_qadr + 3 : env._obj_qadr + 7] = goals[0]
    half = 0.1  # rotation of 2 * 0.1 rad about z
    twist = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
    from vqace.envs.base import quat_mul

    env.qpos[1, env._obj_qadr + 3 : env._obj_qadr + 7] = quat_mul(goals[1], twist)
    env.batch.forward(None, stage=mujoco.mjtStage.mjSTAGE_VEL)
    obs = env.current_observation()
    assert obs[K.SUCCESS][:, 0].tolist() == [True, False, False]
    # the orientation term is MJPC's quadratic norm of subQuat: 0.5 * angle^2
    np.testing.assert_allclose(obs[K.COST_TERMS]["orientation"][:2, 0].numpy(), [0.0, 0.5 * 0.2**2], atol=1e-5)
    # a step from there fires success, counts it and draws a new goal for env 0 only
    td = env.step(TensorDict({K.ACTION: torch.as_tensor(env.u_neutral, dtype=torch.float32).expand(3, -1)},
                             batch_size=[3]))["next"]
    assert td[K.SUCCESS][0, 0] and td[K.SUCCESS_COUNT][0, 0] == 1
    assert td[K.REWARD][0, 0] > td[K.REWARD][2, 0] + env.SUCCESS_BONUS / 2
    assert rotation_distance(env.goal[0], goals[0]) > 1e-3
    np.testing.assert_array_equal(env.goal[1:], goals[1:])
    np.testing.assert_allclose(td[K.GOAL][0].numpy(), env.goal[0], atol=1e-6)


def test_cube_reorientation_goals_are_uniform_unit_quaternions():
    env = make_env("cube_reorientation", num_envs=256, seed=3)
    env.reset()
    g = env.goal
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-9)
    # the rotation angle of a uniform rotation has mean pi/2 + 2/pi
    angle = rotation_distance(g, np.array([1.0, 0.0, 0.0, 0.0]))
    assert abs(angle.mean() - (np.pi / 2 + 2 / np.pi)) < 0.15


@pytest.mark.parametrize("task", ["ball_rolling", "cube_reorientation"])
def test_1000_random_steps_no_nan_no_instability(task):
    env = make_env(task, num_envs=4, seed=0)
    roll = env.rollout(1000, break_when_any_done=False)
    for key in (K.OBSERVATION, K.REWARD, K.COST):
        assert torch.isfinite(roll["next", key]).all(), key
    assert np.isfinite(env.batch.state).all()
    for w in UNSTABLE_WARNINGS:
        assert env.batch.warning[:, w, 0].sum() == 0, mujoco.mjtWarning(w)


def test_cube_reorientation_specs_plain_transformed_serial():
    from torchrl.envs import SerialEnv, TransformedEnv, check_env_specs
    from torchrl.envs.transforms import StepCounter

    env = make_env("cube_reorientation", num_envs=2, seed=0)
    assert env.action_spec.shape == (2, 11)  # the hand alone: no wrist
    assert K.ARM_QPOS not in env.observation_spec.keys()
    check_env_specs(env, seed=0)
    check_env_specs(TransformedEnv(make_env("cube_reorientation", num_envs=2, seed=1), StepCounter()), seed=0)
    serial = SerialEnv(2, lambda: make_env("cube_reorientation", num_envs=1, seed=2))
    try:
        check_env_specs(serial, seed=0)
    finally:
        serial.close()
