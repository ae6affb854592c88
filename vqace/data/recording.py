"""What every reader returns: one recording, either 21 MANO-order hand keypoints or 11 joint values per frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from vqace.errors import InputError

#: MANO keypoint order: 0 wrist; thumb 1-4 (CMC, MCP, IP, tip); index 5-8; middle 9-12; ring 13-16; pinky 17-20.
MANO_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)  # fmt: skip
NUM_KEYPOINTS = 21


@dataclass
class Recording:
    """One input file, read.

    Attributes:
        source: the file it came from.
        times: (T,) seconds from the first kept frame, strictly increasing.
        keypoints: (T, 21, 3) MANO-order points in metres, right-hand chirality (left hands mirrored), or None.
        joints: (T, 11) joint values in actuator space (joint-table order), or None (then retargeting is needed).
        hand: "right" or "left": the hand the data came from.
        convention: the skeleton convention detected or forced (e.g. "rokoko_studio", "leap", "mcap_mano").
        notes: human-readable remarks for the summary (e.g. "dropped a leading all-zero rest row").
    """

    source: Path
    times: np.ndarray
    keypoints: np.ndarray | None = None
    joints: np.ndarray | None = None
    hand: str = "right"
    convention: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.times.shape[0])

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if self.num_frames else 0.0


#: Keypoints that move less than this (metres) in the hand's own frame mean the fingers were not recorded.
STATIC_FINGER_THRESHOLD = 0.002
#: At most this many leading frames (and at most a tenth of the recording) may be left out as a pose frame (e.g. a
#: T-pose the exporter put before a frozen hand) when judging whether the fingers move.
MAX_POSE_FRAMES = 5


def hand_frames(keypoints: np.ndarray) -> np.ndarray:
    """Per-frame hand frames built from the keypoints, as rotations whose columns are lateral, forward, normal.

    forward = wrist (0) -> middle MCP (9); lateral = pinky MCP (17) -> index MCP (5) made orthogonal to forward;
    normal = lateral x forward. A proper rotation for either chirality (the same frame the retargeter uses).

    Args:
        keypoints: (T, 21, 3) MANO-order keypoints.

    Returns:
        (T, 3, 3) world-from-hand rotations; NaN where the wrist and MCPs are degenerate (coincident or collinear).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        y = kp[:, 9] - kp[:, 0]
        y = y / np.linalg.norm(y, axis=-1, keepdims=True)
        lat = kp[:, 5] - kp[:, 17]
        x = lat - np.sum(lat * y, axis=-1, keepdims=True) * y
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def hand_local(keypoints: np.ndarray) -> np.ndarray:
    """(T, 21, 3) keypoints relative to the wrist, in each frame's :func:`hand_frames` (wrist and arm motion removed).

    Frames whose hand frame is degenerate keep the world axes (wrist translation removed only).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    rot = hand_frames(kp)
    rot[~np.isfinite(rot).all(axis=(1, 2))] = np.eye(3)
    return np.einsum("tji,tkj->tki", rot, kp - kp[:, :1])


@dataclass(frozen=True)
class FingerMotion:
    """How much the fingers move relative to the wrist (:func:`finger_motion`).

    Attributes:
        moved: the largest distance (metres) any keypoint gets from its place in the first judged frame, in the
            hand's own frame, over the judged frames.
        frames: number of frames judged.
        lead: leading frames left out as a pose frame that differs from the rest (0 = none).
    """

    moved: float
    frames: int
    lead: int = 0

    @property
    def static(self) -> bool:
        return not self.moved >= STATIC_FINGER_THRESHOLD


def _spread(local: np.ndarray) -> float:
    """Largest distance of any point from its place in the first frame (frames with NaN points ignored)."""
    d = np.linalg.norm(local - local[:1], axis=-1)
    return float(np.nanmax(d)) if np.isfinite(d).any() else 0.0


def finger_motion(keypoints: np.ndarray) -> FingerMotion:
    """Judge whether fingers move, robustly to a leading pose frame.

    A recording whose first frame (or first few) is a T-pose and whose hand is frozen afterwards moves a lot
    between frames 0 and 2 and never again: judged over all frames it would pass. So leading frames (at most
    :data:`MAX_POSE_FRAMES`, at most a tenth of the recording) are left out when the rest alone is static; a
    recording with any motion after them is judged over all its frames.

    Args:
        keypoints: (T, 21, 3) MANO-order keypoints, metres, any world frame.

    Returns:
        :class:`FingerMotion`.
    """
    local = hand_local(keypoints)
    whole = FingerMotion(_spread(local), local.shape[0])
    if not whole.static:
        max_lead = min(MAX_POSE_FRAMES, local.shape[0] // 10)
        for lead in range(1, max_lead + 1):
            rest = FingerMotion(_spread(local[lead:]), local.shape[0] - lead, lead)
            if rest.static:
                return rest
    return whole


def check_fingers_move(
    keypoints: np.ndarray,
    where: str,
    *,
    allow_static: bool,
    notes: list[str],
    error: type[Exception] = InputError,
    other_hand: tuple[str, Callable[[], np.ndarray]] | None = None,
) -> FingerMotion:
    """Refuse keypoints whose fingers never move relative to the wrist (the one static-finger check every reader
    calls); with ``allow_static`` append a note instead.

    Args:
        keypoints: (T, 21, 3) metres.
        where: the file, for messages.
        allow_static: accept a static recording (noted).
        notes: the recording's notes; a note is appended when a pose frame was left out or a static file allowed.
        error: the exception type to raise (a reader's own :class:`~vqace.errors.InputError` subclass).
        other_hand: (name, a function returning that hand's keypoints (T, 21, 3) in metres) where the file has
            the other hand too: the refusal then says whether its fingers move.

    Raises:
        ``error``: ``"<where>: the fingers do not move (...) ... Refused ...; pass --allow-static ..."``.
    """
    m = finger_motion(keypoints)
    if not m.static:
        return m
    pose = (f", after leaving out {m.lead} leading pose frame{'s' if m.lead > 1 else ''} that differ"
            f"{'s' if m.lead == 1 else ''} from the rest" if m.lead else "")
    msg = (f"the fingers do not move (keypoints move at most {m.moved * 1000:.2f} mm relative to the wrist over "
           f"{m.frames} frames{pose}): a suit recorded without gloves?")
    if not allow_static:
        hint = ""
        if other_hand is not None and not finger_motion(other_hand[1]()).static:
            hint = f" (the {other_hand[0]} hand's fingers do move: pass --hand {other_hand[0]})"
        raise error(f"{where}: {msg} Refused{hint}; pass --allow-static to convert it anyway")
    notes.append(msg + " (allowed)")
    return m
