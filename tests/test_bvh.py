"""BVH reader: parsing quirks, FK against a per-frame reference, skeleton conventions, units, real files, bad inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vqace.data import skeletons
from vqace.data.bvh import (
    BVHData,
    BVHJoint,
    bvh_text,
    forward_kinematics,
    parse_bvh,
    read_bvh,
    recording_from_bvh,
    write_bvh,
)
from vqace.errors import BVHError

BAD_INPUTS = Path(__file__).resolve().parent / "bad_inputs"

# Leap-like right hand, millimetres: fingers along +z, thumb at -x (the jestPlay skeleton's proportions).
_LEAP_FINGERS = {
    "Thumb": ((-38, 0, -15), (-5, 0, 20), (0, 0, 25), (0, 0, 20)),
    "Index": ((-30, 0, 42), (0, 0, 30), (0, 0, 25), (0, 0, 30)),
    "Mid": ((0, 0, 52), (0, 0, 30), (0, 0, 30), (0, 0, 30)),
    "Ring": ((25, 0, 48), (0, 0, 30), (0, 0, 30), (0, 0, 20)),
    "Pinky": ((45, 0, 28), (0, 0, 20), (0, 0, 20), (1, 0, 20)),
}
ZYX = ("Zrotation", "Yrotation", "Xrotation")
POS = ("Xposition", "Yposition", "Zposition")


def small_hand(
    rows: int = 6,
    seed: int = 0,
    *,
    prefix: str = "r",
    scale: float = 1.0,
    channels=None,
    flex: float = 40.0,
) -> BVHData:
    """A Leap-style hand (rForeArm -> rHand -> r<Finger>1..3 + End Sites) with random moving fingers.

    Args:
        channels: joint name -> channel tuple (default: root 6 channels, others Zrot Yrot Xrot).
        scale: offsets multiplied by this (1 = mm; 0.1 = cm; 0.001 = m).
    """
    rng = np.random.default_rng(seed)
    joints: list[BVHJoint] = []
    n = 0

    def add(name, parent, offset, end=False):
        nonlocal n
        if end:
            joints.append(BVHJoint("End Site", parent, np.asarray(offset, float) * scale, (), 0, True))
            return len(joints) - 1
        ch = (channels or {}).get(name, POS + ZYX if parent < 0 else ZYX)
        joints.append(BVHJoint(name, parent, np.asarray(offset, float) * scale, tuple(ch), n))
        n += len(ch)
        return len(joints) - 1

    root = add(f"{prefix}ForeArm", -1, (0, 0, 20))
    hand = add(f"{prefix}Hand", root, (0, 0, 0))
    for finger, offs in _LEAP_FINGERS.items():
        j = hand
        for k in range(3):
            j = add(f"{prefix}{finger}{k + 1}", j, offs[k])
        add("", j, offs[3], end=True)
    motion = rng.uniform(-20, 20, (rows, n))
    for j in joints:
        for k, c in enumerate(j.channels):
            col = j.channel_start + k
            if c.endswith("position"):
                motion[:, col] = rng.uniform(-100, 100, rows) * scale
            elif j.name[-1:] in "123" and c == "Xrotation":
                motion[:, col] = rng.uniform(0, flex, rows)  # flexion
    return BVHData(joints, motion, 0.025, rows)


def reference_fk(data: BVHData) -> np.ndarray:
    """Independent slow FK: a Python loop over frames and joints with scipy rotations. (T, J, 3)."""
    T = data.motion.shape[0]
    out = np.zeros((T, len(data.joints), 3))
    for t in range(T):
        row = data.motion[t]
        world_r: list[np.ndarray] = []
        for i, j in enumerate(data.joints):
            trans = j.offset.astype(float).copy()
            seq, ang = "", []
            for k, c in enumerate(j.channels):
                v = row[j.channel_start + k]
                if c.endswith("position"):
                    trans["XYZ".index(c[0])] = v
                else:
                    seq += c[0]
                    ang.append(v)
            local = np.eye(3)
            for axis, a in zip(seq, ang):  # intrinsic: right-multiply in channel order
                local = local @ Rotation.from_euler(axis, a, degrees=True).as_matrix()
            if j.parent < 0:
                out[t, i] = trans
                world_r.append(local)
            else:
                out[t, i] = out[t, j.parent] + world_r[j.parent] @ trans
                world_r.append(world_r[j.parent] @ local)
    return out


def roundtrip(data: BVHData, tmp_path: Path, name: str = "f.bvh", **kw) -> Path:
    kw.setdefault("precision", 10)
    return write_bvh(tmp_path / name, data, **kw)


# ------------------------------------------------------------------------------------------------------ FK + quirks
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fk_matches_per_frame_reference_with_odd_channel_orders(seed):
    rng = np.random.default_rng(100 + seed)
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "ZX", "Y", ""]
    base = small_hand(1)
    channels = {}
    for j in base.joints:
        if j.end_site:
            continue
        rot = tuple(f"{a}rotation" for a in orders[rng.integers(len(orders))])
        pos = tuple(POS[k] for k in rng.permutation(3)) if rng.random() < 0.5 else ()
        mixed = list(rot + pos)
        rng.shuffle(mixed)  # position channels anywhere among the rotations
        channels[j.name] = tuple(mixed)
    data = small_hand(40, seed, channels=channels)
    data.motion[:, :] += rng.choice([0.0, 360.0, -720.0], data.motion.shape) * np.array(
        [c.endswith("rotation") for j in data.joints for c in j.channels]
    )
    pos, rot = forward_kinematics(data)
    np.testing.assert_allclose(pos, reference_fk(data), atol=1e-9)
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(np.einsum("tjik,tjlk->tjil", rot, rot), eye, atol=1e-12)  # orthonormal


def test_six_channels_on_every_joint_equal_offsets(tmp_path):
    """Files that put position channels on every joint carry the offsets there: same keypoints as 3 channels."""
    plain = small_hand(8, 3)
    six = small_hand(8, 3, channels={j.name: POS + ZYX for j in plain.joints if not j.end_site})
    cols6 = []
    for j6, j3 in zip(six.joints, plain.joints):
        if j6.end_site:
            continue
        six.motion[:, j6.channel_start : j6.channel_start + 3] = (
            plain.motion[:, j3.channel_start : j3.channel_start + 3] if j3.parent < 0 else j6.offset
        )
        six.motion[:, j6.channel_start + 3 : j6.channel_start + 6] = plain.motion[
            :, j3.channel_start + len(j3.channels) - 3 : j3.channel_start + len(j3.channels)
        ]
        cols6.append(j6.name)
    a = read_bvh(roundtrip(plain, tmp_path, "a.bvh"))
    b = read_bvh(roundtrip(six, tmp_path, "b.bvh"))
    np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-9)


def test_angle_wraparound_gives_the_same_pose(tmp_path):
    data = small_hand(10, 4)
    wrapped = small_hand(10, 4)
    rot = np.array([c.endswith("rotation") for j in data.joints for c in j.channels])
    shift = np.where(np.random.default_rng(0).random(data.motion.shape) < 0.5, 360.0, -360.0)
    wrapped.motion = data.motion + shift * rot
    assert np.abs(wrapped.motion).max() > 300
    a = read_bvh(roundtrip(data, tmp_path, "a.bvh"))
    b = read_bvh(roundtrip(wrapped, tmp_path, "b.bvh"))
    np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-8)


def test_header_off_by_one_and_no_final_newline(tmp_path):
    data = small_hand(7, 5)
    f = roundtrip(data, tmp_path, header_frames=6, final_newline=False)
    assert not f.read_bytes().endswith(b"\n")
    rec = read_bvh(f)
    assert rec.num_frames == 7
    assert any("off by one" in n for n in rec.notes)
    ref = read_bvh(roundtrip(data, tmp_path, "ref.bvh"))
    np.testing.assert_allclose(rec.keypoints, ref.keypoints)


def test_more_rows_than_header_are_kept_with_a_note(tmp_path):
    rec = read_bvh(roundtrip(small_hand(9, 5), tmp_path, header_frames=5))
    assert rec.num_frames == 9 and any("all rows read" in n for n in rec.notes)


def test_non_round_frame_time_and_crlf(tmp_path):
    data = small_hand(12, 6)
    text = bvh_text(data, frame_time_text="0.0270833").replace("\n", "\r\n")
    f = tmp_path / "crlf.bvh"
    f.write_bytes(text.encode())
    rec = read_bvh(f)
    np.testing.assert_allclose(rec.times, np.arange(12) * 0.0270833)
    assert rec.num_frames == 12


def test_leading_all_zero_rest_row_is_dropped(tmp_path):
    data = small_hand(6, 7)
    data.motion[0] = 0.0
    rec = read_bvh(roundtrip(data, tmp_path))
    assert rec.num_frames == 5 and "dropped a leading all-zero rest row" in rec.notes
    np.testing.assert_allclose(rec.times, np.arange(5) * 0.025)


@pytest.mark.parametrize(("unit", "scale"), [("mm", 1.0), ("cm", 0.1), ("m", 0.001)])
def test_units_detected_from_hand_size(tmp_path, unit, scale):
    ref = read_bvh(roundtrip(small_hand(5, 8), tmp_path, "mm.bvh"))
    rec = read_bvh(roundtrip(small_hand(5, 8, scale=scale), tmp_path, f"{unit}.bvh"))
    assert any(n.startswith(f"units {unit} (detected") for n in rec.notes)
    np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-9)
    hand = np.linalg.norm(rec.keypoints[:, 12] - rec.keypoints[:, 0], axis=-1)
    assert np.all((hand > 0.05) & (hand < 0.2))


def test_units_override(tmp_path):
    f = roundtrip(small_hand(5, 8), tmp_path)
    mm = read_bvh(f)
    as_cm = read_bvh(f, units="cm")
    np.testing.assert_allclose(as_cm.keypoints, mm.keypoints * 10)
    assert any("units cm (given" in n for n in as_cm.notes)
    with pytest.raises(BVHError, match="units must be one of"):
        read_bvh(f, units="inch")


def test_units_undetectable(tmp_path):
    f = roundtrip(small_hand(5, 8, scale=1e-5), tmp_path)
    with pytest.raises(BVHError, match=r"cannot tell the units.*pass units"):
        read_bvh(f)


# ------------------------------------------------------------------------------------------------------ conventions
def _renamed(data: BVHData, names: dict[str, str]) -> BVHData:
    joints = [BVHJoint(names.get(j.name, j.name), j.parent, j.offset, j.channels, j.channel_start, j.end_site)
              for j in data.joints]  # fmt: skip
    return BVHData(joints, data.motion, data.frame_time, data.header_frames)


_LEAP_TO_STUDIO = {"rForeArm": "RightForeArm", "rHand": "RightHand"} | {
    f"r{leap}{k}": f"RightHand{studio}{k}"
    for leap, studio in [("Thumb", "Thumb"), ("Index", "Index"), ("Mid", "Middle"), ("Ring", "Ring"),
                         ("Pinky", "Pinky")]
    for k in (1, 2, 3)
}
_STUDIO_TO_NEWTON = {"RightHandThumb1": "RightFinger1Metacarpal", "RightHandThumb2": "RightFinger1Proximal",
                     "RightHandThumb3": "RightFinger1Distal"} | {
    f"RightHand{f}{k}": f"RightFinger{i}{seg}"
    for i, f in [(2, "Index"), (3, "Middle"), (4, "Ring"), (5, "Pinky")]
    for k, seg in [(1, "Proximal"), (2, "Medial"), (3, "Distal")]
}  # fmt: skip


def test_conventions_detected_and_give_the_same_keypoints(tmp_path):
    leap = small_hand(6, 9)
    studio = _renamed(leap, _LEAP_TO_STUDIO)
    mixamo = _renamed(studio, {n: f"mixamorig:{n}" for n in _LEAP_TO_STUDIO.values()})
    newton = _renamed(studio, _STUDIO_TO_NEWTON)
    ref = read_bvh(roundtrip(leap, tmp_path, "leap.bvh"))
    assert ref.convention == "leap"
    for name, data in [("rokoko_studio", studio), ("mixamo", mixamo), ("rokoko_newton", newton)]:
        rec = read_bvh(roundtrip(data, tmp_path, f"{name}.bvh"))
        assert rec.convention == name
        np.testing.assert_allclose(rec.keypoints, ref.keypoints)


def test_metacarpal_joints_are_not_keypoints(tmp_path):
    """Rokoko's RightInHandIndex sits between wrist and MCP: the MCP keypoint is RightHandIndex1, not the metacarpal."""
    studio = _renamed(small_hand(4, 10), _LEAP_TO_STUDIO)
    joints = list(studio.joints)
    hand = next(i for i, j in enumerate(joints) if j.name == "RightHand")
    idx1 = next(i for i, j in enumerate(joints) if j.name == "RightHandIndex1")
    # Insert RightInHandIndex (no channels) between RightHand and RightHandIndex1: rebuild with re-indexed parents.
    meta = BVHJoint("RightInHandIndex", hand, np.array([-10.0, 0.0, 10.0]), (), 0)
    new = joints[:idx1] + [meta] + joints[idx1:]
    remap = {i: (i if i < idx1 else i + 1) for i in range(len(joints))}
    for k, j in enumerate(new):
        if j is meta:
            continue
        parent = remap.get(j.parent, -1) if j.parent >= 0 else -1
        if j.name == "RightHandIndex1":
            parent = idx1
            j = BVHJoint(j.name, parent, j.offset - meta.offset, j.channels, j.channel_start, j.end_site)
        else:
            j = BVHJoint(j.name, parent, j.offset, j.channels, j.channel_start, j.end_site)
        new[k] = j
    data = BVHData(new, studio.motion, studio.frame_time, studio.header_frames)
    hands = skeletons.find_hands(data.names, data.parents)
    kp = hands["right"].keypoints
    assert data.joints[kp[5]].name == "RightHandIndex1" and idx1 not in kp
    rec = read_bvh(roundtrip(data, tmp_path))
    ref = read_bvh(roundtrip(studio, tmp_path, "ref.bvh"))
    np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-9)  # same geometry, one joint more


def test_convention_override_and_unknown(tmp_path):
    f = roundtrip(_renamed(small_hand(4, 11), _LEAP_TO_STUDIO), tmp_path)
    assert read_bvh(f, convention="mixamo").convention == "mixamo"
    with pytest.raises(BVHError, match=r"no hand skeleton found \(tried leap\).*joints found: RightForeArm"):
        read_bvh(f, convention="leap")
    with pytest.raises(BVHError, match="unknown skeleton convention 'vicon'"):
        read_bvh(f, convention="vicon")


def test_no_convention_lists_joints_and_closest_match(tmp_path):
    data = _renamed(small_hand(4, 12), {"rRing2": "rR2"})  # no finger word: neither a convention nor anatomical
    with pytest.raises(BVHError) as exc:
        read_bvh(roundtrip(data, tmp_path))
    msg = str(exc.value)
    assert msg.startswith(str(tmp_path / "f.bvh") + ": no hand skeleton found")
    assert "closest: leap right, missing rRing2" in msg and "rR2" in msg and "\n" not in msg
    assert msg.endswith("map the joints with --skeleton-map FILE.json (docs/data.md, 'Skeleton maps')")


def _mirror_to_left(data: BVHData) -> BVHData:
    """The mirror image through x = 0: offsets and x positions negated, Y and Z rotation angles negated."""
    joints = []
    flip = np.ones(data.motion.shape[1])
    for j in data.joints:
        name = j.name if j.end_site else "l" + j.name[1:]
        joints.append(BVHJoint(name, j.parent, j.offset * np.array([-1.0, 1, 1]), j.channels, j.channel_start,
                               j.end_site))  # fmt: skip
        for k, c in enumerate(j.channels):
            if c in ("Xposition", "Yrotation", "Zrotation"):
                flip[j.channel_start + k] = -1.0
    return BVHData(joints, data.motion * flip, data.frame_time, data.header_frames)


def test_left_hand_is_mirrored_into_the_right_hand_frame(tmp_path):
    right = small_hand(8, 13)
    left = read_bvh(roundtrip(_mirror_to_left(right), tmp_path, "left.bvh"))
    ref = read_bvh(roundtrip(right, tmp_path, "right.bvh"))
    assert left.hand == "left" and any("mirrored" in n for n in left.notes)
    np.testing.assert_allclose(left.keypoints, ref.keypoints, atol=1e-9)
    with pytest.raises(BVHError, match=r"no right hand in the file \(found: left hand\)"):
        read_bvh(tmp_path / "left.bvh", hand="right")


def test_static_fingers_refused_unless_allowed(tmp_path):
    data = small_hand(20, 14)
    for j in data.joints:
        if j.name[-1:] in "123":
            cols = slice(j.channel_start, j.channel_start + 3)
            data.motion[:, cols] = data.motion[0, cols]
    f = roundtrip(data, tmp_path)
    with pytest.raises(BVHError, match=r"fingers do not move.*--allow-static"):
        read_bvh(f)
    rec = read_bvh(f, allow_static=True)
    assert rec.num_frames == 20 and any("(allowed)" in n for n in rec.notes)


# ------------------------------------------------------------------------------------------------------ real files
LEAP_FILES = {"clenching.bvh": 190, "fingers-ok.bvh": 245, "thumbelina.bvh": 344}


@pytest.mark.parametrize("name", sorted(LEAP_FILES))
def test_real_leap_files(glove_dir, name):
    path = glove_dir / "leapmotion_jaanga" / name
    data = parse_bvh(path.read_bytes(), str(path))
    assert len([j for j in data.joints if not j.end_site]) == 17
    assert data.header_frames == LEAP_FILES[name] and data.motion.shape == (LEAP_FILES[name] + 1, 54)
    rec = read_bvh(path)
    assert rec.hand == "right" and rec.convention == "leap"
    assert rec.num_frames == LEAP_FILES[name]  # rest row dropped
    assert "dropped a leading all-zero rest row" in rec.notes
    assert any("off by one" in n for n in rec.notes) and any(n.startswith("units mm (detected") for n in rec.notes)
    kp = rec.keypoints
    assert kp.shape == (LEAP_FILES[name], 21, 3) and kp.dtype == np.float64
    palm_width = np.linalg.norm(kp[:, 5] - kp[:, 17], axis=-1)
    bones = sum(np.linalg.norm(kp[:, a] - kp[:, b], axis=-1) for a, b in [(0, 9), (9, 10), (10, 11), (11, 12)])
    np.testing.assert_allclose(bones, 0.142, atol=1e-9)  # rigid bones: wrist -> middle tip, metres
    assert np.all((palm_width > 0.04) & (palm_width < 0.1))
    np.testing.assert_allclose(rec.times, np.arange(rec.num_frames) * data.frame_time)


def test_real_clenching_fingertips_move(glove_dir):
    rec = read_bvh(glove_dir / "leapmotion_jaanga" / "clenching.bvh")
    kp = rec.keypoints
    for tip in (4, 8, 12, 16, 20):
        d = np.linalg.norm(kp[:, tip] - kp[:, 0], axis=-1)  # wrist -> tip shortens as the finger curls
        assert d.max() - d.min() > 0.025, (tip, d.min(), d.max())


def test_real_rokoko_studio_suit_is_static(glove_dir):
    path = glove_dir / "rokoko_animateddrawings" / "jesse_dance.bvh"
    with pytest.raises(BVHError) as exc:
        read_bvh(path)
    assert str(exc.value).startswith(f"{path}: the fingers do not move")
    right = read_bvh(path, allow_static=True)
    left = read_bvh(path, allow_static=True, hand="left")
    assert right.convention == left.convention == "rokoko_studio"
    assert right.hand == "right" and left.hand == "left" and right.num_frames == 1007
    assert any("both hands" in n for n in right.notes) and any(n.startswith("units cm (detected") for n in right.notes)
    for rec in (right, left):
        hand = np.linalg.norm(rec.keypoints[:, 12] - rec.keypoints[:, 0], axis=-1)
        assert np.all((hand > 0.12) & (hand < 0.2))
    np.testing.assert_allclose(right.times[-1], 1006 * 0.01)


# ------------------------------------------------------------------------------------------------------ bad inputs
BAD = {
    "truncated.bvh": "truncated file: the last MOTION row has",
    "missing_rows.bvh": "truncated file: header says 10 frames, MOTION has 6 rows",
    "garbage.bvh": "binary data",
    "no_motion.bvh": "no MOTION section",
    "nan.bvh": "NaN or infinite",
    "zero_frametime.bvh": "Frame Time is 0",
    "negative_frametime.bvh": "Frame Time is -0.025; it must be positive",
    "no_hand_joints.bvh": "no hand skeleton found",
    "static_fingers.bvh": "the fingers do not move",
    "non_numeric.bvh": "non-numeric value 'abc'",
    "not_bvh.bvh": "not a BVH file",
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_corpus(name):
    path = BAD_INPUTS / name
    assert path.is_file(), f"corpus file {path} missing"
    with pytest.raises(BVHError) as exc:
        read_bvh(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    assert BAD[name] in msg, msg


def test_unreadable_paths(tmp_path):
    with pytest.raises(BVHError, match="no such file"):
        read_bvh(tmp_path / "missing.bvh")
    with pytest.raises(BVHError, match="is a directory"):
        read_bvh(tmp_path)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("OFFSET 0.000000 0.000000 20.000000", "OFFSET 0 0", 1), "expected a number"),
        (lambda t: t.replace("CHANNELS 3", "CHANNELS 7", 1), "count 7"),
        (lambda t: t.replace("Zrotation", "Wrotation", 1), "unknown channel 'Wrotation'"),
        (lambda t: t.replace("Frames: 3", "Frames: three"), "Frames: expected an integer"),
        (lambda t: t.replace("Frames: 3", "Frames: 0"), "the file has no motion"),
        (lambda t: t.replace("HIERARCHY\n", "HIERARCHY\n}\n"), "unbalanced"),
        (lambda t: t[: t.index("MOTION")].rsplit("}", 1)[0] + t[t.index("MOTION") :], "missing '}'"),
        (lambda t: t.replace("JOINT rIndex2", "JOINT rIndex1"), "appears twice"),
        (lambda t: t.split("Frame Time: 0.025")[0] + "Frame Time: 0.025\n", "MOTION section has no rows"),
        (lambda t: t.replace("Frame Time: 0.025", "Frame Time: nan"), "Frame Time: value 'nan' is not finite"),
    ],
)
def test_malformed_headers(tmp_path, edit, message):
    text = bvh_text(small_hand(3, 15))
    f = tmp_path / "bad.bvh"
    f.write_text(edit(text))
    with pytest.raises(BVHError) as exc:
        read_bvh(f)
    assert str(exc.value).startswith(f"{f}: ") and message in str(exc.value)


def test_parse_bvh_keeps_raw_rows():
    data = small_hand(5, 16)
    data.motion[0] = 0
    parsed = parse_bvh(bvh_text(data, precision=9))
    assert parsed.motion.shape == (5, data.num_channels)
    np.testing.assert_allclose(parsed.motion, data.motion, atol=1e-9)
    assert [j.name for j in parsed.joints] == [j.name for j in data.joints]
    assert parsed.frame_time == 0.025 and parsed.source == "<string>"


def test_recording_from_parsed_data_matches_read(tmp_path):
    data = small_hand(6, 17)
    f = roundtrip(data, tmp_path, precision=9)
    np.testing.assert_allclose(recording_from_bvh(data, f).keypoints, read_bvh(f).keypoints, atol=1e-8)


def test_static_hand_error_points_to_the_moving_hand(tmp_path):
    from vqace.data.synthetic import synthetic_bvh

    data = synthetic_bvh(seconds=2, seed=2, hand="both")
    for j in data.joints:
        if j.name.startswith(("RightHand", "RightInHand")) and j.name != "RightHand":
            data.motion[:, j.channel_start : j.channel_start + 3] = 0.0
    f = roundtrip(data, tmp_path)
    with pytest.raises(BVHError, match=r"Refused \(the left hand's fingers do move: pass --hand left\)"):
        read_bvh(f)
    assert read_bvh(f, hand="left").hand == "left"


# ---------------------------------------------------------------------------------------------------- text encodings
@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-be", "utf-8-sig"])
def test_utf16_and_utf8_with_a_bom(tmp_path, encoding):
    data = small_hand(5, 30)
    ref = read_bvh(roundtrip(data, tmp_path, "ref.bvh"))
    text = bvh_text(data, precision=10)
    raw = ("\ufeff" + text).encode(encoding.replace("-sig", "")) if encoding != "utf-16" else text.encode("utf-16")
    assert raw[:2] in (b"\xff\xfe", b"\xfe\xff") or raw[:3] == b"\xef\xbb\xbf"
    (tmp_path / "enc.bvh").write_bytes(raw)
    rec = read_bvh(tmp_path / "enc.bvh")
    np.testing.assert_array_equal(rec.keypoints, ref.keypoints)


def test_utf16_without_a_bom_and_broken_utf16_say_what_they_are(tmp_path):
    text = bvh_text(small_hand(3, 31))
    (tmp_path / "nobom.bvh").write_bytes(text.encode("utf-16-le"))
    with pytest.raises(BVHError, match=r"nobom.bvh: UTF-16 text without a byte-order mark; save it as UTF-8"):
        read_bvh(tmp_path / "nobom.bvh")
    (tmp_path / "odd.bvh").write_bytes(b"\xff\xfe" + text.encode("utf-16-le")[:-1] + b"\x00\xd8")
    with pytest.raises(BVHError, match=r"odd.bvh: starts with a UTF-16 byte-order mark but is not valid UTF-16"):
        read_bvh(tmp_path / "odd.bvh")
    with pytest.raises(BVHError, match=r"binary data \(NUL bytes\)"):
        read_bvh(BAD_INPUTS / "garbage.bvh")


# ------------------------------------------------------------------------ other skeleton naming, and skeleton maps
_FINGER_WORD = {"Thumb": "Thumb", "Index": "Index", "Mid": "Middle", "Ring": "Ring", "Pinky": "Little"}
_ANATOMICAL = {"Thumb": ("CMC", "MCP", "IP")} | {f: ("MCP", "PIP", "DIP") for f in ("Index", "Mid", "Ring", "Pinky")}


def _insert_parent(data: BVHData, child: str, name: str, offset=None) -> BVHData:
    """A joint without channels inserted between ``child`` and its parent, ``offset`` from the parent (default: at
    the child's place, a twin); the child's offset shortened to match."""
    joints = list(data.joints)
    c = next(i for i, j in enumerate(joints) if j.name == child)
    at = joints[c].offset if offset is None else np.asarray(offset, float)
    new_joint = BVHJoint(name, joints[c].parent, at, (), 0)
    out = []
    for i, j in enumerate(joints):
        parent = j.parent + (1 if j.parent >= c else 0) if j.parent >= 0 else -1
        if i == c:
            out.append(new_joint)
            j = BVHJoint(j.name, c, j.offset - new_joint.offset, j.channels, j.channel_start, j.end_site)
        else:
            j = BVHJoint(j.name, parent, j.offset, j.channels, j.channel_start, j.end_site)
        out.append(j)
    return BVHData(out, data.motion, data.frame_time, data.header_frames)


def _anatomical_names(style: str) -> dict[str, str]:
    names = {}
    for leap, word in _FINGER_WORD.items():
        for k in range(3):
            slot = _ANATOMICAL[leap][k]
            names[f"r{leap}{k + 1}"] = {
                "snake": f"R_{word}_{slot}",
                "upper": f"RIGHT{word.upper()}{slot}",
                "camel": f"RightHand{word}{slot}",
                "fe": f"R_{word}_{slot}" + ("_FE" if k == 0 else ""),
                "numbered": f"{word.lower()}_0{k + 1}_r",
            }[style]
    wrist = {"snake": "R_Wrist", "upper": "RIGHTWRIST", "camel": "RightWrist", "fe": "R_Wrist", "numbered": "hand_r"}
    return names | {"rHand": wrist[style], "rForeArm": "lowerarm_r" if style == "numbered" else "R_Forearm"}


@pytest.mark.parametrize("style", ["snake", "upper", "camel", "fe", "numbered"])
def test_anatomical_naming_recognised_from_finger_words_and_chains(tmp_path, style):
    leap = small_hand(6, 32)
    ref = read_bvh(roundtrip(leap, tmp_path, "leap.bvh"))
    data = _renamed(leap, _anatomical_names(style))
    if style == "fe":  # abduction joint above each MCP, at the same place: the MCP keypoint is the first of the two
        for word in _FINGER_WORD.values():
            slot = "CMC" if word == "Thumb" else "MCP"
            data = _insert_parent(data, f"R_{word}_{slot}_FE", f"R_{word}_{slot}_AA")
    if style == "numbered":  # UE-style metacarpals between the hand and the first finger joint are no keypoints
        for word in ("index", "middle", "ring", "little"):
            data = _insert_parent(data, f"{word}_01_r", f"{word}_metacarpal_r", offset=(0.0, 0.0, 10.0))
    rec = read_bvh(roundtrip(data, tmp_path, f"{style}.bvh"))
    assert rec.convention == "anatomical" and rec.hand == "right"
    np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-9)


def test_anatomical_left_hand_and_a_wrist_root_without_side(tmp_path):
    right = small_hand(6, 33)
    ref = read_bvh(roundtrip(right, tmp_path, "ref.bvh"))
    left = _renamed(_mirror_to_left(right), {k.replace("r", "l", 1): v.replace("R_", "L_")
                                             for k, v in _anatomical_names("snake").items()})  # fmt: skip
    rec = read_bvh(roundtrip(left, tmp_path, "left.bvh"))
    assert rec.hand == "left" and rec.convention == "anatomical"
    np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-9)
    # a hand-only file: the wrist is the root and no name carries a side
    joints = [j for j in right.joints if j.name != "rForeArm"]
    hand_only = BVHData([BVHJoint("Wrist", -1, j.offset, POS + ZYX, 0) if j.name == "rHand" else
                         BVHJoint(_anatomical_names("snake")[j.name].replace("R_", "") if not j.end_site else j.name,
                                  j.parent - 1, j.offset, j.channels, j.channel_start - 6 + 6, j.end_site)
                         for j in joints], right.motion, right.frame_time, right.header_frames)  # fmt: skip
    rec = read_bvh(roundtrip(hand_only, tmp_path, "hand_only.bvh"))
    assert rec.hand == "right" and any("give no side" in n for n in rec.notes)
    assert read_bvh(tmp_path / "hand_only.bvh", hand="left").hand == "left"


def _scrambled(data: BVHData) -> tuple[BVHData, dict[str, str]]:
    """Joint names no rule can read (J0, J1, ...) and the leap name of each."""
    names = {j.name: f"J{i}" for i, j in enumerate(data.joints) if not j.end_site}
    return _renamed(data, names), names


def _leap_map(names: dict[str, str], tips: bool = False) -> dict:
    """A flat skeleton map of the scrambled names: keypoint names and indices mixed, tips left to End Sites."""
    out = {names["rHand"]: "wrist"}
    for f, (leap, word) in enumerate(_FINGER_WORD.items()):
        for k in range(3):
            out[names[f"r{leap}{k + 1}"]] = 1 + 4 * f + k if f % 2 else skeletons.MANO_NAMES[1 + 4 * f + k]
    return out


def test_skeleton_map_reads_any_naming(tmp_path):
    import json

    leap = small_hand(6, 34)
    ref = read_bvh(roundtrip(leap, tmp_path, "leap.bvh"))
    data, names = _scrambled(leap)
    f = roundtrip(data, tmp_path, "odd.bvh")
    with pytest.raises(BVHError, match=r"no hand skeleton found .*joints found: J0, J1, .*--skeleton-map FILE.json"):
        read_bvh(f)
    (tmp_path / "map.json").write_text(json.dumps(_leap_map(names)))
    rec = read_bvh(f, skeleton_map=tmp_path / "map.json")
    assert rec.convention == "skeleton_map"
    np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-9)
    left = _renamed(_mirror_to_left(leap), {("l" + k[1:]): v for k, v in names.items()})
    (tmp_path / "left_map.json").write_text(json.dumps({"left": _leap_map(names)}))
    rec = read_bvh(roundtrip(left, tmp_path, "odd_left.bvh"), skeleton_map=tmp_path / "left_map.json")
    assert rec.hand == "left"
    np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-9)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: {k: v for k, v in m.items() if v != "middle_pip"}, r"keypoints not mapped: middle_pip \(only tips"),
        (lambda m: m | {"J0": "wrist"}, r"wrist is mapped twice \('J1' and 'J0'\)"),
        (lambda m: m | {"J1": "palm"}, r"joint 'J1': unknown keypoint 'palm'; expected an index 0-20 or one of wrist"),
        (lambda m: m | {"J1": 21}, r"joint 'J1': keypoint index 21 is outside 0-20"),
        (lambda m: {("Nope" if v == "wrist" else k): v for k, v in m.items()}, r"joint 'Nope' \(wrist\) is not in"),
        (lambda m: m | {"J0": "index_tip"}, r"index_tip \('J0'\) is not below"),
        (lambda m: [1, 2], r"expected a JSON object of BVH joint name -> MANO keypoint"),
    ],
)
def test_skeleton_map_errors(tmp_path, edit, message):
    import json

    data, names = _scrambled(small_hand(4, 35))
    f = roundtrip(data, tmp_path, "odd.bvh")
    (tmp_path / "map.json").write_text(json.dumps(edit(_leap_map(names))))
    with pytest.raises(BVHError, match=message) as exc:
        read_bvh(f, skeleton_map=tmp_path / "map.json")
    assert "\n" not in str(exc.value) and "map.json" in str(exc.value)


def test_anatomical_convention_forced(tmp_path):
    f = roundtrip(_renamed(small_hand(4, 36), _anatomical_names("snake")), tmp_path, "snake.bvh")
    assert read_bvh(f, convention="anatomical").convention == "anatomical"
    leap = roundtrip(_scrambled(small_hand(4, 36))[0], tmp_path, "odd.bvh")
    with pytest.raises(BVHError, match=r"no hand skeleton with anatomical finger names found .*--skeleton-map"):
        read_bvh(leap, convention="anatomical")
    assert "anatomical" in str(pytest.raises(BVHError, read_bvh, f, convention="vicon").value)
