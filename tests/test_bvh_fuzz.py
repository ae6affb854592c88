"""Fuzzing the BVH reader: whatever the bytes, it returns a Recording or raises BVHError, nothing else."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_bvh import small_hand
from vqace.data.bvh import bvh_text, parse_bvh, read_bvh, recording_from_bvh
from vqace.data.recording import Recording
from vqace.errors import BVHError

VALID = bvh_text(small_hand(4, 0), precision=2)
VALID_BYTES = VALID.encode()
TOKENS = ["HIERARCHY", "ROOT", "JOINT", "End", "Site", "{", "}", "OFFSET", "CHANNELS", "3", "6", "0", "-1", "99999",
          "Xrotation", "Zposition", "MOTION", "Frames:", "Frame", "Time:", "nan", "inf", "1e308", "-0", "\n", " ",
          "rHand", "rIndex1", "\x00", "\ufeff", "é", "1.5.2", ":"]  # fmt: skip

# A few hundred examples in the default run; VQACE_FUZZ_EXAMPLES=5000 for a long hunt.
FUZZ = settings(
    max_examples=int(os.environ.get("VQACE_FUZZ_EXAMPLES", "150")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _read(text_or_bytes) -> None:
    """parse + the whole of read_bvh's second half; only BVHError may come out."""
    try:
        data = parse_bvh(text_or_bytes, "fuzz.bvh")
        for kw in ({}, {"hand": "left"}, {"units": "mm", "allow_static": True}):
            try:
                rec = recording_from_bvh(data, "fuzz.bvh", **kw)
            except BVHError as exc:
                assert str(exc).startswith("fuzz.bvh: ")
                continue
            assert isinstance(rec, Recording)
            assert rec.keypoints.shape == (rec.num_frames, 21, 3) and np.isfinite(rec.keypoints).all()
    except BVHError as exc:
        assert str(exc).startswith("fuzz.bvh: ") and "\n" not in str(exc)


@FUZZ
@given(st.binary(max_size=2000))
def test_random_bytes(raw):
    _read(raw)


@FUZZ
@given(st.data())
def test_mutated_valid_file(data):
    raw = bytearray(VALID_BYTES)
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["delete", "insert", "replace", "truncate", "token"]))
        pos = data.draw(st.integers(0, max(0, len(raw) - 1)))
        if op == "delete":
            del raw[pos : pos + data.draw(st.integers(1, 40))]
        elif op == "insert":
            raw[pos:pos] = data.draw(st.binary(min_size=1, max_size=8))
        elif op == "replace" and raw:
            raw[pos] = data.draw(st.integers(0, 255))
        elif op == "truncate":
            del raw[pos:]
        else:
            raw[pos:pos] = (" " + data.draw(st.sampled_from(TOKENS)) + " ").encode()
    _read(bytes(raw))


@FUZZ
@given(st.lists(st.sampled_from(TOKENS), max_size=60))
def test_token_soup(tokens):
    _read(" ".join(["HIERARCHY"] + tokens))


@FUZZ
@given(
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=200),
    frame_time=st.sampled_from(["0.025", "0", "-1", "1e-300", "nan", "x", "1e400"]),
    frames=st.sampled_from(["4", "3", "5", "0", "-2", "1.5", "99999999999999999999"]),
)
def test_motion_block_values(values, frame_time, frames):
    head = VALID[: VALID.index("Frames:")]
    row_len = small_hand(1).num_channels
    rows = [values[i : i + row_len] for i in range(0, len(values), row_len)]
    body = "\n".join(" ".join(repr(v) for v in r) for r in rows)
    _read(f"{head}Frames: {frames}\nFrame Time: {frame_time}\n{body}")


def test_read_bvh_on_fuzzed_files(tmp_path):
    """The file-reading entry point on a handful of mutations (files on disk)."""
    rng = np.random.default_rng(0)
    for k in range(20):
        raw = bytearray(VALID_BYTES)
        cut = rng.integers(0, len(raw))
        raw[cut : cut + rng.integers(1, 50)] = rng.integers(0, 256, rng.integers(0, 10), dtype=np.uint8).tobytes()
        f = tmp_path / f"f{k}.bvh"
        f.write_bytes(bytes(raw))
        try:
            read_bvh(f)
        except BVHError as exc:
            assert str(exc).startswith(f"{f}: ")


@FUZZ
@given(st.data())
def test_random_valid_skeletons(data):
    """Well-formed files with hand joints renamed, dropped, re-parented or padded with extra joints."""
    from vqace.data.bvh import BVHData, BVHJoint

    base = small_hand(5, data.draw(st.integers(0, 3)))
    joints = [BVHJoint(j.name, j.parent, j.offset.copy(), j.channels, j.channel_start, j.end_site) for j in base.joints]
    names = [j.name for j in joints if not j.end_site]
    for _ in range(data.draw(st.integers(0, 4))):
        k = data.draw(st.integers(0, len(joints) - 1))
        op = data.draw(st.sampled_from(["rename", "reparent", "scale"]))
        if op == "rename" and not joints[k].end_site:
            joints[k].name = data.draw(st.sampled_from(names + ["RightHand", "lHand", "x", "rIndex4"]))
        elif op == "reparent" and k > 0:
            joints[k].parent = data.draw(st.integers(-1, k - 1))  # parents stay before children
        elif op == "scale":
            joints[k].offset = joints[k].offset * data.draw(st.sampled_from([0.0, 1e-6, 1e3, -1.0]))
    motion = base.motion * data.draw(st.sampled_from([1.0, 0.0, 1e6]))
    text = bvh_text(BVHData(joints, motion, 0.025, 5), precision=3)
    _read(text)


ANATOMICAL_POOL = ["R_Wrist", "Wrist", "R_Index_MCP", "R_Index_PIP", "R_Index_DIP", "R_Index_Tip", "R_Thumb_CMC",
                   "R_Thumb_IP", "index_01_r", "index_metacarpal_r", "RightHandLittle2", "L_Ring_PIP", "MIDDLE_DIP",
                   "R_Middle_MCP_AA", "thumbTip", "Pinky", "R_Ring_Nub", "x"]  # fmt: skip


@FUZZ
@given(st.data())
def test_random_anatomical_skeletons(data):
    """Leap geometry under anatomical names (R_<Finger>_<slot>), then renamed, re-parented or scaled at random: the
    structural matcher either maps a hand or raises BVHError."""
    from vqace.data.bvh import BVHData, BVHJoint

    slots = {"Thumb": ("CMC", "MCP", "IP")} | {f: ("MCP", "PIP", "DIP") for f in ("Index", "Mid", "Ring", "Pinky")}
    word = {"Mid": "Middle", "Pinky": "Little"}
    base = small_hand(5, data.draw(st.integers(0, 3)))
    joints = []
    for j in base.joints:
        name = j.name
        if name[1:-1] in slots and name[-1] in "123":
            name = f"R_{word.get(name[1:-1], name[1:-1])}_{slots[name[1:-1]][int(name[-1]) - 1]}"
        elif name == "rHand":
            name = "R_Wrist"
        joints.append(BVHJoint(name, j.parent, j.offset.copy(), j.channels, j.channel_start, j.end_site))
    for _ in range(data.draw(st.integers(0, 4))):
        k = data.draw(st.integers(0, len(joints) - 1))
        op = data.draw(st.sampled_from(["rename", "reparent", "scale"]))
        if op == "rename" and not joints[k].end_site:
            joints[k].name = data.draw(st.sampled_from(ANATOMICAL_POOL))
        elif op == "reparent" and k > 0:
            joints[k].parent = data.draw(st.integers(-1, k - 1))
        elif op == "scale":
            joints[k].offset = joints[k].offset * data.draw(st.sampled_from([0.0, 1e-6, 1e3, -1.0]))
    text = bvh_text(BVHData(joints, base.motion, 0.025, 5), precision=3)
    _read(text)
