"""The FR3 arm: MuJoCo kinematics against a direct DH computation, limits, actuators, the hand mount and the IK."""

from __future__ import annotations

import vqace.envs  # noqa: F401  (isort: skip) loads triton before MuJoCo's OSMesa; see vqace/envs/__init__.py

import math

import mujoco
import numpy as np
import pytest

from vqace.envs import fr3


def dh_reference(q: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Craig's modified DH chain, written out as 4x4 matrices: frames 1..7 (7 of (4, 4)) and the flange (4, 4)."""
    frames, T = [], np.eye(4)
    for i in range(7):
        a, d, alpha = fr3.DH_A[i], fr3.DH_D[i], fr3.DH_ALPHA[i]
        ca, sa, cq, sq = math.cos(alpha), math.sin(alpha), math.cos(q[i]), math.sin(q[i])
        A = np.array(
            [
                [cq, -sq, 0.0, a],
                [sq * ca, cq * ca, -sa, -d * sa],
                [sq * sa, cq * sa, ca, d * ca],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
        frames.append(T.copy())
    flange = T.copy()
    flange[:3, 3] += T[:3, 2] * fr3.FLANGE_D
    return frames, flange


def _bare_arm() -> tuple[mujoco.MjModel, mujoco.MjData]:
    spec = mujoco.MjSpec()
    fr3.add_fr3(spec.worldbody)
    fr3.add_fr3_actuators(spec)
    model = spec.compile()
    return model, mujoco.MjData(model)


def test_dh_table_matches_franka_documentation():
    # The published table (a, d, alpha per joint) and limits, restated so that a typo in the module shows up here.
    np.testing.assert_allclose(fr3.DH_A, [0, 0, 0, 0.0825, -0.0825, 0, 0.088])
    np.testing.assert_allclose(fr3.DH_D, [0.333, 0, 0.316, 0, 0.384, 0, 0])
    np.testing.assert_allclose(fr3.DH_ALPHA, np.array([0, -1, 1, 1, -1, 1, 1]) * math.pi / 2)
    assert fr3.FLANGE_D == 0.107
    np.testing.assert_allclose(fr3.JOINT_RANGE[3], [-3.0421, -0.1518])
    np.testing.assert_allclose(fr3.JOINT_RANGE[5], [0.5445, 4.5169])


def test_forward_kinematics_matches_dh_at_random_configurations():
    model, data = _bare_arm()
    rng = np.random.default_rng(0)
    body_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in fr3.LINK_NAMES[1:]]
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, fr3.FLANGE_SITE)
    for _ in range(50):
        q = rng.uniform(fr3.JOINT_LOW, fr3.JOINT_HIGH)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        frames, flange = dh_reference(q)
        for bid, T in zip(body_ids, frames):
            np.testing.assert_allclose(data.xpos[bid], T[:3, 3], atol=1e-6)
            np.testing.assert_allclose(data.xmat[bid].reshape(3, 3), T[:3, :3], atol=1e-6)
        np.testing.assert_allclose(data.site_xpos[sid], flange[:3, 3], atol=1e-6)
        np.testing.assert_allclose(data.site_xmat[sid].reshape(3, 3), flange[:3, :3], atol=1e-6)


def test_ready_pose_flange_position():
    # Franka's ready pose puts the flange 0.307 m in front of the base at 0.590 m height, pointing down.
    model, data = _bare_arm()
    data.qpos[:] = fr3.READY_Q
    mujoco.mj_kinematics(model, data)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, fr3.FLANGE_SITE)
    np.testing.assert_allclose(data.site_xpos[sid], [0.3069, 0.0, 0.5903], atol=1e-3)
    np.testing.assert_allclose(data.site_xmat[sid].reshape(3, 3)[:, 2], [0, 0, -1], atol=1e-9)


def test_joint_limits_actuators_and_masses():
    model, _ = _bare_arm()
    qadr, dadr, aids = fr3.arm_indices(model)
    jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in fr3.ARM_JOINT_NAMES]
    np.testing.assert_allclose(model.jnt_range[jids], fr3.JOINT_RANGE)
    assert model.jnt_limited[jids].all()
    np.testing.assert_allclose(model.actuator_ctrlrange[aids], fr3.JOINT_RANGE)
    np.testing.assert_allclose(model.actuator_forcerange[aids, 1], fr3.TORQUE_LIMIT)
    np.testing.assert_allclose(model.actuator_gainprm[aids, 0], fr3.KP)
    np.testing.assert_allclose(model.actuator_biasprm[aids, 1], -fr3.KP)
    np.testing.assert_allclose(model.actuator_biasprm[aids, 2], -fr3.KV)
    np.testing.assert_allclose(model.dof_armature[dadr], fr3.ARMATURE)
    link_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in fr3.LINK_NAMES[1:]]
    np.testing.assert_allclose(model.body_mass[link_ids], fr3.LINK_MASS, rtol=1e-9)


def test_arm_geoms_never_collide_with_each_other_but_with_default_geoms():
    model, _ = _bare_arm()
    arm_geoms = [g for g in range(model.ngeom) if model.geom(g).name.startswith("fr3_")]
    assert arm_geoms
    for g in arm_geoms:
        ct, ca = model.geom_contype[g], model.geom_conaffinity[g]
        assert not (ct & ca)  # two arm geoms: no bit matches
        assert (ct & 1) or (1 & ca)  # against a default contype=conaffinity=1 geom: collides


def test_position_control_holds_a_target_under_gravity():
    model, data = _bare_arm()
    model.opt.timestep = 0.002
    _, _, aids = fr3.arm_indices(model)
    target = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5])
    data.qpos[:] = fr3.READY_Q
    data.ctrl[aids] = target
    for _ in range(1500):  # 3 s
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos, target, atol=2e-3)
    assert np.abs(data.qvel).max() < 1e-2


def test_ik_reaches_a_pose():
    model, data = _bare_arm()
    rng = np.random.default_rng(1)
    target_q = np.clip(fr3.READY_Q + rng.normal(0, 0.3, 7), fr3.JOINT_LOW, fr3.JOINT_HIGH)
    data.qpos[:] = target_q
    mujoco.mj_kinematics(model, data)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, fr3.FLANGE_SITE)
    pos, mat = data.site_xpos[sid].copy(), data.site_xmat[sid].reshape(3, 3).copy()
    q, err = fr3.solve_ik(model, data, fr3.FLANGE_SITE, pos, mat, q_init=fr3.READY_Q)
    assert err < 1e-3
    np.testing.assert_allclose(data.site_xpos[sid], pos, atol=1e-3)
    assert np.all(q >= fr3.JOINT_LOW) and np.all(q <= fr3.JOINT_HIGH)
    with pytest.raises(ValueError, match="no_such_site"):
        fr3.solve_ik(model, data, "no_such_site", pos)
