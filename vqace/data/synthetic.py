"""Synthetic human-like hand motion, written as a Rokoko-Studio-style BVH file.

**A stand-in for real recordings**, for demos and tests: no public glove recording with moving fingers and a
licence that allows redistribution was at hand. It is not human data, and a tokenizer trained on it learns this
generator's habits.

How it moves: a library of grasp and gesture poses (:data:`POSES`: fist, pinch, tripod, power grasp, lateral pinch,
point, ok sign, ...), each visit perturbed along a few postural-synergy directions (:data:`SYNERGIES`: overall
closure, MCP-vs-IP flexion, radial-ulnar gradient, spread), joined by minimum-jerk transitions
(10 s^3 - 15 s^4 + 6 s^5) with per-finger timing jitter; each grasp is held for seconds with small re-grasping
adjustments, plus a 4-9 Hz jitter and slow wrist, forearm, arm and body motion (:class:`MotionTiming`). Flexion
spans the full human range (MCP to ~90 deg, PIP to ~105 deg), so a retargeted Faive hand sweeps most of its ranges.

Calibrated to real manipulation: after conversion (Faive hand, 50 Hz, actuator space) the motion moves about as far
in 1 s and as fast as real two-hand manipulation mocap (about 0.10 rad and 0.34 rad/s, :func:`motion_stats`);
matching two averages keeps it a stand-in, not human data.

The skeleton is a full Rokoko Studio body (``Hips`` ... ``RightHand``, ``RightInHandIndex``, ``RightHandIndex1..3``
+ End Sites; Yrot Xrot Zrot channels, 6 on the root), in centimetres, adult proportions (wrist -> middle tip
18.6 cm). The character faces +z with y up; in its rest pose the arms point sideways, palms down. With
``hand="right"`` or ``"left"`` only that arm carries finger joints (the other ends at its wrist, like a suit with
one glove); ``"both"`` animates both hands independently. Deterministic for a seed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vqace.data.bvh import BVHData, BVHJoint, write_bvh

log = logging.getLogger(__name__)

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")
JOINT_CHANNELS = ("Yrotation", "Xrotation", "Zrotation")  # Rokoko's order: R = Ry @ Rx @ Rz

LONG_FINGERS = ("index", "middle", "ring", "pinky")
#: Parameters of one hand pose (degrees): thumb opposition / CMC flexion / MCP / IP, then per long finger
#: MCP flexion, PIP flexion, DIP flexion, abduction (+ = toward the thumb).
PARAMS: tuple[str, ...] = ("thumb_opp", "thumb_cmc", "thumb_mcp", "thumb_ip") + tuple(
    f"{f}_{k}" for f in LONG_FINGERS for k in ("mcp", "pip", "dip", "abd")
)
_P = {n: i for i, n in enumerate(PARAMS)}
#: Parameter groups that share one timing jitter (one finger each).
FINGER_GROUPS: tuple[tuple[int, ...], ...] = ((0, 1, 2, 3),) + tuple(
    tuple(range(4 + 4 * k, 8 + 4 * k)) for k in range(4)
)

LIMITS = np.array(
    [(-10, 80), (-20, 45), (-10, 65), (-15, 85)] + [(-15, 95), (0, 110), (-5, 85), (-25, 20)] * 4, dtype=np.float64
)  # (20, 2) degrees


def _pose(thumb, index, middle, ring, pinky) -> np.ndarray:
    return np.array(list(thumb) + list(index) + list(middle) + list(ring) + list(pinky), dtype=np.float64)


#: Grasp and gesture poses: thumb (opp, cmc, mcp, ip); fingers (mcp, pip, dip, abd), degrees. The thumb angles of
#: the contact poses were solved so the thumb tip meets its target (pinch, ok sign: the index tip, within 6 mm;
#: tripod: between index and middle tips; lateral pinch: the side of the index middle phalanx; thumb to pinky: the
#: pinky tip; thumb tuck: across the palm to the pinky MCP).
POSES: dict[str, np.ndarray] = {
    "open": _pose((5, 0, 5, 0), (0, 3, 2, 6), (0, 3, 2, 0), (0, 3, 2, -5), (0, 3, 2, -10)),
    "relaxed": _pose((25, 10, 15, 12), (20, 30, 15, 2), (25, 35, 18, 0), (30, 40, 20, -2), (35, 40, 20, -4)),
    "spread": _pose((0, -15, 0, -5), (-8, 0, 0, 15), (-8, 0, 0, 0), (-8, 0, 0, -12), (-8, 0, 0, -22)),
    "fist": _pose((23, 43, -5, 82), (88, 105, 70, 0), (90, 105, 72, 0), (92, 105, 72, 0), (94, 102, 70, 0)),
    "power_grasp": _pose((52, 42, -8, 35), (55, 65, 38, 0), (58, 68, 40, 0), (60, 70, 40, -2), (62, 70, 38, -4)),
    "pinch": _pose((55, 22, 5, 5), (42, 48, 24, 2), (38, 45, 22, 0), (40, 50, 25, -2), (42, 50, 25, -4)),
    "tripod": _pose((65, 20, 5, 5), (40, 45, 22, 0), (44, 46, 22, 0), (60, 75, 45, 0), (64, 75, 45, 0)),
    "lateral_pinch": _pose((-5, 44, -8, 80), (55, 85, 50, 0), (75, 95, 65, 0), (78, 95, 65, 0), (80, 95, 65, 0)),
    "point": _pose((40, 25, 45, 35), (0, 2, 2, 4), (85, 100, 68, 0), (88, 100, 70, 0), (90, 98, 68, 0)),
    "ok_sign": _pose((38, 26, 10, 26), (45, 55, 28, 2), (5, 6, 4, 0), (5, 6, 4, -6), (5, 6, 4, -12)),
    "peace": _pose((50, 30, 45, 35), (0, 3, 2, 10), (0, 3, 2, -6), (88, 102, 70, 0), (90, 100, 68, 0)),
    "thumbs_up": _pose((-5, -10, 0, 0), (88, 105, 70, 0), (90, 105, 72, 0), (92, 105, 72, 0), (94, 102, 70, 0)),
    "hook": _pose((25, 10, 15, 10), (0, 90, 60, 0), (0, 92, 62, 0), (0, 92, 62, 0), (0, 90, 60, 0)),
    "flat_grasp": _pose((30, 5, 10, 5), (70, 5, 5, 0), (72, 5, 5, 0), (74, 5, 5, 0), (76, 5, 5, 0)),
    "thumb_to_pinky": _pose((80, 6, 33, 14), (5, 6, 4, 0), (10, 12, 8, 0), (25, 30, 15, 0), (45, 45, 25, -2)),
    "thumb_tuck": _pose((80, 45, 21, 85), (0, 3, 2, 4), (0, 3, 2, 0), (0, 3, 2, -4), (0, 3, 2, -8)),
}


def _synergy(**kw: float) -> np.ndarray:
    v = np.zeros(len(PARAMS))
    for k, x in kw.items():
        if k in _P:
            v[_P[k]] = x
        else:  # a prefix: "mcp" -> every finger's mcp
            for name, i in _P.items():
                if name.endswith("_" + k) and not name.startswith("thumb"):
                    v[i] = x
    return v / np.linalg.norm(v)


#: Postural-synergy directions (unit vectors over :data:`PARAMS`) and their spread (degrees, 1 std).
SYNERGIES: tuple[tuple[np.ndarray, float], ...] = (
    (_synergy(mcp=1.0, pip=1.0, dip=0.7, thumb_opp=0.6, thumb_mcp=0.6, thumb_ip=0.5), 14.0),
    (_synergy(mcp=1.0, pip=-0.8, dip=-0.6), 9.0),
    (_synergy(index_mcp=-1.0, middle_mcp=-0.3, ring_mcp=0.4, pinky_mcp=1.0,
               index_pip=-1.0, middle_pip=-0.3, ring_pip=0.4, pinky_pip=1.0), 8.0),  # fmt: skip
    (_synergy(index_abd=1.0, ring_abd=-1.0, pinky_abd=-1.5, thumb_cmc=-0.6), 5.0),
)

# ----------------------------------------------------------------------------------------------------- skeleton
# Right hand in the rest pose: fingers along -x, palm facing -y, thumb side +z (centimetres).
_RIGHT_FINGERS = {
    # finger: (InHand offset, MCP offset, proximal, middle, distal-to-tip)
    "Index": ((-2.6, 0.0, 1.4), (-6.6, 0.2, 0.9), 4.0, 2.4, 2.0),
    "Middle": ((-2.7, 0.0, 0.45), (-6.4, 0.2, 0.1), 4.5, 2.8, 2.2),
    "Pinky": ((-2.4, -0.1, -1.4), (-5.2, -0.1, -1.4), 3.3, 1.9, 1.9),
    "Ring": ((-2.6, 0.0, -0.5), (-5.9, 0.1, -0.7), 4.2, 2.7, 2.1),
}
_THUMB_CMC = np.array((-2.0, -0.8, 2.2))
_THUMB_DIR = np.array((-0.62, -0.25, 0.74)) / np.linalg.norm((-0.62, -0.25, 0.74))
_THUMB_LENGTHS = (4.6, 3.2, 2.8)  # metacarpal, proximal, distal-to-tip
_PALM_NORMAL = np.array((0.0, -1.0, 0.0))
_THUMB_FLEX_AXIS = np.cross(_THUMB_DIR, _PALM_NORMAL) / np.linalg.norm(np.cross(_THUMB_DIR, _PALM_NORMAL))


class _Builder:
    def __init__(self) -> None:
        self.joints: list[BVHJoint] = []
        self.n_ch = 0

    def add(self, name: str, parent: int, offset, channels=JOINT_CHANNELS) -> int:
        self.joints.append(BVHJoint(name, parent, np.asarray(offset, dtype=np.float64), tuple(channels), self.n_ch))
        self.n_ch += len(channels)
        return len(self.joints) - 1

    def end(self, parent: int, offset) -> int:
        self.joints.append(BVHJoint("End Site", parent, np.asarray(offset, dtype=np.float64), (), 0, True))
        return len(self.joints) - 1


def _mirror(offset, side: str) -> np.ndarray:
    o = np.asarray(offset, dtype=np.float64).copy()
    if side == "Left":
        o[0] = -o[0]
    return o


def _add_hand(b: _Builder, side: str, wrist: int) -> None:
    for finger, (inhand, mcp, l1, l2, l3) in _RIGHT_FINGERS.items():
        j = b.add(f"{side}InHand{finger}", wrist, _mirror(inhand, side))
        j = b.add(f"{side}Hand{finger}1", j, _mirror(mcp, side))
        j = b.add(f"{side}Hand{finger}2", j, _mirror((-l1, 0, 0), side))
        j = b.add(f"{side}Hand{finger}3", j, _mirror((-l2, 0, 0), side))
        b.end(j, _mirror((-l3, 0, 0), side))
    j = b.add(f"{side}HandThumb1", wrist, _mirror(_THUMB_CMC, side))
    for k, length in enumerate(_THUMB_LENGTHS):
        off = _mirror(_THUMB_DIR * length, side)
        if k < 2:
            j = b.add(f"{side}HandThumb{k + 2}", j, off)
        else:
            b.end(j, off)


def _skeleton(hands: tuple[str, ...]) -> list[BVHJoint]:
    b = _Builder()
    hips = b.add("Hips", -1, (0.0, 94.0, 0.0), ROOT_CHANNELS)
    spine = b.add("Spine", hips, (0.0, 9.0, -1.0))
    spine1 = b.add("Spine1", spine, (0.0, 11.0, 0.0))
    spine2 = b.add("Spine2", spine1, (0.0, 12.0, 0.0))

    def arm(side: str) -> None:
        sh = b.add(f"{side}Shoulder", spine2, _mirror((-3.5, 9.0, 0.0), side))
        up = b.add(f"{side}Arm", sh, _mirror((-13.0, 0.0, 0.0), side))
        fore = b.add(f"{side}ForeArm", up, _mirror((-27.0, 0.0, 0.0), side))
        wrist = b.add(f"{side}Hand", fore, _mirror((-26.0, 0.0, 0.0), side))
        if side.lower() in hands:
            _add_hand(b, side, wrist)
        else:
            b.end(wrist, _mirror((-9.0, 0.0, 0.0), side))

    arm("Left")
    neck = b.add("Neck", spine2, (0.0, 14.0, 1.0))
    head = b.add("Head", neck, (0.0, 10.0, 1.0))
    b.end(head, (0.0, 18.0, 0.0))
    arm("Right")
    for side in ("Left", "Right"):
        up = b.add(f"{side}UpLeg", hips, _mirror((-9.0, -6.0, 0.0), side))
        leg = b.add(f"{side}Leg", up, (0.0, -42.0, 0.0))
        foot = b.add(f"{side}Foot", leg, (0.0, -41.0, 0.0))
        toe = b.add(f"{side}ToeBase", foot, (0.0, -7.0, 12.0))
        b.end(toe, (0.0, 0.0, 6.0))
    return b.joints


# ------------------------------------------------------------------------------------------------------- motion
def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of s clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, amp: float, f_lo: float, f_hi: float, n: int = 3):
    """(T,) sum of n sinusoids of random frequency in [f_lo, f_hi] Hz and phase, peak about ``amp``."""
    f = rng.uniform(f_lo, f_hi, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = rng.uniform(0.5, 1.0, n)
    return amp * (np.sin(2 * np.pi * f[None] * t[:, None] + ph[None]) @ a) / a.sum()


@dataclass(frozen=True)
class MotionTiming:
    """Timing and amplitudes of the finger motion (seconds, degrees); the defaults are the calibrated ones.

    A recording is a sequence of grasps: a minimum-jerk transition to a new pose of :data:`POSES` (``transition_s``;
    the pose perturbed along :data:`SYNERGIES` by ``pose_std`` times their spreads), then ``grasp_s`` seconds at
    that grasp, during which the fingers make small re-grasping adjustments (a minimum-jerk step of ``adjust_s`` to
    the grasp perturbed by ``adjust_std`` times the synergy spreads, then a pause of ``adjust_gap_s``), plus a
    4-9 Hz jitter of about ``tremor_deg`` (tremor, and the tracking noise a real capture has). Ranges are
    (low, high) of uniform draws.

    Calibration (docs/data.md, "Synthetic recordings"): after conversion (retargeted to the Faive hand, 50 Hz,
    actuator space) 8 recordings of 30 s give mean |q(t + 1 s) - q(t)| about 0.10 rad and mean joint speed about
    0.34 rad/s (:func:`motion_stats`), as measured on real two-hand manipulation mocap. Before 2026-12-17 the
    generator changed grasp every 0.6-2 s without adjustments (``grasp_s=(0.15, 0.9)``, ``adjust_std=0``,
    ``tremor_deg=1``): 0.230 rad and 0.32 rad/s, more than twice the real displacement.
    """

    transition_s: tuple[float, float] = (0.45, 1.1)
    grasp_s: tuple[float, float] = (1.7, 4.3)
    adjust_s: tuple[float, float] = (0.12, 0.3)
    adjust_gap_s: tuple[float, float] = (0.0, 0.1)
    adjust_std: float = 0.4
    pose_std: float = 1.0
    tremor_deg: float = 2.3


#: The generator's timing: see :class:`MotionTiming` and docs/data.md ("Synthetic recordings") for the calibration.
TIMING = MotionTiming()


def hand_pose_trajectory(t: np.ndarray, rng: np.random.Generator,
                         timing: MotionTiming | None = None) -> tuple[np.ndarray, list[str]]:  # fmt: skip
    """(T, 20) pose parameters (degrees, :data:`PARAMS` order) over times ``t``, and the visited pose names.

    Each finger moves to the next target by a minimum-jerk step whose start and duration are jittered per finger;
    the trajectory is the start pose plus the sum of all steps, so overlapping steps stay smooth. Targets are the
    grasps of :data:`POSES` (perturbed along :data:`SYNERGIES`) and, while a grasp is held, small adjustments
    around it (``timing``, default :data:`TIMING`).
    """
    tm = TIMING if timing is None else timing
    names = list(POSES)
    seq = ["relaxed"]
    targets = [POSES["relaxed"]]
    starts, durs = [], []
    clock = rng.uniform(0.1, 0.6)

    def perturbed(base: np.ndarray, scale: float) -> np.ndarray:
        out = base.copy()
        for vec, std in SYNERGIES:
            out = out + rng.normal(0.0, std * scale) * vec
        return np.clip(out + rng.normal(0.0, 2.0 * scale, out.shape), LIMITS[:, 0], LIMITS[:, 1])

    while clock < t[-1]:
        nxt = names[rng.integers(len(names))]
        while nxt == seq[-1]:
            nxt = names[rng.integers(len(names))]
        seq.append(nxt)
        grasp = perturbed(POSES[nxt], tm.pose_std)  # this visit's version of the pose
        dur = rng.uniform(*tm.transition_s)
        starts.append(clock)
        durs.append(dur)
        targets.append(grasp)
        clock += dur
        leave = clock + rng.uniform(*tm.grasp_s)
        clock += rng.uniform(*tm.adjust_gap_s) if tm.adjust_std > 0 else 0.0
        while tm.adjust_std > 0 and clock < leave and clock < t[-1]:  # re-grasping adjustments around the grasp
            dur = rng.uniform(*tm.adjust_s)
            starts.append(clock)
            durs.append(dur)
            targets.append(perturbed(grasp, tm.adjust_std))
            clock += dur + rng.uniform(*tm.adjust_gap_s)
        clock = max(clock, leave)
    targets_a = np.stack(targets)  # (K + 1, 20)
    deltas = np.diff(targets_a, axis=0)  # (K, 20)
    out = np.broadcast_to(targets_a[0], (t.shape[0], len(PARAMS))).copy()
    starts_a, durs_a = np.asarray(starts), np.asarray(durs)
    for group in FINGER_GROUPS:
        g = list(group)
        s0 = starts_a + rng.uniform(-0.08, 0.08, len(starts))
        d = durs_a * rng.uniform(0.85, 1.15, len(starts))
        steps = np.zeros((t.shape[0] + 1, len(g)))
        for k in range(len(starts)):  # loop over transitions, not frames
            i0, i1 = np.searchsorted(t, [s0[k], s0[k] + d[k]])
            out[i0:i1, g] += deltas[k, g] * min_jerk((t[i0:i1] - s0[k]) / d[k])[:, None]
            steps[i1] += deltas[k, g]
        out[:, g] += np.cumsum(steps, axis=0)[: t.shape[0]]
    for i in range(len(PARAMS)):  # tremor and tracking jitter, about tm.tremor_deg
        out[:, i] += _smooth_noise(rng, t, tm.tremor_deg, 4.0, 9.0)
    return out, seq


def motion_stats(q: np.ndarray, fps: float, lag_s: float = 1.0) -> dict[str, float]:
    """How far and how fast a joint trajectory moves: the two statistics the generator is calibrated to.

    Args:
        q: (T, J) joint angles (radians) of ONE episode, sampled at ``fps``.
        fps: frame rate of ``q``.
        lag_s: horizon of the displacement statistic, seconds (1 s: a tokenizer chunk).

    Returns:
        ``disp_1s``: mean over frames t and joints of |q(t + lag_s) - q(t)| (rad); ``speed``: mean over frames and
        joints of |q(t + 1) - q(t)| * fps (rad/s); ``frames``: T (the weight of this episode when pooling;
        ``disp_frames``: the number of t with t + lag inside the episode, 0 when the episode is shorter than the lag).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] < 2:
        raise ValueError(f"q: expected (T >= 2, J) joint angles, got shape {q.shape}")
    lag = max(1, int(round(lag_s * fps)))
    disp = np.abs(q[lag:] - q[:-lag]) if q.shape[0] > lag else np.zeros((0, q.shape[1]))
    speed = np.abs(np.diff(q, axis=0)) * fps
    return {"disp_1s": float(disp.mean()) if disp.size else float("nan"), "speed": float(speed.mean()),
            "frames": int(q.shape[0]), "disp_frames": int(disp.shape[0])}  # fmt: skip


def pooled_motion_stats(episodes: list[np.ndarray], fps: float, lag_s: float = 1.0) -> dict[str, float]:
    """:func:`motion_stats` over several episodes, each frame pair counted once (no pair crosses an episode)."""
    parts = [motion_stats(q, fps, lag_s) for q in episodes]
    if not parts:
        raise ValueError("episodes: no episode given")
    n_disp = sum(p["disp_frames"] for p in parts)
    n_speed = sum(p["frames"] - 1 for p in parts)
    disp = sum(p["disp_1s"] * p["disp_frames"] for p in parts if p["disp_frames"]) / n_disp if n_disp else float("nan")
    return {"disp_1s": float(disp), "speed": float(sum(p["speed"] * (p["frames"] - 1) for p in parts) / n_speed),
            "episodes": len(parts), "frames": sum(p["frames"] for p in parts)}  # fmt: skip


def _euler(r: Rotation) -> np.ndarray:
    """(T, 3) Yrot Xrot Zrot degrees of a rotation (Rokoko channel order: R = Ry @ Rx @ Rz)."""
    return r.as_euler("YXZ", degrees=True)


def _hand_channels(p: np.ndarray) -> dict[str, np.ndarray]:
    """Right-hand joint suffix ('HandIndex1', ...) -> (T, 3) Yrot Xrot Zrot channels from (T, 20) parameters."""
    T = p.shape[0]
    zero = np.zeros(T)
    ch: dict[str, np.ndarray] = {}
    cup = {"Index": 0.0, "Middle": 0.0, "Ring": 0.12, "Pinky": 0.25}
    for finger in _RIGHT_FINGERS:
        f = finger.lower()
        mcp, pip, dip, abd = (p[:, _P[f"{f}_{k}"]] for k in ("mcp", "pip", "dip", "abd"))
        ch[f"InHand{finger}"] = np.stack([zero, zero, cup[finger] * np.clip(mcp, 0, None)], axis=1)
        ch[f"Hand{finger}1"] = np.stack([abd, zero, mcp], axis=1)  # Ry(abd) @ Rz(flex)
        ch[f"Hand{finger}2"] = np.stack([zero, zero, pip], axis=1)
        ch[f"Hand{finger}3"] = np.stack([zero, zero, dip], axis=1)
    opp, cmc, tmcp, tip = (p[:, _P[f"thumb_{k}"]] for k in ("opp", "cmc", "mcp", "ip"))
    r1 = Rotation.from_euler("x", opp[:, None], degrees=True) * Rotation.from_euler("y", -cmc[:, None], degrees=True)
    ch["HandThumb1"] = _euler(r1)
    ch["HandThumb2"] = _euler(Rotation.from_rotvec(np.radians(tmcp)[:, None] * _THUMB_FLEX_AXIS))
    ch["HandThumb3"] = _euler(Rotation.from_rotvec(np.radians(tip)[:, None] * _THUMB_FLEX_AXIS))
    return ch


def _arm_channels(t: np.ndarray, rng: np.random.Generator, active: bool) -> dict[str, np.ndarray]:
    """Right-arm joint suffix -> (T, 3) Yrot Xrot Zrot: the hand held in front of the body, moving slowly."""
    T = t.shape[0]
    amp = 1.0 if active else 0.3
    zero = np.zeros(T)
    # Shoulder: arm lowered (Rz +) and brought forward (Ry +).
    sh = np.stack([40 + amp * _smooth_noise(rng, t, 12, 0.03, 0.2), zero + amp * _smooth_noise(rng, t, 8, 0.03, 0.2),
                   55 + amp * _smooth_noise(rng, t, 10, 0.03, 0.2)], axis=1)  # fmt: skip
    elbow = np.stack([75 + amp * _smooth_noise(rng, t, 20, 0.05, 0.3), amp * _smooth_noise(rng, t, 35, 0.05, 0.35),
                      zero], axis=1)  # fmt: skip  # flexion, pronation/supination
    wrist = np.stack([amp * _smooth_noise(rng, t, 10, 0.1, 0.5), zero, amp * _smooth_noise(rng, t, 25, 0.1, 0.6)],
                     axis=1)  # fmt: skip  # deviation, flexion/extension
    return {"Shoulder": np.zeros((T, 3)), "Arm": sh, "ForeArm": elbow, "Hand": wrist}


def synthetic_bvh(seconds: float = 30.0, fps: float = 60.0, seed: int = 0, hand: str = "right") -> BVHData:
    """Generate a synthetic recording (see the module docstring) as :class:`~vqace.data.bvh.BVHData`.

    Args:
        seconds: duration; the file has round(seconds * fps) rows.
        fps: frame rate (the frame time is 1 / fps).
        seed: random seed; the same seed gives the same file.
        hand: "right", "left" or "both": which hands carry (moving) finger joints.

    Returns:
        BVHData in centimetres with a Rokoko Studio skeleton; ``notes`` lists the visited poses.
    """
    if hand not in ("right", "left", "both"):
        raise ValueError(f"hand: expected 'right', 'left' or 'both', got {hand!r}")
    if not (seconds > 0 and fps > 0):
        raise ValueError(f"seconds and fps must be positive, got seconds={seconds}, fps={fps}")
    T = max(2, int(round(seconds * fps)))
    t = np.arange(T) / fps
    hands = ("right", "left") if hand == "both" else (hand,)
    joints = _skeleton(hands)
    index = {j.name: i for i, j in enumerate(joints) if not j.end_site}
    n_ch = sum(len(j.channels) for j in joints)
    motion = np.zeros((T, n_ch))
    rng = np.random.default_rng(seed)

    def put(name: str, values: np.ndarray) -> None:
        j = joints[index[name]]
        motion[:, j.channel_start : j.channel_start + values.shape[1]] = values

    body = np.random.default_rng([seed, 1])
    root = np.stack([_smooth_noise(body, t, 3, 0.02, 0.1), 94 + _smooth_noise(body, t, 1, 0.05, 0.2),
                     _smooth_noise(body, t, 3, 0.02, 0.1), _smooth_noise(body, t, 10, 0.02, 0.08),
                     _smooth_noise(body, t, 2, 0.05, 0.2), _smooth_noise(body, t, 2, 0.05, 0.2)], axis=1)  # fmt: skip
    put("Hips", root)
    for name in ("Spine", "Spine1", "Spine2", "Neck", "Head"):
        put(name, np.stack([_smooth_noise(body, t, 3, 0.05, 0.3) for _ in range(3)], axis=1))
    notes = []
    for side in ("Right", "Left"):
        active = side.lower() in hands
        arm = _arm_channels(t, np.random.default_rng([seed, 2, side == "Left"]), active)
        chans = dict(arm)
        if active:
            params, seq = hand_pose_trajectory(t, np.random.default_rng([seed, 3, side == "Left"]))
            chans.update(_hand_channels(params))
            notes.append(f"{side.lower()} hand poses: {' '.join(seq)}")
        for suffix, values in chans.items():
            if side == "Left":  # mirror through the x = 0 plane: Ry and Rz angles change sign, Rx does not
                values = values * np.array([-1.0, 1.0, -1.0])
            put(f"{side}{suffix}", values)
    log.debug("synthetic recording: %d frames at %g fps, hands %s", T, fps, hands)
    return BVHData(joints, motion, 1.0 / fps, T, source=f"<synthetic seed={seed}>", notes=notes)


def write_synthetic_bvh(
    path: str | Path, *, seconds: float = 30.0, fps: float = 60.0, seed: int = 0, hand: str = "right"
) -> Path:
    """Write :func:`synthetic_bvh` to ``path`` (Rokoko Studio naming, cm, 4 decimals). Returns the path."""
    data = synthetic_bvh(seconds=seconds, fps=fps, seed=seed, hand=hand)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bvh(path, data, precision=4)


def main(argv=None) -> int:
    """``python -m vqace.data.synthetic OUT.bvh [--seconds S] [--seed N] [--hand right|left|both]``."""
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m vqace.data.synthetic",
        description="Write a synthetic Rokoko-Studio-style glove recording (a stand-in for real recordings).",
    )
    p.add_argument("out", type=Path, help="BVH file to write")
    p.add_argument("--seconds", type=float, default=30.0, help="length (default: %(default)s)")
    p.add_argument("--fps", type=float, default=60.0, help="frame rate of the file (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same file")
    p.add_argument("--hand", choices=("right", "left", "both"), default="right", help="animated hand(s)")
    args = p.parse_args(argv)
    path = write_synthetic_bvh(args.out, seconds=args.seconds, fps=args.fps, seed=args.seed, hand=args.hand)
    print(f"wrote {path} ({args.seconds:g} s at {args.fps:g} fps, {args.hand} hand, seed {args.seed})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
