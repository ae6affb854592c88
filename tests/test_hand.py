"""The project's own hand (vqace/hand/assets/faive_like.xml) against the joint table and the real Faive P0 model."""

from __future__ import annotations

import logging
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vqace.errors import InputError
from vqace.hand import joints as J
from vqace.hand.model import (
    DEFAULT_MODEL,
    actuator_ids,
    check_hand_model,
    fingertip_positions,
    hand_model_hash,
    load_hand_model,
    load_mjcf,
)

REPO = Path(__file__).resolve().parents[1]
OBJ = mujoco.mjtObj


def _adr(m: mujoco.MjModel, joint: str) -> int:
    jid = mujoco.mj_name2id(m, OBJ.mjOBJ_JOINT, joint)
    assert jid >= 0, joint
    return int(m.jnt_qposadr[jid])


def _coupling_rows(m: mujoco.MjModel) -> list[tuple[int, int, float]]:
    """(a, b, c): q[a] must equal c * q[b], for every virt twin and both distal hinges."""
    rows = [(_adr(m, J.virt_joint(j.name)), _adr(m, j.name), 1.0) for j in J.JOINTS if j.rolling]
    for distal, follows in J.COUPLED_JOINTS.items():
        rows.append((_adr(m, distal), _adr(m, follows), J.COUPLING))
        rows.append((_adr(m, J.virt_joint(distal)), _adr(m, follows), J.COUPLING))
    return rows


def _coupling_error(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    return max(abs(d.qpos[a] - c * d.qpos[b]) for a, b, c in _coupling_rows(m))


@pytest.fixture(scope="module")
def hand() -> mujoco.MjModel:
    return load_hand_model()


def test_default_model_carries_the_joint_table(hand):
    check_hand_model(hand, "faive_like.xml")
    names = [mujoco.mj_id2name(hand, OBJ.mjOBJ_ACTUATOR, i) for i in range(hand.nu)]
    assert names == list(J.JOINT_NAMES)
    np.testing.assert_allclose(hand.actuator_ctrlrange, J.CTRL_RANGE)
    # each actuator drives the joint of the same name (the actuated hinge, not its _virt twin)
    for i, name in enumerate(J.JOINT_NAMES):
        assert hand.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        assert mujoco.mj_id2name(hand, OBJ.mjOBJ_JOINT, hand.actuator_trnid[i, 0]) == name
    # kp like P0: 1 on the two thumb base joints, 4 on pp2mp, 2 otherwise
    kp = hand.actuator_gainprm[actuator_ids(hand), 0]
    expected = [1 if j.name in ("root2thumb_base", "thumb_base2pp") else 4 if j.name.endswith("pp2mp") else 2 for j in J.JOINTS]
    np.testing.assert_allclose(kp, expected)
    for site in (*J.FINGERTIP_SITES, J.PALM_SITE):
        assert mujoco.mj_name2id(hand, OBJ.mjOBJ_SITE, site) >= 0, site
    for distal in J.COUPLED_JOINTS:
        for n in (distal, J.virt_joint(distal)):
            jid = mujoco.mj_name2id(hand, OBJ.mjOBJ_JOINT, n)
            np.testing.assert_allclose(hand.jnt_range[jid], J.DISTAL_RANGE)
    assert hand.opt.timestep == 0.002
    assert len(hand_model_hash()) == 16


def test_file_is_self_contained_primitives_under_one_root():
    root = ET.parse(DEFAULT_MODEL).getroot()
    assert root.find(".//include") is None
    assert not [e.tag for e in root.iter() if "file" in e.attrib], "the hand must not reference external files"
    assert root.find("asset") is None or root.find("asset").find("mesh") is None
    top = root.find("worldbody").findall("body")
    assert [b.get("name") for b in top] == ["root"]
    assert not root.find("worldbody").findall("geom")
    m = load_hand_model()
    assert m.nmesh == 0
    primitives = {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER}
    assert {int(t) for t in m.geom_type} <= {int(t) for t in primitives}


def test_same_kinematic_tree_as_p0(hand, p0_xml):
    p0 = load_mjcf(p0_xml)

    def names(m, obj, n):
        return {mujoco.mj_id2name(m, obj, i) for i in range(n)}

    assert names(hand, OBJ.mjOBJ_JOINT, hand.njnt) == names(p0, OBJ.mjOBJ_JOINT, p0.njnt)
    assert names(hand, OBJ.mjOBJ_BODY, hand.nbody) == names(p0, OBJ.mjOBJ_BODY, p0.nbody)
    for j in range(p0.njnt):
        name = mujoco.mj_id2name(p0, OBJ.mjOBJ_JOINT, j)
        k = mujoco.mj_name2id(hand, OBJ.mjOBJ_JOINT, name)
        parent_p0 = mujoco.mj_id2name(p0, OBJ.mjOBJ_BODY, p0.body_parentid[p0.jnt_bodyid[j]])
        parent_hand = mujoco.mj_id2name(hand, OBJ.mjOBJ_BODY, hand.body_parentid[hand.jnt_bodyid[k]])
        assert parent_p0 == parent_hand, name
        np.testing.assert_allclose(hand.jnt_range[k], p0.jnt_range[j], err_msg=name)


def test_fingertips_within_5mm_of_p0_over_200_random_settings(hand, p0_xml):
    p0 = load_mjcf(p0_xml)
    dh, dp = mujoco.MjData(hand), mujoco.MjData(p0)
    rng = np.random.default_rng(0)
    worst = np.zeros(5)
    for _ in range(200):
        c = rng.uniform(J.CTRL_LOW, J.CTRL_HIGH)
        err = np.linalg.norm(fingertip_positions(hand, dh, c) - fingertip_positions(p0, dp, c), axis=1)
        worst = np.maximum(worst, err)
    assert worst.max() < 0.005, dict(zip(J.FINGERS, worst))
    # and the fingertip frames are P0's too (same orientation)
    bid = lambda m, n: mujoco.mj_name2id(m, OBJ.mjOBJ_BODY, n)  # noqa: E731
    for n in (*J.FINGERTIP_BODIES, J.PALM_BODY):
        np.testing.assert_allclose(dh.xmat[bid(hand, n)], dp.xmat[bid(p0, n)], atol=1e-6, err_msg=n)


def _signed_distance(m: mujoco.MjModel, d: mujoco.MjData, g: int, p: np.ndarray) -> np.ndarray:
    """Signed distance (n,) from world points p (n, 3) to primitive geom g (box, capsule or cylinder)."""
    x = (p - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
    s, t = m.geom_size[g], m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(x[:, 2], -s[1], s[1])
        return np.linalg.norm(x - np.c_[0 * z, 0 * z, z], axis=1) - s[0]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        q = np.abs(x) - s
    else:
        assert t == mujoco.mjtGeom.mjGEOM_CYLINDER
        q = np.c_[np.linalg.norm(x[:, :2], axis=1) - s[0], np.abs(x[:, 2]) - s[1]]
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_primitives_cover_p0_meshes(hand, p0_xml):
    """Every vertex of every P0 mesh lies inside, or within 4 mm of, the primitives of the body of the same name."""
    p0 = load_mjcf(p0_xml)
    dh, dp = mujoco.MjData(hand), mujoco.MjData(p0)
    c = np.random.default_rng(3).uniform(J.CTRL_LOW, J.CTRL_HIGH)
    fingertip_positions(hand, dh, c)
    fingertip_positions(p0, dp, c)
    for g in np.flatnonzero(p0.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        mesh = p0.geom_dataid[g]
        verts = p0.mesh_vert[p0.mesh_vertadr[mesh] : p0.mesh_vertadr[mesh] + p0.mesh_vertnum[mesh]]
        world = dp.geom_xpos[g] + verts @ dp.geom_xmat[g].reshape(3, 3).T
        body = mujoco.mj_id2name(p0, OBJ.mjOBJ_BODY, p0.geom_bodyid[g])
        ours = np.flatnonzero(hand.geom_bodyid == mujoco.mj_name2id(hand, OBJ.mjOBJ_BODY, body))
        assert len(ours), body
        outside = np.min([_signed_distance(hand, dh, k, world) for k in ours], axis=0)
        name = mujoco.mj_id2name(p0, OBJ.mjOBJ_MESH, mesh)
        assert outside.max() < 0.004, (name, outside.max())


def test_tip_sites_sit_at_the_fingertip_bodies(hand):
    d = mujoco.MjData(hand)
    fingertip_positions(hand, d, (J.CTRL_LOW + J.CTRL_HIGH) / 2)
    for body, site in zip(J.FINGERTIP_BODIES, J.FINGERTIP_SITES):
        np.testing.assert_allclose(
            d.site_xpos[mujoco.mj_name2id(hand, OBJ.mjOBJ_SITE, site)],
            d.xpos[mujoco.mj_name2id(hand, OBJ.mjOBJ_BODY, body)],
            atol=1e-9,
        )
    # palm_center lies on the palmar (-z) side of the palm, between the finger bases and the wrist
    pc = d.site_xpos[mujoco.mj_name2id(hand, OBJ.mjOBJ_SITE, J.PALM_SITE)]
    assert pc[2] < 0.0 and 0.05 < pc[1] < 0.12


def test_position_control_reaches_commanded_configuration(hand):
    rng = np.random.default_rng(1)
    span = J.CTRL_HIGH - J.CTRL_LOW
    for _ in range(3):
        c = rng.uniform(J.CTRL_LOW + 0.1 * span, J.CTRL_HIGH - 0.1 * span)
        d = mujoco.MjData(hand)
        d.ctrl[:] = c
        worst = 0.0
        for _ in range(750):  # 1.5 s
            mujoco.mj_step(hand, d)
            worst = max(worst, _coupling_error(hand, d))
        q = d.qpos[[_adr(hand, n) for n in J.JOINT_NAMES]]
        # residual under gravity: the weakest joint (kp 1) holds the whole thumb
        np.testing.assert_allclose(q, c, atol=0.03)
        assert worst < 1e-3, worst
        # the physics lands where the P0-convention kinematics says it should
        tips = d.xpos[[mujoco.mj_name2id(hand, OBJ.mjOBJ_BODY, n) for n in J.FINGERTIP_BODIES]].copy()
        ref = fingertip_positions(hand, mujoco.MjData(hand), q)
        np.testing.assert_allclose(tips, ref, atol=1e-3)
        assert np.abs(d.qvel).max() < 0.05


@pytest.mark.parametrize("timestep", [0.002, 0.01])
def test_random_ctrl_stays_finite_and_coupled(hand, timestep):
    m = load_hand_model()
    m.opt.timestep = timestep
    d = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    every = max(1, round(0.1 / timestep))
    worst = 0.0
    for i in range(round(3.0 / timestep)):
        if i % every == 0:  # jumps between random targets, extremes included
            d.ctrl[:] = rng.uniform(J.CTRL_LOW, J.CTRL_HIGH)
            if i % (3 * every) == 0:
                d.ctrl[:] = np.where(rng.random(11) < 0.5, J.CTRL_LOW, J.CTRL_HIGH)
        mujoco.mj_step(m, d)
        worst = max(worst, _coupling_error(m, d))
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    assert worst < 1e-3, worst


def _scene(extra: str, wrist_quat: str = "1 0 0 0") -> mujoco.MjModel:
    """The hand attached with MjSpec under a wrist frame of a scene, as the envs do."""
    scene = mujoco.MjSpec.from_string(
        f"""<mujoco><option timestep="0.002"/><worldbody>
        <geom name="floor" type="plane" size="1 1 0.1" pos="0 0 -0.3"/>
        {extra}
        <frame name="wrist" quat="{wrist_quat}"/></worldbody></mujoco>"""
    )
    scene.attach(mujoco.MjSpec.from_file(str(DEFAULT_MODEL)), frame="wrist", prefix="hand/")
    return scene.compile()


def _hand_geoms(m: mujoco.MjModel) -> set[int]:
    return {g for g in range(m.ngeom) if (mujoco.mj_id2name(m, OBJ.mjOBJ_GEOM, g) or "").startswith("hand/")}


def test_attached_hand_holds_a_ball_in_the_upturned_cupped_palm():
    # wrist rotated 180 deg about y: the palm (-z in the hand frame) faces up; the ball is dropped from 4 cm
    m = _scene(
        '<body name="ball" pos="0.005 0.1 0.04"><freejoint/><geom name="ball" type="sphere" size="0.02" mass="0.03"/></body>',
        "0 0 1 0",
    )
    assert m.nu == 11 and mujoco.mj_name2id(m, OBJ.mjOBJ_ACTUATOR, "hand/root2index_pp") >= 0
    d = mujoco.MjData(m)
    d.ctrl[:] = [0.5, 0, 0] + [0.4] * 8  # fingers cupped
    ball = mujoco.mj_name2id(m, OBJ.mjOBJ_BODY, "ball")
    for _ in range(600):
        mujoco.mj_step(m, d)
    touching = {int(c.geom2 if c.geom1 == m.body_geomadr[ball] else c.geom1) for c in d.contact[: d.ncon]}
    names = {mujoco.mj_id2name(m, OBJ.mjOBJ_GEOM, g) for g in touching}
    assert "hand/palm_upper" in names and len(names) >= 2, names
    assert touching <= _hand_geoms(m), names  # resting on the hand only, not fallen to the floor
    palm = d.site_xpos[mujoco.mj_name2id(m, OBJ.mjOBJ_SITE, "hand/palm_center")]
    assert d.xpos[ball][2] > palm[2] and np.linalg.norm(d.xpos[ball][:2] - palm[:2]) < 0.05
    assert np.linalg.norm(d.cvel[ball]) < 0.01


@pytest.mark.parametrize("integrator", ["EULER", "IMPLICITFAST", "IMPLICIT", "RK4"])
def test_attached_hand_is_stable_at_dt_10ms_with_any_integrator(integrator):
    # what an MPC planner does: coarse steps, random targets, an object bouncing in the hand
    m = _scene(
        '<body name="ball" pos="0.005 0.1 0.04"><freejoint/><geom name="ball" type="sphere" size="0.02" mass="0.03"/></body>',
        "0 0 1 0",
    )
    m.opt.timestep = 0.01
    m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator}")
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    rows = _coupling_rows_prefixed(m)
    worst = 0.0
    for i in range(300):
        if i % 25 == 0:
            d.ctrl[:] = rng.uniform(J.CTRL_LOW, J.CTRL_HIGH)
        mujoco.mj_step(m, d)
        worst = max(worst, max(abs(d.qpos[a] - c * d.qpos[b]) for a, b, c in rows))
    assert np.isfinite(d.qpos).all()
    assert worst < 1e-3, worst


def test_fingers_do_not_collide_with_each_other_but_thumb_pairs_do(hand):
    d = mujoco.MjData(hand)
    d.ctrl[:] = J.CTRL_HIGH  # full fist: fingers fold into the palm and the thumb crosses them
    for _ in range(1000):
        mujoco.mj_step(hand, d)
    thumb = {g for g in range(hand.ngeom) if mujoco.mj_id2name(hand, OBJ.mjOBJ_GEOM, g).startswith("thumb_")}
    for c in d.contact[: d.ncon]:
        assert c.geom1 in thumb or c.geom2 in thumb, "only the thumb may touch other fingers"
    # the default contype/conaffinity exclude hand-hand contacts; only the explicit pairs create them
    hand_geoms = range(hand.ngeom)
    for g in hand_geoms:
        for h in hand_geoms:
            can = (hand.geom_contype[g] & hand.geom_conaffinity[h]) or (hand.geom_contype[h] & hand.geom_conaffinity[g])
            assert not can
    assert hand.npair > 0
    assert _coupling_error(hand, d) < 1e-3


def test_thumb_index_pinch_makes_pad_contact(hand):
    # an actuator setting whose P0-convention kinematics puts the thumb and index fingertips 4.4 mm apart
    c = np.array([1.271, 0.421, 0.456, 0.739, 0.215, 0, 0, 0, 0, 0, 0])
    tips = fingertip_positions(hand, mujoco.MjData(hand), c)
    assert np.linalg.norm(tips[0] - tips[1]) < 0.006
    d = mujoco.MjData(hand)
    d.ctrl[:] = c
    for _ in range(1000):
        mujoco.mj_step(hand, d)
    name = lambda g: mujoco.mj_id2name(hand, OBJ.mjOBJ_GEOM, g)  # noqa: E731
    pads = [c for c in d.contact[: d.ncon] if {name(c.geom1), name(c.geom2)} == {"thumb_dp", "index_dp"}]
    assert pads, "the pinch must press the thumb pad on the index pad"
    assert min(p.dist for p in pads) > -0.002  # they touch, they do not pass through
    assert pads[0].dim == 4  # torsional friction in the pinch


def test_fingertip_pads_have_torsional_friction_and_masses_are_realistic(hand):
    for f in J.FINGERS:
        g = mujoco.mj_name2id(hand, OBJ.mjOBJ_GEOM, f"{f}_dp")
        assert hand.geom_condim[g] >= 4 and hand.geom_friction[g][1] > 0
    root = mujoco.mj_name2id(hand, OBJ.mjOBJ_BODY, "root")
    hand_part = hand.body_mass.sum() - hand.body_mass[root]
    assert abs(hand_part - 0.106) < 0.005, hand_part  # P0: the hand part weighs 106 g
    assert (hand.dof_damping > 0).all() and (hand.dof_armature > 0).all()


def test_closing_on_an_obstacle_keeps_the_coupling():
    # a fixed block in front of the palm stops the fingers half-way: actuators push at their force limit
    m = _scene('<geom name="block" type="box" size="0.06 0.01 0.02" pos="0 0.2 -0.035"/>')
    d = mujoco.MjData(m)
    d.ctrl[:] = J.CTRL_HIGH
    hand_geoms = _hand_geoms(m)
    block = mujoco.mj_name2id(m, OBJ.mjOBJ_GEOM, "block")
    worst = 0.0
    rows = _coupling_rows_prefixed(m)
    for _ in range(750):
        mujoco.mj_step(m, d)
        worst = max(worst, max(abs(d.qpos[a] - c * d.qpos[b]) for a, b, c in rows))
    pairs = {(int(c.geom1), int(c.geom2)) for c in d.contact[: d.ncon]}
    assert any(block in p and (set(p) & hand_geoms) for p in pairs), "fingers must press on the block"
    assert np.isfinite(d.qpos).all()
    assert worst < 1e-3, worst


def _coupling_rows_prefixed(m: mujoco.MjModel) -> list[tuple[int, int, float]]:
    def adr(n: str) -> int:
        return int(m.jnt_qposadr[mujoco.mj_name2id(m, OBJ.mjOBJ_JOINT, "hand/" + n)])

    rows = [(adr(J.virt_joint(j.name)), adr(j.name), 1.0) for j in J.JOINTS if j.rolling]
    for distal, follows in J.COUPLED_JOINTS.items():
        rows += [(adr(distal), adr(follows), J.COUPLING), (adr(J.virt_joint(distal)), adr(follows), J.COUPLING)]
    return rows


def test_loading_p0_logs_what_it_changed(p0_xml, caplog):
    with caplog.at_level(logging.WARNING, logger="vqace.hand.model"):
        m = load_hand_model(p0_xml)
    assert m.nu == 11
    assert any("collision" in r.getMessage() and "faive_metadata.xml" in r.getMessage() for r in caplog.records)


def test_model_missing_names_raises_input_error_naming_them(tmp_path):
    spec = mujoco.MjSpec.from_file(str(DEFAULT_MODEL))
    spec.actuator("root2index_pp").name = "index_flex"
    spec.body("pinky_fingertip").name = "pinky_end"
    path = tmp_path / "renamed.xml"
    path.write_text(spec.to_xml())
    with pytest.raises(InputError) as err:
        load_hand_model(path)
    msg = str(err.value)
    assert msg.startswith(str(path)) and "root2index_pp" in msg and "pinky_fingertip" in msg
    assert "root2thumb_base" not in msg


def test_missing_file_raises_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_hand_model(tmp_path / "nope.xml")


def _bench_hand():
    """bench/hand.py as a module (bench/ is not a package)."""
    sys.path.insert(0, str(REPO / "bench"))
    try:
        import hand as bench_hand
    finally:
        sys.path.pop(0)
    return bench_hand


def test_bench_measure_reports_the_figures(p0_xml):
    bench_hand = _bench_hand()
    out = bench_hand.measure(seconds=0.4, slices=2, p0_path=p0_xml)
    for k in ("hand_steps_per_s", "p0_steps_per_s", "hand_speed_ratio", "rollout_speed_ratio"):
        assert out[k] > 0, k
    assert out["hand_max_coupling_error_rad"] < 1e-3
    missing = bench_hand.measure(seconds=0.2, slices=2, p0_path=p0_xml.parent / "absent.xml")
    assert missing["p0_steps_per_s"] is None and "absent.xml" in missing["p0_missing"]


@pytest.mark.slow
def test_hand_is_3x_faster_than_p0(p0_xml):
    bench_hand = _bench_hand()
    out = bench_hand.measure(seconds=60, slices=10, p0_path=p0_xml)
    assert out["hand_speed_ratio"] >= 3.0, out
