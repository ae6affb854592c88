"""Leap Motion JSON recordings (leapjs-playback): format versions 1 and 2, plain and lz-string, hands, wrist, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vqace.data import leap_json as L
from vqace.errors import InputError

FIELDS = ("mcpPosition", "pipPosition", "dipPosition", "tipPosition")


def hand_motion(T: int = 30, seed: int = 0) -> np.ndarray:
    """(T, 21, 3) millimetre keypoints of a right hand (palm down, fingers along -z) curling its fingers."""
    rng = np.random.default_rng(seed)
    base = np.array([[-40.0, 0, -20], [-25, 0, -80], [0, 0, -85], [22, 0, -80], [40, 0, -72]])  # thumb CMC, MCPs
    kp = np.zeros((T, 21, 3))
    curl = 0.6 * np.sin(np.linspace(0, np.pi, T))[:, None]  # rad per joint
    for f in range(5):
        seg = np.array([40.0, 30, 22, 18]) if f == 0 else np.array([40.0, 25, 20, 0])
        for t in range(T):
            p, ang = base[f].copy(), 0.0
            kp[t, 1 + 4 * f] = p
            for k in range(1, 4):
                ang += curl[t, 0]
                direction = np.array([-0.6, 0, -0.8]) if f == 0 else np.array([0.0, 0, -1])
                step = direction * np.cos(ang) + np.array([0, -1.0, 0]) * np.sin(ang)
                p = p + seg[k - 1 + (f == 0)] * step
                kp[t, 1 + 4 * f + k] = p
    kp += rng.normal(scale=0.05, size=kp.shape)
    return kp + np.array([10.0, 200, 30])  # above the controller


def _palm(kp: np.ndarray, side: str) -> dict:
    """A hand object whose palm frame puts Leap's wrist model exactly on kp[0]."""
    d = np.array([0.0, 0, -1])
    n = np.array([0.0, -1, 0])
    lateral = np.cross(d, n) * (1 if side == "right" else -1)
    breadth = np.linalg.norm(kp[5] - kp[17])
    palm = kp[0] - breadth * (L.WRIST_IN_PALM_FRAME @ np.stack([lateral, n, d]))
    return {"direction": d.tolist(), "palmNormal": n.tolist(), "palmPosition": palm.tolist()}


def v1_frame(t_us: int, hands: dict[str, np.ndarray], *, wrist: bool = True, drop: tuple = ()) -> dict:
    frame = {"id": t_us, "timestamp": t_us, "hands": [], "pointables": []}
    for hid, (side, kp) in enumerate(hands.items(), start=1):
        hand = {"id": hid, "type": side, "confidence": 0.9, **_palm(kp, side)}
        if wrist:
            hand["wrist"] = kp[0].tolist()
        frame["hands"].append(hand)
        for f in range(5):
            if (side, f) in drop:
                continue
            p = {"id": 10 * hid + f, "handId": hid, "type": f, "tool": False}
            p.update({name: kp[1 + 4 * f + k].tolist() for k, name in enumerate(FIELDS)})
            frame["pointables"].append(p)
    return frame


def v1_doc(frames: list[dict]) -> dict:
    return {"metadata": {"formatVersion": 1, "generatedBy": "test", "frames": len(frames)}, "frames": frames}


def v2_doc(frames: list[dict]) -> dict:
    """The same frames packed as format 2 (structure in frames[0]); pointables without 'type' (Leap's id scheme)."""
    hand_keys = ["id", "type", "direction", "palmNormal", "palmPosition", "confidence", "wrist"]
    ptr_keys = ["id", "handId", "tool", "mcpPosition", "pipPosition", "dipPosition", "btipPosition"]
    structure = ["id", "timestamp", {"hands": [hand_keys]}, {"pointables": [ptr_keys]}]
    packed = [structure]
    for fr in frames:
        hands = [[h.get(k) for k in hand_keys] for h in fr["hands"]]
        ptrs = [[p["tipPosition"] if k == "btipPosition" else p[k] for k in ptr_keys] for p in fr["pointables"]]
        packed.append([fr["id"], fr["timestamp"], hands, ptrs])
    return {"metadata": {"formatVersion": 2, "frames": len(frames)}, "frames": packed}


def _times_us(T: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 5_000_000 + np.cumsum(rng.integers(7000, 12000, size=T))  # irregular, about 110 Hz


def write(path, doc, lz: bool = False):
    text = json.dumps(doc)
    if lz:
        from lzstring import LZString

        text = LZString().compressToBase64(text)
    path.write_text(text)
    return path


def test_format_1_plain_json(tmp_path):
    kp = hand_motion()
    ts = _times_us(len(kp))
    doc = v1_doc([v1_frame(int(t), {"right": k}) for t, k in zip(ts, kp)])
    rec = L.read_leap_json(write(tmp_path / "rec.json", doc))
    np.testing.assert_allclose(rec.keypoints, kp * 1e-3, atol=1e-12)  # mm -> m, Leap axes kept
    np.testing.assert_allclose(rec.times, (ts - ts[0]) * 1e-6, atol=1e-12)  # microseconds, irregular
    assert rec.hand == "right" and rec.convention == "leap_json" and rec.joints is None
    assert not any("wrist placed" in n for n in rec.notes)


def test_format_2_packed_and_lz_compressed_give_the_same_keypoints(tmp_path):
    kp = hand_motion()
    frames = [v1_frame(int(t), {"right": k}) for t, k in zip(_times_us(len(kp)), kp)]
    ref = L.read_leap_json(write(tmp_path / "a.json", v1_doc(frames)))
    for name, doc in (("b.json.lz", v1_doc(frames)), ("c.json.lz", v2_doc(frames)), ("d.json", v2_doc(frames))):
        rec = L.read_leap_json(write(tmp_path / name, doc, lz=name.endswith(".lz")))
        np.testing.assert_allclose(rec.keypoints, ref.keypoints, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(rec.times, ref.times, atol=1e-12, err_msg=name)
    assert "format 2" in rec.notes[0]


def test_fast_lz_decoder_matches_the_library(tmp_path):
    from lzstring import LZString

    text = json.dumps(v2_doc([v1_frame(k, {"right": hand_motion(2)[0]}) for k in range(3)])) + " \u00e9\u4e2d"
    packed = LZString().compressToBase64(text)
    assert L._lz_decompress_base64(packed) == LZString().decompressFromBase64(packed) == text


def test_wrist_from_leaps_hand_model_when_the_file_has_none(tmp_path):
    kp = hand_motion()
    frames = [v1_frame(int(t), {"right": k}, wrist=False) for t, k in zip(_times_us(len(kp)), kp)]
    rec = L.read_leap_json(write(tmp_path / "rec.json", v1_doc(frames)))
    np.testing.assert_allclose(rec.keypoints[:, 0], kp[:, 0] * 1e-3, atol=1e-9)
    assert any("wrist placed by Leap's hand model" in n for n in rec.notes)


def test_both_hands_right_by_default_left_mirrored(tmp_path):
    right, left = hand_motion(seed=0), hand_motion(seed=1) * np.array([-1.0, 1, 1])  # a left hand: mirror image
    frames = [v1_frame(int(t), {"right": r, "left": lf}, wrist=False)
              for t, r, lf in zip(_times_us(len(right)), right, left)]  # fmt: skip
    path = write(tmp_path / "claps.json", v1_doc(frames))
    rec = L.read_leap_json(path)
    assert rec.hand == "right" and "--hand left reads the other" in rec.notes[0]
    np.testing.assert_allclose(rec.keypoints, right * 1e-3, atol=1e-9)
    rec = L.read_leap_json(path, hand="left")
    assert rec.hand == "left" and any("mirrored" in n for n in rec.notes)
    np.testing.assert_allclose(rec.keypoints, left * np.array([-1.0, 1, 1]) * 1e-3, atol=1e-9)
    only_left = write(tmp_path / "left.json", v1_doc([v1_frame(int(t), {"left": lf}) for t, lf in
                                                      zip(_times_us(len(left)), left)]))
    assert L.read_leap_json(only_left).hand == "left"
    with pytest.raises(InputError, match=r"left.json: no right hand in the recording \(found: left hand\)"):
        L.read_leap_json(only_left, hand="right")


def test_untracked_frames_left_out_and_a_long_gap_keeps_the_longest_stretch(tmp_path):
    kp = hand_motion(T=60)
    ts = _times_us(60)
    ts[40:] += 600_000  # tracking lost for 0.6 s after frame 39
    frames = [v1_frame(int(t), {"right": k}, drop=(("right", 2),) if i in (5, 6) else ()) for i, (t, k)
              in enumerate(zip(ts, kp))]  # fmt: skip
    rec = L.read_leap_json(write(tmp_path / "gap.json", v1_doc(frames)))
    assert "2 of 60 frames without a tracked right hand left out" in rec.notes
    assert rec.num_frames == 38  # frames 0-39 without 5 and 6, the longer stretch
    np.testing.assert_allclose(rec.keypoints, np.delete(kp[:40], [5, 6], axis=0) * 1e-3, atol=1e-12)
    assert any("kept the longest stretch" in n and "(38 of 58 frames)" in n for n in rec.notes)


def test_static_fingers_refused_unless_allowed(tmp_path):
    kp = np.repeat(hand_motion(T=1), 20, axis=0) + np.linspace(0, 50, 20)[:, None, None]  # the arm moves, fingers not
    path = write(tmp_path / "still.json", v1_doc([v1_frame(int(t), {"right": k}) for t, k in zip(_times_us(20), kp)]))
    with pytest.raises(InputError, match="still.json: the fingers do not move.*--allow-static"):
        L.read_leap_json(path)
    assert any("(allowed)" in n for n in L.read_leap_json(path, allow_static=True).notes)


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", r"bad.json: not valid JSON \(Expecting property name"),
        ("QmFzZTY0IGJ1dCBub3QgbHo=@@", r"bad.json: not lz-string data"),
        ("[1, 2]", r"bad.json: not a Leap Motion recording \(no 'frames' list"),
        ('{"metadata": {"formatVersion": 7}, "frames": [{}]}', r"unsupported formatVersion 7"),
        ('{"metadata": {"formatVersion": 1}, "frames": []}', r"the recording has no frames"),
        ('{"metadata": {"formatVersion": 1}, "frames": [{"hands": [], "pointables": []}]}', r"no tracked hand"),
        ('{"metadata": {"formatVersion": 2}, "frames": [["id", "timestamp"], [1]]}',
         r"frame 0: does not match the packing structure \(expected a list of 2 values, got 1\)"),
        ('{"metadata": {"formatVersion": 1}, "frames": [3]}', r"frame 0 is not an object"),
    ],
)
def test_bad_files_one_line(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as err:
        L.read_leap_json(path)
    assert "\n" not in str(err.value)


def test_malformed_frame_and_nan(tmp_path):
    kp = hand_motion(T=4)
    frames = [v1_frame(int(t), {"right": k}) for t, k in zip(_times_us(4), kp)]
    frames[2]["pointables"][1]["pipPosition"] = [1.0, 2.0]
    with pytest.raises(InputError, match=r"m.json: frame 2: malformed \(ValueError: pipPosition: expected 3 numbers"):
        L.read_leap_json(write(tmp_path / "m.json", v1_doc(frames)))
    frames[2]["pointables"][1]["pipPosition"] = [1.0, float("nan"), 2.0]
    with pytest.raises(InputError, match=r"n.json: frame 2: NaN or infinite value"):
        L.read_leap_json(write(tmp_path / "n.json", v1_doc(frames)))


def test_real_finger_tap_wrist_model_matches_leaps_wrist(glove_dir):
    """finger-tap-54fps carries Leap's own wrist: the palm-frame model used for files without one reproduces it."""
    path = glove_dir / "leapmotion_leapjs" / "finger-tap-54fps.json.lz"
    frames = L.leap_frames(L.load_leap_document(path), path)
    err = []
    for fr in frames:
        kp, estimated = L.hand_keypoints(fr, "right")
        assert not estimated
        err.append(np.linalg.norm(L._estimate_wrist(fr["hands"][0], kp[5], kp[17]) - kp[0]))
    assert max(err) < 0.5  # mm
    # Leap's thumb has a zero-length metacarpal: its carpPosition is its mcpPosition, our thumb CMC
    thumb = next(p for p in frames[0]["pointables"] if p["type"] == 0)
    assert thumb["carpPosition"] == thumb["mcpPosition"]


@pytest.mark.parametrize("name", ["wave.json.lz", "finger-tap-54fps.json.lz", "pinch-57fps.json.lz"])
def test_real_recordings_read(glove_dir, name):
    rec = L.read_leap_json(glove_dir / "leapmotion_leapjs" / name)
    assert rec.num_frames > 80 and rec.hand == "right"
    assert np.all(np.diff(rec.times) > 0) and np.std(np.diff(rec.times)) > 1e-5  # irregular stamps kept
    bones = np.linalg.norm(np.diff(rec.keypoints[:, 9:13], axis=1), axis=-1)  # middle finger bones, metres
    assert 0.01 < bones.mean() < 0.05
    hand_length = np.linalg.norm(rec.keypoints[:, 9] - rec.keypoints[:, 0], axis=-1).mean() + bones.sum(1).mean()
    assert 0.14 < hand_length < 0.22


@pytest.mark.slow
def test_all_real_recordings_read_with_default_flags(glove_dir):
    files = sorted((glove_dir / "leapmotion_leapjs").glob("*.json.lz"))
    assert len(files) == 13
    for f in files:
        rec = L.read_leap_json(f)
        assert rec.num_frames > 80, f.name
    claps = glove_dir / "leapmotion_leapjs" / "three-claps.json.lz"
    assert L.read_leap_json(claps, hand="left").hand == "left"
