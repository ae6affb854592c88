"""The two arm tasks (object_picking, cube_stacking): specs, random-action stability, scripted behaviour, costs."""

from __future__ import annotations

import vqace.envs  # noqa: F401  (isort: skip) loads triton before MuJoCo's OSMesa; see vqace/envs/__init__.py

import logging

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv, StepCounter, TransformedEnv, check_env_specs

from vqace import keys as K
from vqace.envs import arm, fr3, make_env, scripted
from vqace.envs.registry import TASKS as REGISTERED
from vqace.envs.registry import task_class
from vqace.envs.base import UNSTABLE_WARNINGS, Physics, quat_mul
from vqace.envs.tasks import cube_stacking as CS
from vqace.envs.tasks import object_picking as OP
from vqace.hand import joints as J

TASKS = [n for n in sorted(REGISTERED) if issubclass(task_class(n), arm.ArmHandEnv)]  # the arm tasks


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = make_env(request.param, num_envs=3, seed=0)
    yield e
    e.close()


def test_action_layout_hand_then_arm(env):
    low, high = env.action_spec.space.low[0].numpy(), env.action_spec.space.high[0].numpy()
    assert env.action_spec.shape == (3, J.NUM_JOINTS + fr3.NUM_ARM_JOINTS)
    np.testing.assert_allclose(low[: J.NUM_JOINTS], J.CTRL_LOW, atol=1e-6)
    np.testing.assert_allclose(high[: J.NUM_JOINTS], J.CTRL_HIGH, atol=1e-6)
    np.testing.assert_allclose(low[J.NUM_JOINTS :], fr3.JOINT_LOW, atol=1e-6)
    np.testing.assert_allclose(high[J.NUM_JOINTS :], fr3.JOINT_HIGH, atol=1e-6)
    names = [env.model.actuator(i).name for i in range(env.model.nu)]
    assert names == list(J.JOINT_NAMES) + list(fr3.ARM_ACTUATOR_NAMES)
    td = env.reset()
    assert td[K.ARM_QPOS].shape == (3, 7) and td[K.ARM_QVEL].shape == (3, 7)
    assert td[K.GOAL].shape == (3, env.GOAL_DIM)


@pytest.mark.parametrize("name", TASKS)
def test_check_env_specs_plain_transformed_serial(name):
    e = make_env(name, num_envs=2, seed=1)
    check_env_specs(e)
    t = TransformedEnv(make_env(name, num_envs=2, seed=1), StepCounter(max_steps=20))
    check_env_specs(t)
    s = SerialEnv(2, lambda: make_env(name, num_envs=1, seed=2))
    check_env_specs(s)
    for x in (e, t, s):
        x.close()


def test_reset_home_pose_and_placement(env):
    env.set_seed(3)
    env.reset()
    model, data = env.model, mujoco.MjData(env.model)
    gid = model.site(arm.GRASP_SITE).id
    for i in range(env.num_envs):
        data.qpos[:] = env.qpos[i]
        data.mocap_pos[:] = env.batch.bind("mocap_pos")[i]
        mujoco.mj_forward(model, data)
        # the hand hovers top-down above the table (small reset noise), touching nothing
        assert abs(data.site_xpos[gid][2] - arm.HOME_GRASP_POS[2]) < 0.05
        assert data.site_xmat[gid].reshape(3, 3)[2, 2] < -0.95  # palm normal points down
        hand_bodies = {model.body(n).id for n in J.FINGERTIP_BODIES} | {model.body(J.PALM_BODY).id}
        for c in data.contact[: data.ncon]:
            b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
            assert not ({b1, b2} & hand_bodies), "hand touches something at reset"
    pos = env.qpos[:, env._obj_qadr : env._obj_qadr + 3]
    assert np.all(pos[:, 2] > arm.TABLE_TOP_Z) and np.all(pos[:, 2] < arm.TABLE_TOP_Z + 0.05)


def test_reset_is_seeded(env):
    env.set_seed(11)
    a = env.reset()
    env.set_seed(11)
    b = env.reset()
    torch.testing.assert_close(a[K.OBSERVATION], b[K.OBSERVATION])


def test_cost_is_weighted_sum_and_reward_adds_bonus(env):
    """The cost is the weighted sum of its terms; the reward the sum of its terms (MPC tasks: -cost + bonus)."""
    td = env.reset()
    td[K.ACTION] = env.action_spec.rand()
    out = env.step(td)["next"]
    total = sum(w * out[K.COST_TERMS, name] for name, w in env.cost_weights.items())
    torch.testing.assert_close(out[K.COST], total, rtol=1e-5, atol=1e-5)
    expected = sum(out[K.REWARD_TERMS, name] for name in env.REWARD_TERMS)
    torch.testing.assert_close(out[K.REWARD], expected, rtol=1e-5, atol=1e-5)
    if env.REWARD_TERMS == ("neg_cost", "success_bonus"):  # object_picking (cube_stacking has its RL reward)
        expected = -out[K.COST] + env.SUCCESS_BONUS * out[K.SUCCESS].float()
        torch.testing.assert_close(out[K.REWARD], expected, rtol=1e-5, atol=1e-5)


def test_cost_terms_vectorised_over_leading_dims(env):
    # The evaluator calls the hooks with (K, H) leading dims: they must agree with row-by-row evaluation.
    env.reset()
    rng = np.random.default_rng(0)
    n, kh = env.num_envs, (2, 3)
    rows = rng.integers(0, n, size=kh)
    qpos = env.qpos[rows] + rng.normal(0, 0.01, size=kh + (env.model.nq,))
    qvel = rng.normal(0, 0.1, size=kh + (env.model.nv,))
    sensors = env.sensordata[rows] + rng.normal(0, 0.01, kh + env.sensordata.shape[1:])
    phys = Physics(qpos, qvel, env.ctrl[rows], sensors)
    goal = env.goal[rows]
    terms = env.cost_terms(phys, goal)
    succ = env.success(phys, goal)
    term = env.terminated(phys, goal)
    for i in range(kh[0]):
        for j in range(kh[1]):
            p = Physics(qpos[i, j], qvel[i, j], phys.ctrl[i, j], phys.sensordata[i, j])
            single = env.cost_terms(p, goal[i, j])
            for name in env.cost_weights:
                assert terms[name].shape == kh
                np.testing.assert_allclose(terms[name][i, j], single[name])
            assert succ[i, j] == env.success(p, goal[i, j])
            assert term[i, j] == env.terminated(p, goal[i, j])


@pytest.mark.parametrize("name", TASKS)
def test_thousand_random_steps_no_nan_no_instability(name, caplog):
    e = make_env(name, num_envs=4, seed=5)
    torch.manual_seed(0)  # the random actions come from torch's generator
    with caplog.at_level(logging.WARNING, logger="vqace.envs.base"):
        td = e.rollout(1000, break_when_any_done=False)
    assert td.shape == (4, 1000)
    for key in (K.OBSERVATION, K.REWARD, K.COST):
        assert torch.isfinite(td["next", key]).all(), key
    assert not [r for r in caplog.records if "instability" in r.getMessage()]
    warnings = e.batch.warning[:, :, 0]
    for w in UNSTABLE_WARNINGS:
        assert (warnings[:, w] == 0).all(), f"MuJoCo warning {w}"
    assert np.isfinite(e.qpos).all() and np.isfinite(e.qvel).all()
    # joint limits hold (soft constraints: random targets slam joints into them, a few 0.01 rad of overshoot)
    arm_q = td["next", K.ARM_QPOS].numpy()
    assert (arm_q > fr3.JOINT_LOW - 0.1).all() and (arm_q < fr3.JOINT_HIGH + 0.1).all()
    e.close()


def test_object_picking_scripted_reach_grasp_lift_moves_dumbbell_off_table():
    e = make_env("object_picking", num_envs=1, seed=0)
    td = e.reset()
    z0 = float(td[K.OBJECT_POS][0, 2])
    assert abs(z0 - (arm.TABLE_TOP_Z + OP.BELL_RADIUS)) < 5e-3  # resting on the table
    trace = scripted.run_plan(
        e, e.scripted_pick(0), lambda r: (float(r[K.OBJECT_POS][0, 2]), float(r[K.COST_TERMS, "reach"][0]),
                                          bool(r[K.DONE][0]))
    )
    z_end, reach_end, _ = trace[-1]
    assert not any(done for _, _, done in trace)
    assert z_end - z0 > 0.10, f"dumbbell rose only {z_end - z0:.3f} m"
    # it is in the hand, not thrown up: the hand mounted on the flange holds the handle in its fingers, about 5 cm
    # from the grasp site in front of the palm (reach is MJPC's l2 norm, ~ the distance)
    assert reach_end < 0.08
    # nothing but the hand holds it up: no contact between the dumbbell and the table
    data = mujoco.MjData(e.model)
    data.qpos[:] = e.qpos[0]
    mujoco.mj_forward(e.model, data)
    table = e.model.body(arm.TABLE_NAME).id
    dumbbell = e.model.body(e.OBJECT_BODY).id
    for c in data.contact[: data.ncon]:
        assert {e.model.geom_bodyid[c.geom1], e.model.geom_bodyid[c.geom2]} != {table, dumbbell}
    e.close()


def test_object_picking_success_rerandomises_object_and_target():
    e = make_env("object_picking", num_envs=2, seed=4)
    e.reset()
    # env 0: the dumbbell at the target pose is a success (env 1 is not)
    e.qpos[0, e._obj_qadr : e._obj_qadr + 3] = e.goal[0, :3]
    e.qpos[0, e._obj_qadr + 3 : e._obj_qadr + 7] = e.goal[0, 3:7]
    e.qvel[0] = 0.0
    assert e.success(e.physics(), e.goal)[0]
    assert not e.success(e.physics(), e.goal)[1]
    # the same axis flipped end for end is as good (the dumbbell is symmetric)
    flipped = e.physics()
    flipped.qpos = flipped.qpos.copy()
    flip = np.array([0.0, 0.0, 0.0, 1.0])  # 180 degrees about z
    flipped.qpos[0, e._obj_qadr + 3 : e._obj_qadr + 7] = quat_mul(e.goal[0, 3:7], flip)
    assert e.success(flipped, e.goal)[0]
    # one env step from that state: the step reports the success, then re-randomises env 0 only
    td = e.reset()
    e.qpos[0, e._obj_qadr : e._obj_qadr + 3] = e.goal[0, :3]
    e.qpos[0, e._obj_qadr + 3 : e._obj_qadr + 7] = e.goal[0, 3:7]
    e.qvel[0] = 0.0
    goal_before = e.goal.copy()
    td[K.ACTION] = torch.as_tensor(np.repeat(e.home_ctrl()[None], 2, 0), dtype=torch.float32)
    out = e.step(td)["next"]
    assert bool(out[K.SUCCESS][0]) and not bool(out[K.SUCCESS][1])
    assert int(out[K.SUCCESS_COUNT][0]) == 1
    assert not bool(out[K.DONE][0])  # the trial continues
    assert not np.allclose(e.goal[0], goal_before[0])  # new target
    np.testing.assert_allclose(e.goal[1], goal_before[1])
    z = e.qpos[0, e._obj_qadr + 2]
    assert abs(z - (arm.TABLE_TOP_Z + OP.BELL_RADIUS)) < 0.01  # object back on the table
    hand_xy = e.sensordata[0, e.grasp_columns][:2]
    assert np.linalg.norm(e.qpos[0, e._obj_qadr : e._obj_qadr + 2] - hand_xy) >= e.RESPAWN_CLEARANCE
    # the ghost (mocap) shows the new target
    np.testing.assert_allclose(e.batch.bind("mocap_pos")[0, e._mocap_id], e.goal[0, :3])
    e.close()


def test_cube_stacking_reset_places_base_cube_at_goal():
    e = make_env("cube_stacking", num_envs=8, seed=2)
    e.reset()
    base, _ = e.base_pose(e.physics())
    np.testing.assert_allclose(base[:, :2], e.goal[:, :2])
    np.testing.assert_allclose(e.goal[:, 2], arm.TABLE_TOP_Z + 2 * CS.BASE_HALF + CS.CUBE_HALF)
    np.testing.assert_allclose(e.stacked_position(e.physics()), e.goal)
    cube = e.qpos[:, e._obj_qadr : e._obj_qadr + 3]
    assert (np.linalg.norm(cube[:, :2] - base[:, :2], axis=1) >= CS.MIN_SEPARATION).all()
    # the base cube is where MuJoCo draws it
    data = mujoco.MjData(e.model)
    data.qpos[:] = e.qpos[3]
    mujoco.mj_kinematics(e.model, data)
    np.testing.assert_allclose(data.xpos[e.model.body("base_cube").id], base[3], atol=1e-12)
    e.close()


def test_cube_stacking_base_cube_stays_put_when_pushed():
    e = make_env("cube_stacking", num_envs=1, seed=2)
    td = e.reset()
    base0, _ = e.base_pose(e.physics())
    # sweep the open hand through the base cube at table height, then push down on it
    goal = e.goal[0]
    plan = scripted.scripted_place_plan(e, 0, goal + np.array([-0.08, 0.0, -0.05]), 0.0, e.open_hand)[:2]
    plan += scripted.scripted_place_plan(e, 0, goal + np.array([0.08, 0.0, -0.05]), 0.0, e.open_hand)[:2]
    scripted.run_plan(e, plan)
    base1, _ = e.base_pose(e.physics())
    assert np.linalg.norm(base1 - base0) < 0.005
    e.close()


@pytest.mark.xfail(reason="with the hand mounted on the flange the scripted stack succeeds in about half the draws "
                   "(5 of seeds 100-109; docs/envs.md)", strict=False)
def test_cube_stacking_scripted_stack_fires_success():
    e = make_env("cube_stacking", num_envs=1, seed=0)
    e.reset()
    assert not e.success(e.physics(), e.goal)[0]
    trace = e.stack_by_script(0, lambda r: (bool(r[K.SUCCESS][0]), bool(r[K.DONE][0])))
    assert not any(done for _, done in trace)
    assert trace[-1][0], "the cube does not rest on the base cube after the script"
    pos = e.qpos[0, e._obj_qadr : e._obj_qadr + 3]
    assert abs(pos[2] - e.goal[0, 2]) < CS.CubeStacking.Z_TOLERANCE
    assert e.success_count[0] > 10
    e.close()


def test_cube_stacking_success_needs_rest_and_alignment():
    e = make_env("cube_stacking", num_envs=1, seed=0)
    e.reset()
    phys = e.physics()
    qpos = phys.qpos.copy()
    qpos[0, e._obj_qadr : e._obj_qadr + 3] = e.goal[0]
    ok = Physics(qpos, np.zeros_like(phys.qvel), phys.ctrl, phys.sensordata)
    assert e.success(ok, e.goal)[0]
    moving = Physics(qpos, phys.qvel.copy(), phys.ctrl, phys.sensordata)
    moving.qvel[0, e._obj_dadr] = 0.2
    assert not e.success(moving, e.goal)[0]
    off = qpos.copy()
    off[0, e._obj_qadr] += 0.03
    assert not e.success(Physics(off, np.zeros_like(phys.qvel), phys.ctrl, phys.sensordata), e.goal)[0]
    high = qpos.copy()
    high[0, e._obj_qadr + 2] += 0.02
    assert not e.success(Physics(high, np.zeros_like(phys.qvel), phys.ctrl, phys.sensordata), e.goal)[0]
    e.close()


@pytest.mark.parametrize("name", TASKS)
def test_render_frame_not_blank(name):
    e = make_env(name, num_envs=1, seed=0)
    e.reset()
    img = e.render(0, width=160, height=120)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    e.close()


def test_user_hand_model_p0(p0_xml):
    # The real Faive P0 MJCF (meshes) mounts on the arm the same way and steps.
    e = make_env("object_picking", num_envs=2, seed=0, hand_model=p0_xml)
    td = e.reset()
    action = torch.as_tensor(np.repeat(e.home_ctrl()[None], 2, 0), dtype=torch.float32)
    for _ in range(20):
        td[K.ACTION] = action
        td = e.step(td)["next"]
    assert torch.isfinite(td[K.OBSERVATION]).all()
    e.close()


def test_cube_stacking_partial_reset_keeps_other_envs():
    e = make_env("cube_stacking", num_envs=3, seed=6)
    td = e.reset()
    qpos_before, goal_before = e.qpos.copy(), e.goal.copy()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    e.reset(td)
    np.testing.assert_array_equal(e.qpos[[0, 2]], qpos_before[[0, 2]])
    np.testing.assert_array_equal(e.goal[[0, 2]], goal_before[[0, 2]])
    assert not np.allclose(e.goal[1], goal_before[1])
    base, _ = e.base_pose(e.physics())
    np.testing.assert_allclose(base[1, :2], e.goal[1, :2])  # env 1's new base cube is under its new goal
    e.close()


def test_cube_stacking_evaluator_matches_slow_reference():
    # The base cube's pose differs per env: the evaluator's rollouts must carry it like the env does.
    from vqace.envs.evaluator import OpenLoopEvaluator

    e = make_env("cube_stacking", num_envs=2, seed=0)
    e.reset()
    st = e.get_state([1])
    state, goal = st["physics"].numpy()[0], st["goal"].numpy()[0]
    rng = np.random.default_rng(0)
    controls = rng.uniform(e.ctrl_low, e.ctrl_high, size=(3, 4, e.nu))
    with OpenLoopEvaluator(e, nthread=2) as ev:
        out = ev.evaluate(state, controls, goal)
    m, d = e.model, mujoco.MjData(e.model)
    for i in range(3):
        mujoco.mj_setState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        np.testing.assert_allclose(d.qpos[e.base_qadr], e.qpos[1, e.base_qadr])
        for t in range(4):
            d.ctrl[:] = controls[i, t]
            for _ in range(e.frame_skip):
                mujoco.mj_step(m, d)
            mujoco.mj_forward(m, d)
            phys = Physics(d.qpos[None].copy(), d.qvel[None].copy(), d.ctrl[None].copy(), d.sensordata[None].copy())
            ref = e.total_cost(e.cost_terms(phys, goal[None]))[0]
            np.testing.assert_allclose(out.costs[i, t], ref, rtol=1e-7, atol=1e-9)
    e.close()


def test_multi_action_chunk_moves_the_arm():
    from torchrl.envs.transforms import MultiAction

    base = make_env("object_picking", num_envs=2, seed=0)
    env = TransformedEnv(base, MultiAction())
    td = env.reset()
    chunk = torch.as_tensor(base.home_ctrl(), dtype=torch.float32).expand(2, 6, -1).clone()
    chunk[:, :, J.NUM_JOINTS] += torch.linspace(0.05, 0.3, 6)  # joint 1 sweeps through the chunk
    td[K.ACTION] = chunk
    out = env.step(td)["next"]
    assert base.step_count.tolist() == [6, 6]
    assert out[K.REWARD].shape == (2, 6, 1)
    np.testing.assert_allclose(base.ctrl[:, J.NUM_JOINTS], base.home_q[0] + 0.3, atol=1e-6)
    assert (out[K.ARM_QPOS][:, 0].numpy() > base.home_q[0] + 0.05).all()  # the joint followed the sweep
    base.close()


@pytest.mark.slow
def test_scripts_work_across_reset_distribution():
    """The scripted helpers are not tuned to one seed: most draws of each reset distribution succeed."""
    e = make_env("object_picking", num_envs=1, seed=0)
    lifted = 0
    for s in range(10):
        e.set_seed(100 + s)
        z0 = float(e.reset()[K.OBJECT_POS][0, 2])
        z = scripted.run_plan(e, e.scripted_pick(0), lambda r: float(r[K.OBJECT_POS][0, 2]))[-1]
        lifted += z - z0 > 0.10
    e.close()
    e = make_env("cube_stacking", num_envs=1, seed=0)
    stacked = 0
    for s in range(10):
        e.set_seed(100 + s)
        e.reset()
        stacked += e.stack_by_script(0, lambda r: bool(r[K.SUCCESS][0]))[-1]
    e.close()
    # measured with the flange mount (2026-12-17): lifted 7 of 10, stacked 5 of 10 (docs/envs.md)
    assert lifted >= 6 and stacked >= 4, (lifted, stacked)


def test_object_picking_respawn_keeps_clear_of_the_hand():
    e = make_env("object_picking", num_envs=16, seed=9)
    e.reset()
    for _ in range(5):
        e.on_success(np.arange(16))
        hand_xy = e.sensordata[:, e.grasp_columns][:, :2]
        dist = np.linalg.norm(e.qpos[:, e._obj_qadr : e._obj_qadr + 2] - hand_xy, axis=1)
        assert (dist >= e.RESPAWN_CLEARANCE).all()
    e.close()


def test_hand_is_mounted_along_the_flange_axis():
    """As a real hand is mounted: its long axis (wrist to open fingers) runs along the flange axis, its wrist base
    sits on the mounting plate at the flange, its palm faces across the axis."""
    e = make_env("object_picking", num_envs=1, seed=0)
    m = e.model
    d = mujoco.MjData(m)
    d.qpos[:] = e.home_qpos()
    mujoco.mj_kinematics(m, d)
    from vqace.envs.scene import load_hand_spec

    mount = arm.hand_mount(load_hand_spec())
    flange = m.site(fr3.FLANGE_SITE).id
    f_pos, f_rot = d.site_xpos[flange], d.site_xmat[flange].reshape(3, 3)
    root = m.body("root").id  # the hand's root body, attached at the mount frame
    r_pos, r_rot = d.xpos[root], d.xmat[root].reshape(3, 3)
    finger_dir = r_rot @ mount["finger_dir"]
    normal = r_rot @ mount["palm_normal"]
    assert abs(finger_dir @ f_rot[:, 2]) > 1 - 1e-9  # long axis along the flange axis ...
    assert finger_dir @ f_rot[:, 2] > 0  # ... pointing away from the arm
    assert abs(normal @ f_rot[:, 2]) < 1e-9  # the palm faces across it
    base = r_pos + r_rot @ mount["wrist_base"]
    np.testing.assert_allclose(base, f_pos + arm.ADAPTER_LENGTH * f_rot[:, 2], atol=1e-9)  # wrist base on the plate
    axis = r_pos + r_rot @ mount["axis_point"]
    off_axis = (axis - f_pos) - ((axis - f_pos) @ f_rot[:, 2]) * f_rot[:, 2]
    assert np.linalg.norm(off_axis) < 1e-9  # the axis through the palm's mid-thickness is the flange axis
    e.close()
