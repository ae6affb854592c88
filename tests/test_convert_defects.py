"""Converter defects found with real third-party recordings (issue 9, part 3): static fingers behind a leading
pose frame, repeated samples, fast wrist turns, motion the hand cannot follow, per-finger flexion fidelity."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from vqace.data import convert as C
from vqace.data.recording import STATIC_FINGER_THRESHOLD, Recording, finger_motion, hand_local
from vqace.errors import BVHError

FPS = 50
_FINGER_JOINT = re.compile(r"(Left|Right)(Hand(Thumb|Index|Middle|Ring|Pinky)\d|InHand\w+)$")


# ------------------------------------------------------------------------------------- 1. static behind a pose frame
def _tpose_first_row(src: Path, dst: Path) -> Path:
    """Copy a BVH file with the finger channels of its first motion row set to 0 (a T-pose frame)."""
    head, motion = src.read_text().split("MOTION", 1)
    names = re.findall(r"(?:ROOT|JOINT)\s+(\S+)", head)
    counts = [int(c) for c in re.findall(r"CHANNELS\s+(\d+)", head)]
    starts = np.cumsum([0, *counts])[:-1]
    lines = motion.split("\n")
    first = next(i for i, line in enumerate(lines) if line.strip().lower().startswith("frame time")) + 1
    row = lines[first].split()
    edited = 0
    for name, start, count in zip(names, starts, counts):
        if _FINGER_JOINT.match(name):
            row[start : start + count] = ["0.0"] * count
            edited += 1
    assert edited >= 30, edited  # both hands' finger joints
    lines[first] = " ".join(row)
    dst.write_text(head + "MOTION" + "\n".join(lines))
    return dst


def test_tpose_first_frame_then_frozen_fingers_is_refused(glove_dir, tmp_path):
    """The real suit recording (fingers constant) with a T-pose first frame: judged over all frames its fingers
    "move" (the jump out of the T-pose), so a plain check would pass it; the robust check refuses it."""
    from vqace.data.bvh import read_bvh

    path = _tpose_first_row(glove_dir / "rokoko_animateddrawings" / "jesse_dance.bvh", tmp_path / "tpose.bvh")
    rec = read_bvh(path, allow_static=True)
    local = hand_local(rec.keypoints)
    assert np.linalg.norm(local - local[:1], axis=-1).max() > 10 * STATIC_FINGER_THRESHOLD  # the jump is there
    with pytest.raises(BVHError, match=r"fingers do not move .*after leaving out 1 leading pose frame.*--allow-static"):
        read_bvh(path)
    assert any("leading pose frame" in n and "(allowed)" in n for n in rec.notes)


def test_small_real_finger_motion_still_counts_as_moving():
    """A hand whose fingers spread by 3 degrees (the leapjs clips' smallest motion) is not static, and a leading
    pose frame is left out only when everything after it is frozen."""
    from vqace.data.synthetic import synthetic_bvh
    from vqace.data.bvh import recording_from_bvh

    kp = recording_from_bvh(synthetic_bvh(seconds=2, seed=0), "s.bvh").keypoints
    still = np.repeat(kp[:1], 100, axis=0)
    assert finger_motion(still).static
    wiggle = still.copy()
    ang = np.deg2rad(3.0) * np.sin(np.linspace(0, 2 * np.pi, 100))  # index finger about its MCP, in the palm plane
    mcp = still[:, 5]
    for k in (6, 7, 8):
        d = still[:, k] - mcp
        c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
        axis = np.cross(still[0, 5] - still[0, 17], still[0, 9] - still[0, 0])
        axis /= np.linalg.norm(axis)
        wiggle[:, k] = mcp + c * d + s * np.cross(axis, d) + (1 - c) * (d @ axis)[:, None] * axis
    m = finger_motion(wiggle)
    assert not m.static and m.lead == 0
    pose = still.copy()
    pose[0, 1:] += 0.02  # one odd leading frame
    m = finger_motion(pose)
    assert m.static and m.lead == 1
    pose[50, 8] += 0.01  # and a real motion later: judged over everything
    assert not finger_motion(pose).static


#: Leap Motion JSON clips quick enough to read in the default run (the others take 1-7 s each to decompress).
QUICK_LEAPJS = ("wave.json.lz", "gun.json.lz", "finger-tap-54fps.json.lz")


def _check_real_recordings_convert(glove_dir: Path, quick: bool) -> None:
    from vqace.data.convert import ConvertOptions, collect_inputs, read_any

    opts = ConvertOptions()
    seen = 0
    for path in collect_inputs([glove_dir]):
        if quick and path.parent.name == "leapmotion_leapjs" and path.name not in QUICK_LEAPJS:
            continue
        if path.name == "jesse_dance.bvh":
            with pytest.raises(BVHError, match="fingers do not move"):
                read_any(path, opts)
            continue
        rec = read_any(path, opts)
        assert rec.keypoints is not None and not finger_motion(rec.keypoints).static, path
        seen += 1
    assert seen >= (12 + len(QUICK_LEAPJS) if quick else 25), seen


def test_real_recordings_convert_but_the_suit(glove_dir):
    """Default flags: the jaanga BVH clips and three leapjs clips (the leapjs clips' smallest finger motion is about
    3 degrees) pass the static check; the suit recording does not."""
    _check_real_recordings_convert(glove_dir, quick=True)


@pytest.mark.slow
def test_every_real_recording_but_the_suit_converts(glove_dir):
    """Default flags: every file in ../shared/data/glove reads (static check passed), except the suit recording."""
    _check_real_recordings_convert(glove_dir, quick=False)


# ------------------------------------------------------------------------------------------- 2. repeated samples
def _synthetic_keypoints(seconds: float, fps: float, seed: int) -> Recording:
    from vqace.data.bvh import recording_from_bvh
    from vqace.data.synthetic import synthetic_bvh

    return recording_from_bvh(synthetic_bvh(seconds=seconds, fps=fps, seed=seed), "synthetic.bvh")


def _staircase_metrics(q: np.ndarray, truth: np.ndarray) -> tuple[int, float, float]:
    """(frame-to-frame joint jumps over 0.1 rad, mean |second difference| (rad), mean |q - truth| (rad))."""
    n = min(len(q), len(truth))
    return (int((np.abs(np.diff(q, axis=0)) > 0.1).sum()), float(np.abs(np.diff(q, 2, axis=0)).mean()),
            float(np.abs(q[:n] - truth[:n]).mean()))


def _clenching(times: np.ndarray) -> np.ndarray:
    """(T, 21, 3) at any times: the four fingers of the open hand flexing at the MCP, 0 to 80 degrees at 1.63 Hz
    (a quick clench)."""
    hand = _open_hand()
    angles = np.deg2rad(40.0) * (1.0 - np.cos(2 * np.pi * 1.63 * np.asarray(times)))
    kp = np.repeat(hand[None], len(angles), axis=0)
    for mcp in (5, 9, 13, 17):
        kp[:, mcp + 1 : mcp + 4] = _flex(hand, mcp, 0, angles)[:, mcp + 1 : mcp + 4]
    return kp


def _write_db3(path: Path, stamps: np.ndarray, kp: np.ndarray) -> Path:
    """A rosbag2 folder (sqlite3 storage) written with ``rosbags``: keypoints as Float32MultiArray on /ingress/mano."""
    pytest.importorskip("rosbags", reason="rosbags (the .db3 reader's library) is not installed")
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from vqace.data import mcap_io as M

    store = get_typestore(Stores.ROS2_HUMBLE)
    msg, layout = store.types[M.FLOAT32_MULTI_ARRAY], store.types["std_msgs/msg/MultiArrayLayout"]
    with Writer(path, version=8) as w:
        conn = w.add_connection(M.DEFAULT_TOPIC, M.FLOAT32_MULTI_ARRAY, typestore=store)
        for t, k in zip(stamps, kp):
            data = msg(layout=layout(dim=[], data_offset=0), data=k.ravel().astype(np.float32))
            w.write(conn, int(round(t * 1e9)) + 10**18, store.serialize_cdr(data, M.FLOAT32_MULTI_ARRAY))
    return path


@pytest.mark.parametrize("container", ["mcap", "db3"])
def test_repeated_samples_in_a_bag_are_not_a_staircase(tmp_path, container):
    """Messages at 200 Hz whose keypoints change at 26 Hz (each message repeats the tracker's latest sample), in an
    MCAP file and in a ROS 2 sqlite3 bag written with rosbags: the converter resamples on the new samples only,
    says so, and the trajectory matches the smooth motion; interpolating through the repeats (what it did before)
    gives jumps and several times the acceleration."""
    from vqace.data import mcap_io as M
    from vqace.data.resample import resample
    from vqace.data.retarget import Retargeter

    seconds = 4.0
    updates = np.arange(0.0, seconds, 1 / 26)
    stamps = np.arange(0.0, updates[-1] + 1e-9, 1 / 200)
    latest = np.searchsorted(updates, stamps + 1e-9, side="right") - 1  # (messages,) the update each one carries
    kp = _clenching(updates)[latest]
    if container == "mcap":
        path = M.write_mcap(tmp_path / "repeats.mcap", stamps, np.zeros((len(stamps), 11)), keypoints=kp)
    else:
        path = _write_db3(tmp_path / "repeats", stamps, kp)
    bag = C.read_any(path, C.ConvertOptions(fps=FPS))
    assert bag.num_frames == len(stamps)
    rt = Retargeter()
    ep = C.convert_recording(bag, C.ConvertOptions(fps=FPS), lambda: rt)
    n_new = len(np.unique(latest))
    assert n_new == len(updates) - 1  # every update but the last is published, and they all differ
    assert any(re.match(rf"{bag.num_frames - n_new} of {bag.num_frames} messages repeat the previous sample", n)
               for n in ep.info["notes"]), ep.info["notes"]
    truth = rt.retarget(_clenching(np.arange(ep.q.shape[0]) / FPS)).q
    jumps_new, acc_new, err_new = _staircase_metrics(ep.q, truth)
    jumps_old, acc_old, err_old = _staircase_metrics(rt.retarget(resample(bag.keypoints, bag.times, FPS)).q, truth)
    _, acc_true, _ = _staircase_metrics(truth, truth)
    assert jumps_new == 0 and jumps_old >= 5, (jumps_new, jumps_old)
    assert acc_new < 1.3 * acc_true and acc_old > 2.5 * acc_new, (acc_new, acc_old, acc_true)
    assert err_new < 0.3 * err_old, (err_new, err_old)


def test_joint_state_repeats_are_resampled_on_the_new_samples(tmp_path):
    from vqace.data import mcap_io as M

    t_new = np.arange(0.0, 2.0, 1 / 20)
    q_new = 0.4 + 0.3 * np.sin(2 * np.pi * 0.5 * t_new)[:, None] * np.ones(11)
    stamps = np.arange(0.0, t_new[-1] + 1e-9, 1 / 100)
    q = q_new[np.searchsorted(t_new, stamps + 1e-9, side="right") - 1]
    ep = C.convert_recording(M.read_mcap(M.write_mcap(tmp_path / "js.mcap", stamps, q)), C.ConvertOptions(fps=FPS),
                             lambda: None)
    grid = np.arange(ep.q.shape[0]) / FPS
    np.testing.assert_allclose(ep.q[:, 3], np.interp(grid, t_new, q_new[:, 3]), atol=1e-5)
    assert any("repeat the previous sample" in n for n in ep.info["notes"])


# ------------------------------------------------------------------------------------------- 3. fast wrist turns
def _rotate(points: np.ndarray, axis: np.ndarray, angle: np.ndarray, centre: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_rotvec(np.asarray(angle)[:, None] * axis / np.linalg.norm(axis)).as_matrix()  # (T, 3, 3)
    return centre + np.einsum("tij,tkj->tki", rot, points[None] - centre)


def test_fast_wrist_turn_does_not_deform_the_hand():
    """A rigid hand turning 120 degrees about the forearm between two 30 Hz frames: resampled in the wrist frame,
    the hand stays rigid and the retargeted joints stay put; world-frame interpolation shrinks the hand on the
    chord and the joints spike."""
    from vqace.data.resample import resample, resample_keypoints
    from vqace.data.retarget import Retargeter

    hand = _synthetic_keypoints(1.0, 30.0, seed=5).keypoints[10]  # one pose, held rigid
    times = np.arange(12) / 30.0
    angle = np.where(np.arange(12) < 6, 0.0, np.deg2rad(120.0))  # the turn happens between frames 5 and 6
    axis = hand[9] - hand[0]  # pronation: about the forearm / middle metacarpal
    kp = _rotate(hand, axis, angle, hand[0])
    rec = Recording(source=Path("turn.mcap"), times=times, keypoints=kp)
    rt = Retargeter()
    ep = C.convert_recording(rec, C.ConvertOptions(fps=FPS), lambda: rt)
    size = np.linalg.norm(ep.keypoints - ep.keypoints[:, :1], axis=-1)  # (T', 21) distances from the wrist
    np.testing.assert_allclose(size, size[:1].repeat(len(size), 0), atol=1e-5)
    spike_new = np.abs(ep.q - ep.q[0]).max()
    world = rt.retarget(resample(kp, times, FPS)).q
    spike_old = np.abs(world - world[0]).max()
    assert spike_new < 0.02 and spike_old > 0.1, (spike_new, spike_old)


# --------------------------------------------------------------------------- 5. which joint bends: a pinky sweep
def _open_hand() -> np.ndarray:
    """(21, 3) a human hand (the synthetic generator's most open frame) with every finger straightened along its
    metacarpal (wrist -> MCP), bone lengths kept."""
    from vqace.data.retarget import human_flexion

    kp = _synthetic_keypoints(3.0, 60.0, seed=0).keypoints
    hand = kp[np.argmin(human_flexion(kp).sum(axis=1))].copy()
    for mcp in (5, 9, 13, 17):
        along = (hand[mcp] - hand[0]) / np.linalg.norm(hand[mcp] - hand[0])
        for k in range(mcp, mcp + 3):
            hand[k + 1] = hand[k] + np.linalg.norm(hand[k + 1] - hand[k]) * along
    return hand


def _flex(hand: np.ndarray, mcp: int, joint: int, angles: np.ndarray) -> np.ndarray:
    """(T, 21, 3): the hand with one finger flexed by ``angles`` (T,) radians at one joint (0 = MCP, 1 = PIP) only,
    about the hand's lateral axis, towards the palm."""
    from vqace.data.recording import hand_frames
    from vqace.data.retarget import Retargeter

    frame = hand_frames(hand[None])[0]
    towards_palm = Retargeter()._flex_sign * frame[:, 2]
    pivot = mcp + joint
    out = np.repeat(hand[None], len(angles), axis=0)
    probe = np.array([0.0, 0.5])
    for sign in (1.0, -1.0):  # the rotation sense that moves the tip towards the palm
        tip = _rotate(hand[mcp + 3 : mcp + 4], sign * frame[:, 0], probe, hand[pivot])[1, 0]
        if (tip - hand[mcp + 3]) @ towards_palm > 0:
            out[:, pivot + 1 : mcp + 4] = _rotate(hand[pivot + 1 : mcp + 4], sign * frame[:, 0], angles, hand[pivot])
            return out
    raise AssertionError("no rotation sense flexes the finger")


def _finger_sweep(hand: np.ndarray, mcp: int, joint: int, degrees: float, frames: int = 60) -> np.ndarray:
    """(frames, 21, 3): one finger flexed from straight to ``degrees`` at one joint only (:func:`_flex`)."""
    return _flex(hand, mcp, joint, np.deg2rad(np.linspace(0.0, degrees, frames)))


@pytest.mark.parametrize("joint", [0, 1])
def test_pinky_flexion_at_one_joint_bends_the_matching_robot_joint(joint):
    """The human pinky bends at the MCP only (or at the PIP only): the robot's pinky bends its MCP (its PIP), not
    the other one. Fingertip keyvectors alone got the MCP sweep wrong (the robot's pinky is longer than the scaled
    human's and cannot spread sideways, so the tip was reached by bending the PIP)."""
    from vqace.data.retarget import Retargeter
    from vqace.hand import joints as J

    kp = _finger_sweep(_open_hand(), 17, joint, 75.0)
    rec = Recording(source=Path("pinky_sweep.npz"), times=np.arange(len(kp)) / FPS, keypoints=kp)
    rt = Retargeter()
    ep = C.convert_recording(rec, C.ConvertOptions(fps=FPS), lambda: rt)
    mcp, pip = ep.q[:, J.JOINT_NAMES.index("root2pinky_pp")], ep.q[:, J.JOINT_NAMES.index("pinky_pp2mp")]
    bent, other = (mcp, pip) if joint == 0 else (pip, mcp)
    assert bent[-1] > 0.5 and np.abs(other).max() < 0.1, (mcp[[0, 30, -1]], pip[[0, 30, -1]])
    assert np.corrcoef(np.arange(len(bent)), bent)[0, 1] > 0.95  # bends steadily with the human
    if joint == 0:  # without the split term: the old defect, most of the bend at the PIP
        old = Retargeter(angle_weight=0.0).retarget(kp).q
        assert old[-1, J.JOINT_NAMES.index("pinky_pp2mp")] > 0.3


# ------------------------------------------------------------------------ 4. motion the hand cannot follow: a warning
def _spread_sweep(frames: int = 150) -> np.ndarray:
    """(frames, 21, 3): the open hand spreading its fingers wide and back (abduction, which the robot hand has no
    joint for), the four fingers bent 20 degrees backwards at the MCP, as a splayed hand is."""
    from vqace.data.recording import hand_frames
    from vqace.data.retarget import Retargeter

    hand = _open_hand()
    frame = hand_frames(hand[None])[0]
    towards_palm = Retargeter()._flex_sign * frame[:, 2]
    spread = 0.5 + 0.5 * np.sin(np.linspace(0, 4 * np.pi, frames))
    kp = np.repeat(hand[None], frames, axis=0)
    for base, degrees in ((1, 40), (5, 45), (9, 15), (13, -40), (17, -60)):
        kp[:, base + 1 : base + 4] = _rotate(hand[base + 1 : base + 4], frame[:, 2], np.deg2rad(degrees) * spread,
                                             hand[base])  # fmt: skip
        if base == 1:
            continue
        for sign in (1.0, -1.0):  # backwards: the sense that moves the tip away from the palm
            back = np.stack([_rotate(kp[t, base + 1 : base + 4], sign * frame[:, 0], np.deg2rad([20.0]), hand[base])[0]
                             for t in range(frames)])  # fmt: skip
            if (back[0, -1] - kp[0, base + 3]) @ towards_palm < 0:
                kp[:, base + 1 : base + 4] = back
                break
    return kp


def test_motion_the_hand_cannot_follow_is_warned_about(tmp_path, caplog):
    """A finger-spreading sweep converts (it is valid input) but with a warning naming the error and the joints
    that sit at a limit most of the time, in the summary and the log; ordinary motion gets none."""
    from vqace.data.retarget import Retargeter

    rt = Retargeter()
    kp = _spread_sweep()
    rec = Recording(source=tmp_path / "spread.npz", times=np.arange(len(kp)) / FPS, keypoints=kp)
    with caplog.at_level("WARNING", logger="vqace.data.convert"):
        ep = C.convert_recording(rec, C.ConvertOptions(fps=FPS), lambda: rt)
    (warning,) = ep.info["warnings"]
    assert f"mean keyvector error {ep.info['retarget_err_mean_mm']:.1f} mm" in warning
    assert ep.info["retarget_err_mean_mm"] > 30
    named = re.findall(r"(\w+) \((\d+) %\)", warning)
    assert len(named) >= 4 and all(int(pct) > 50 for _, pct in named), warning
    assert "spread.npz" in caplog.text and "cannot follow" in caplog.text
    summary = C.ConvertSummary(out=tmp_path / "ds", repo_id="local/ds", fps=FPS, episodes=[ep])
    assert any(line.startswith("    warning: the hand cannot follow") for line in summary.lines())

    ordinary = _synthetic_keypoints(4.0, 60.0, seed=2)
    assert "warnings" not in C.convert_recording(ordinary, C.ConvertOptions(fps=FPS), lambda: rt).info


# ------------------------------------------------------------------------------ 5. per-finger fidelity in the summary
def test_flexion_fidelity_per_finger_in_the_summary(tmp_path):
    """Pearson r of the human's and the robot's summed flexion, per finger: in each episode's record and the
    summary; fingers whose human flexion varies by less than 1 degree are left out (None, "n/a")."""
    from vqace.data.retarget import Retargeter, flexion_correlations, human_flexion, robot_flexion
    from vqace.hand import joints as J

    kp = _finger_sweep(_open_hand(), 17, 0, 75.0)
    rec = Recording(source=tmp_path / "pinky.npz", times=np.arange(len(kp)) / FPS, keypoints=kp)
    ep = C.convert_recording(rec, C.ConvertOptions(fps=FPS), lambda: Retargeter())
    corr = ep.info["flexion_corr"]
    assert list(corr) == list(J.FINGERS)
    assert corr["pinky"] > 0.95 and all(corr[f] is None for f in J.FINGERS[:4]), corr
    # by hand: the robot's pinky flexion is twice the sum of its two commands (rolling joints)
    human = human_flexion(ep.keypoints)[:, 4]
    robot = 2 * (ep.q[:, J.JOINT_NAMES.index("root2pinky_pp")] + ep.q[:, J.JOINT_NAMES.index("pinky_pp2mp")])
    assert corr["pinky"] == pytest.approx(float(np.corrcoef(human, robot)[0, 1]), abs=1e-5)
    np.testing.assert_allclose(robot_flexion(ep.q)[:, 4], robot, atol=1e-6)
    summary = C.ConvertSummary(out=tmp_path / "ds", repo_id="local/ds", fps=FPS, episodes=[ep])
    assert summary.flexion_corr() == pytest.approx(flexion_correlations(human_flexion(ep.keypoints),
                                                                        robot_flexion(ep.q)))  # fmt: skip
    line = next(x for x in summary.lines() if x.startswith("  flexion fidelity"))
    assert f"pinky {corr['pinky']:.2f}" in line and "thumb n/a" in line
