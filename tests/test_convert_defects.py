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


def test_every_real_recording_but_the_suit_converts(glove_dir):
    """Default flags: every file in ../shared/data/glove reads (static check passed), except the suit recording."""
    from vqace.data.convert import ConvertOptions, collect_inputs, read_any

    opts = ConvertOptions()
    seen = 0
    for path in collect_inputs([glove_dir]):
        if path.name == "jesse_dance.bvh":
            with pytest.raises(BVHError, match="fingers do not move"):
                read_any(path, opts)
            continue
        rec = read_any(path, opts)
        assert rec.keypoints is not None and not finger_motion(rec.keypoints).static, path
        seen += 1
    assert seen >= 12
