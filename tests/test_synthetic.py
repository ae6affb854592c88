"""Synthetic Rokoko-Studio-style recordings: deterministic, readable, human-like and wide-ranging motion."""

from __future__ import annotations

import numpy as np
import pytest

from vqace.data import synthetic
from vqace.data.bvh import parse_bvh, read_bvh
from vqace.data.synthetic import POSES, min_jerk, synthetic_bvh, write_synthetic_bvh


@pytest.fixture(scope="module")
def rec30(tmp_path_factory):
    return read_bvh(write_synthetic_bvh(tmp_path_factory.mktemp("syn") / "s.bvh", seconds=30, seed=3))


def test_deterministic_for_a_seed(tmp_path):
    a = write_synthetic_bvh(tmp_path / "a.bvh", seconds=3, seed=7).read_bytes()
    b = write_synthetic_bvh(tmp_path / "b.bvh", seconds=3, seed=7).read_bytes()
    c = write_synthetic_bvh(tmp_path / "c.bvh", seconds=3, seed=8).read_bytes()
    assert a == b and a != c


def test_rokoko_studio_file(tmp_path, rec30):
    f = write_synthetic_bvh(tmp_path / "s.bvh", seconds=2, fps=60, seed=0)
    data = parse_bvh(f.read_bytes(), str(f))
    names = [j.name for j in data.joints if not j.end_site]
    for n in ("Hips", "Spine2", "RightShoulder", "RightForeArm", "RightHand", "RightInHandIndex",
              "RightHandIndex3", "RightHandThumb3", "LeftHand", "LeftUpLeg", "RightToeBase"):  # fmt: skip
        assert n in names
    assert "LeftHandIndex1" not in names  # one glove: the other arm ends at its wrist
    assert data.joints[0].channels == synthetic.ROOT_CHANNELS
    assert all(j.channels == ("Yrotation", "Xrotation", "Zrotation") for j in data.joints[1:] if not j.end_site)
    assert data.motion.shape[0] == 120 and data.frame_time == pytest.approx(1 / 60)
    assert rec30.convention == "rokoko_studio" and rec30.hand == "right"
    assert any(n.startswith("units cm (detected: hand length 18.6 cm)") for n in rec30.notes)
    assert rec30.num_frames == 1800


@pytest.mark.parametrize("hand", ["left", "both"])
def test_left_and_both_hands(tmp_path, hand):
    f = write_synthetic_bvh(tmp_path / "s.bvh", seconds=4, seed=1, hand=hand)
    rec = read_bvh(f)
    assert rec.hand == ("left" if hand == "left" else "right")
    if hand == "both":
        left = read_bvh(f, hand="left")
        assert not np.allclose(left.keypoints, rec.keypoints)  # independent hands
    with pytest.raises(ValueError, match="hand"):
        synthetic_bvh(seconds=1, hand="third")


def test_flexion_spans_a_wide_range(rec30):
    kp = rec30.keypoints
    wrist_to_tip = np.linalg.norm(kp[:, [8, 12, 16, 20]] - kp[:, :1], axis=-1)  # (T, 4)
    full = wrist_to_tip.max(axis=0)
    assert np.all(wrist_to_tip.min(axis=0) < 0.5 * full), wrist_to_tip.min(axis=0) / full  # fists close the hand
    assert np.all(full > 0.15)  # and open hands straighten it
    pinch = np.linalg.norm(kp[:, 4] - kp[:, 8], axis=-1)
    assert pinch.min() < 0.015 and pinch.max() > 0.1  # thumb meets the index tip, and opens wide


def test_motion_is_smooth(rec30):
    kp = rec30.keypoints
    step = np.linalg.norm(np.diff(kp, axis=0), axis=-1).max()  # metres per frame at 60 fps
    assert step < 0.03
    acc = np.linalg.norm(np.diff(kp, 2, axis=0), axis=-1)
    assert np.percentile(acc, 99) < 0.01


def test_pose_library_and_min_jerk():
    assert {"fist", "pinch", "tripod", "open", "point", "power_grasp", "lateral_pinch", "ok_sign"} <= set(POSES)
    for p in POSES.values():
        assert np.all(p >= synthetic.LIMITS[:, 0]) and np.all(p <= synthetic.LIMITS[:, 1])
    s = np.linspace(0, 1, 101)
    m = min_jerk(s)
    assert m[0] == 0 and m[-1] == 1 and np.all(np.diff(m) >= 0)
    np.testing.assert_allclose(np.gradient(m, s)[[0, -1]], 0, atol=1e-3)  # zero velocity at both ends
    np.testing.assert_allclose(min_jerk(np.array([-1.0, 2.0])), [0.0, 1.0])


def test_contact_poses_bring_the_thumb_to_the_index_tip():
    data = synthetic_bvh(seconds=0.05, fps=40, seed=0)
    index = {j.name: i for i, j in enumerate(data.joints) if not j.end_site}
    from vqace.data.bvh import recording_from_bvh

    for name in ("pinch", "ok_sign"):
        m = np.zeros_like(data.motion[:2])
        m[:, 1] = 94.0
        for suffix, v in synthetic._hand_channels(np.repeat(POSES[name][None], 2, 0)).items():
            j = data.joints[index["Right" + suffix]]
            m[:, j.channel_start : j.channel_start + 3] = v
        data.motion = m
        kp = recording_from_bvh(data, "pose.bvh", allow_static=True).keypoints[0]
        assert np.linalg.norm(kp[4] - kp[8]) < 0.01, name


def test_motion_stats_of_a_sinusoid():
    """q = A sin(2 pi f t): mean |dq/dt| = 4 A f, mean |q(t + 1 s) - q(t)| = (4 A / pi) |sin(pi f)|."""
    fps, A, f = 500.0, 0.3, 0.5
    t = np.arange(int(41 * fps)) / fps  # whole periods of |cos| for both statistics
    q = np.stack([A * np.sin(2 * np.pi * f * t), np.zeros_like(t)], axis=1)  # a moving and a still joint
    s = synthetic.motion_stats(q, fps)
    assert s["speed"] == pytest.approx(4 * A * f / 2, rel=2e-3)  # averaged with the still joint
    assert s["disp_1s"] == pytest.approx(4 * A / np.pi * abs(np.sin(np.pi * f)) / 2, rel=2e-3)
    pooled = synthetic.pooled_motion_stats([q[:10000], q[10000:]], fps)  # no pair crosses the cut
    assert pooled["episodes"] == 2 and pooled["speed"] == pytest.approx(s["speed"], rel=1e-3)
    with pytest.raises(ValueError, match="shape"):
        synthetic.motion_stats(q[:1], fps)


def _converted_stats(folder, n: int) -> dict:
    from vqace.data.convert import ConvertOptions, convert
    from vqace.policies.vqace.data import load_frames

    paths = [write_synthetic_bvh(folder / f"s{i}.bvh", seconds=30, seed=i) for i in range(n)]
    convert(paths, folder / "ds", ConvertOptions(fps=50))
    table = load_frames(folder / "ds")
    q = table.state.double().numpy()
    return synthetic.pooled_motion_stats([q[table.ep_from[e] : table.ep_to[e]] for e in table.episodes], table.fps)


def test_converted_motion_is_calibrated_to_real_manipulation(tmp_path):
    """After conversion (Faive hand, 50 Hz, actuator space): about 0.10 rad over 1 s and 0.34 rad/s, as measured on
    real manipulation mocap (the generator before 2026-12-17: 0.230 rad, 0.32 rad/s)."""
    s = _converted_stats(tmp_path, 2)
    assert 0.07 < s["disp_1s"] < 0.15 and 0.26 < s["speed"] < 0.44, s
    # the old timing (grasp changes every 0.6-2 s, no adjustments, 1 deg tremor) moves about twice as far
    old = synthetic.MotionTiming(grasp_s=(0.15, 0.9), adjust_std=0.0, tremor_deg=1.0)
    t = np.arange(3000) / 50
    far = [synthetic.motion_stats(np.radians(synthetic.hand_pose_trajectory(t, np.random.default_rng(i), tm)[0]), 50)
           for i in range(2) for tm in (old, None)]  # fmt: skip
    assert far[0]["disp_1s"] > 1.6 * far[1]["disp_1s"] and far[2]["disp_1s"] > 1.6 * far[3]["disp_1s"]


@pytest.mark.slow
def test_demo_sized_motion_statistics(tmp_path):
    """The demo's 8 recordings of 30 s: within 20 % of the real manipulation figures (0.10 rad, 0.34 rad/s)."""
    s = _converted_stats(tmp_path, 8)
    assert 0.08 < s["disp_1s"] < 0.12 and 0.27 < s["speed"] < 0.41, s
