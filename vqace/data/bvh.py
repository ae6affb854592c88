"""BVH reader: a vectorised parser and forward kinematics (numpy) to 21 MANO-order hand keypoints.

Handled quirks of files in the wild: per-joint channel orders, 3 or 6 channels on any joint (position channels
replace that joint's OFFSET, as for a root), angles past +-180 deg (only rotation matrices are built, never
interpolated angles), a header frame count one less than the rows, no final newline, End Sites as fingertips,
cm / mm / m units (detected from the hand's size or given), non-round frame times, a leading all-zero rest row.

The MOTION block is parsed by one numpy call and the kinematics loop over joints, never over frames.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vqace.data import skeletons
from vqace.data.recording import STATIC_FINGER_THRESHOLD, Recording, check_fingers_move  # noqa: F401 (re-export)
from vqace.errors import BVHError

log = logging.getLogger(__name__)

#: Canonical channel names (the file may use any case).
POSITION_CHANNELS: tuple[str, ...] = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS: tuple[str, ...] = ("Xrotation", "Yrotation", "Zrotation")
_CHANNEL_CANON = {c.lower(): c for c in POSITION_CHANNELS + ROTATION_CHANNELS}

#: units -> metres per file unit.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: Plausible wrist -> middle fingertip length of a human hand (bone lengths summed), metres.
HAND_LENGTH_RANGE = (0.05, 0.6)
_TYPICAL_HAND_LENGTH = 0.18


@dataclass
class BVHJoint:
    """One joint or End Site of the hierarchy.

    Attributes:
        name: joint name as written (an End Site carries ``"End Site"``).
        parent: index of the parent in :attr:`BVHData.joints`, -1 for a root.
        offset: (3,) rest offset from the parent, file units.
        channels: canonical channel names in file order (e.g. ``("Zrotation", "Xrotation", "Yrotation")``).
        channel_start: column of the first channel in :attr:`BVHData.motion`.
        end_site: True for an End Site (no channels, no children).
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...] = ()
    channel_start: int = 0
    end_site: bool = False


@dataclass
class BVHData:
    """A parsed BVH file: hierarchy plus the raw motion table.

    Attributes:
        joints: joints and End Sites in file order (a parent always precedes its children).
        motion: (rows, channels) float64, every motion row of the file, unmodified.
        frame_time: seconds per row.
        header_frames: the ``Frames:`` value of the header.
        source: where it came from, for messages.
        notes: remarks made while parsing (e.g. the header's frame count off by one).
    """

    joints: list[BVHJoint]
    motion: np.ndarray
    frame_time: float
    header_frames: int
    source: str = "<string>"
    notes: list[str] = field(default_factory=list)

    @property
    def num_channels(self) -> int:
        return sum(len(j.channels) for j in self.joints)

    @property
    def names(self) -> list[str | None]:
        """Joint names, ``None`` for End Sites."""
        return [None if j.end_site else j.name for j in self.joints]

    @property
    def parents(self) -> list[int]:
        return [j.parent for j in self.joints]

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (KeyError if absent)."""
        for i, j in enumerate(self.joints):
            if not j.end_site and j.name == name:
                return i
        raise KeyError(name)


# --------------------------------------------------------------------------------------------------------- parsing
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_MOTION = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.M | re.I)
_NONSPACE = re.compile(r"\S")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.I)
_MOTION_HEADER = re.compile(r"\s*Frames\s*:\s*(\S+)\s+Frame\s+Time\s*:\s*(\S+)", re.I)


#: Byte-order marks -> (codec, name in messages).
_BOMS = ((b"\xef\xbb\xbf", "utf-8", "UTF-8"), (b"\xff\xfe", "utf-16-le", "UTF-16"),
         (b"\xfe\xff", "utf-16-be", "UTF-16"))  # fmt: skip


def _decode_bytes(raw: bytes, source: str) -> str:
    for bom, codec, label in _BOMS:
        if raw.startswith(bom):
            try:
                return raw[len(bom) :].decode(codec)
            except UnicodeDecodeError as exc:
                raise BVHError(f"{source}: starts with a {label} byte-order mark but is not valid {label} text "
                               f"(byte {exc.start + len(bom)})") from None
    if b"\x00" in raw[:65536]:
        if _looks_utf16(raw):
            raise BVHError(f"{source}: UTF-16 text without a byte-order mark; save it as UTF-8 (or UTF-16 with a BOM)")
        raise BVHError(f"{source}: binary data (NUL bytes), not a BVH text file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _decode(text_or_bytes: str | bytes, source: str) -> str:
    """Text of a BVH file: UTF-8 (else Latin-1), or UTF-8 / UTF-16 (either byte order) with a byte-order mark."""
    text = text_or_bytes if isinstance(text_or_bytes, str) else _decode_bytes(bytes(text_or_bytes), source)
    if "\x00" in text[:65536]:
        raise BVHError(f"{source}: binary data (NUL bytes), not a BVH text file")
    return text.lstrip("\ufeff")


def _looks_utf16(raw: bytes) -> bool:
    """ASCII text stored as UTF-16 without a BOM: every other byte of the start is NUL."""
    head = raw[:4096]
    if len(head) < 8:
        return False
    even, odd = head[0::2], head[1::2]
    return even.count(0) > 0.9 * len(even) or odd.count(0) > 0.9 * len(odd)


def _float(tok: str, what: str, source: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise BVHError(f"{source}: {what}: expected a number, found {tok[:40]!r}") from None
    if not math.isfinite(v):
        raise BVHError(f"{source}: {what}: value {tok[:40]!r} is not finite")
    return v


def _parse_hierarchy(header: str, source: str) -> list[BVHJoint]:
    toks = _TOKEN.findall(header)
    if not toks or toks[0].upper() != "HIERARCHY":
        found = toks[0][:40] if toks else "nothing"
        raise BVHError(f"{source}: not a BVH file: it does not start with HIERARCHY (found {found!r})")
    joints: list[BVHJoint] = []
    has_offset: list[bool] = []
    stack: list[int] = []
    n_channels = 0
    i, n = 1, len(toks)

    def need(k: int, what: str) -> None:
        if i + k > n:
            raise BVHError(f"{source}: HIERARCHY ends inside {what} (truncated header?)")

    def current(what: str) -> int:
        if not stack:
            raise BVHError(f"{source}: {what} outside any joint in HIERARCHY")
        return stack[-1]

    while i < n:
        tok = toks[i]
        key = tok.upper()
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and stack:
                raise BVHError(f"{source}: ROOT inside joint {joints[stack[-1]].name!r}")
            if key == "JOINT" and not stack:
                raise BVHError(f"{source}: JOINT outside any ROOT in HIERARCHY")
            if stack and joints[stack[-1]].end_site:
                raise BVHError(f"{source}: joint inside an End Site of {joints[joints[stack[-1]].parent].name!r}")
            j = i + 1
            while j < n and toks[j] != "{":
                j += 1
            if j >= n:
                raise BVHError(f"{source}: HIERARCHY ends inside {key} (missing '{{')")
            name = " ".join(toks[i + 1 : j])
            if not name or name == "}":
                raise BVHError(f"{source}: {key} without a name")
            joints.append(BVHJoint(name, stack[-1] if stack else -1, np.zeros(3)))
            has_offset.append(False)
            stack.append(len(joints) - 1)
            i = j + 1
        elif key == "END":
            need(3, "End Site")
            if toks[i + 1].upper() != "SITE" or toks[i + 2] != "{":
                raise BVHError(f"{source}: expected 'End Site {{', found 'End {toks[i + 1][:40]}'")
            parent = current("End Site")
            if joints[parent].end_site:
                raise BVHError(f"{source}: End Site inside an End Site")
            joints.append(BVHJoint("End Site", parent, np.zeros(3), end_site=True))
            has_offset.append(False)
            stack.append(len(joints) - 1)
            i += 3
        elif key == "OFFSET":
            k = current("OFFSET")
            need(4, "OFFSET")
            joints[k].offset = np.array(
                [_float(t, f"OFFSET of {joints[k].name!r}", source) for t in toks[i + 1 : i + 4]]
            )
            has_offset[k] = True
            i += 4
        elif key == "CHANNELS":
            k = current("CHANNELS")
            if joints[k].end_site:
                raise BVHError(f"{source}: CHANNELS on an End Site")
            if joints[k].channels:
                raise BVHError(f"{source}: joint {joints[k].name!r} has two CHANNELS lines")
            need(2, "CHANNELS")
            try:
                count = int(toks[i + 1])
            except ValueError:
                raise BVHError(f"{source}: CHANNELS of {joints[k].name!r}: bad count {toks[i + 1][:40]!r}") from None
            if not 0 <= count <= 6:
                raise BVHError(f"{source}: CHANNELS of {joints[k].name!r}: count {count} (expected 0 to 6)")
            need(2 + count, "CHANNELS")
            chans = []
            for t in toks[i + 2 : i + 2 + count]:
                c = _CHANNEL_CANON.get(t.lower())
                if c is None:
                    raise BVHError(f"{source}: joint {joints[k].name!r}: unknown channel {t[:40]!r}")
                if c in chans:
                    raise BVHError(f"{source}: joint {joints[k].name!r}: channel {c} listed twice")
                chans.append(c)
            joints[k].channels = tuple(chans)
            joints[k].channel_start = n_channels
            n_channels += count
            i += 2 + count
        elif tok == "}":
            if not stack:
                raise BVHError(f"{source}: unbalanced '}}' in HIERARCHY")
            k = stack.pop()
            if not has_offset[k]:
                raise BVHError(f"{source}: joint {joints[k].name!r} has no OFFSET")
            i += 1
        else:
            raise BVHError(f"{source}: unexpected {tok[:40]!r} in HIERARCHY")
    if stack:
        raise BVHError(f"{source}: HIERARCHY ends inside joint {joints[stack[-1]].name!r} (missing '}}')")
    if not joints:
        raise BVHError(f"{source}: HIERARCHY has no joints")
    seen: set[str] = set()
    for jt in joints:
        if not jt.end_site:
            if jt.name in seen:
                raise BVHError(f"{source}: joint name {jt.name!r} appears twice")
            seen.add(jt.name)
    return joints


def _diagnose_rows(lines: list[str], n_ch: int, first_line: int, source: str) -> BVHError:
    """Slow path, only on a malformed MOTION block: find the first bad row and say what is wrong with it."""
    rows = [(k, ln.split()) for k, ln in enumerate(lines) if ln.strip()]
    for r, (k, vals) in enumerate(rows):
        for t in vals:
            if not _NUMBER.fullmatch(t):
                return BVHError(f"{source}: line {first_line + k}: non-numeric value {t[:40]!r} in MOTION row {r}")
        if len(vals) != n_ch:
            if r == len(rows) - 1 and len(vals) < n_ch:
                return BVHError(f"{source}: truncated file: the last MOTION row has {len(vals)} of {n_ch} values")
            return BVHError(f"{source}: line {first_line + k}: MOTION row {r} has {len(vals)} values, expected {n_ch}")
    return BVHError(f"{source}: MOTION data could not be read as numbers")


def _parse_motion_table(data: str, n_ch: int, first_line: int, source: str) -> np.ndarray:
    if _NONSPACE.search(data) is None:
        raise BVHError(f"{source}: MOTION section has no rows")
    lines = data.splitlines()
    try:  # one C call for the whole block; it also checks that every row has the same number of values
        motion = np.loadtxt(lines, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        raise _diagnose_rows(lines, n_ch, first_line, source) from None
    if motion.shape[1] != n_ch:
        raise _diagnose_rows(lines, n_ch, first_line, source)
    return motion


def parse_bvh(text_or_bytes: str | bytes, source: str = "<string>") -> BVHData:
    """Parse BVH text into its hierarchy and the raw (rows, channels) motion table.

    Checks: HIERARCHY and MOTION present, ``Frames`` an integer and ``Frame Time`` a positive finite number, every
    row complete and numeric, no NaN or infinite value, rows = Frames or Frames + 1 (fewer rows, or a short last
    row, is a truncated file; more rows are kept with a note).

    Args:
        text_or_bytes: the file's contents.
        source: the name used in error messages.

    Returns:
        :class:`BVHData`; its ``motion`` holds every row of the file (a rest row is dropped later by
        :func:`read_bvh`).

    Raises:
        BVHError: ``"<source>: <problem>"`` for every malformed input.
    """
    text = _decode(text_or_bytes, source)
    m = _MOTION.search(text)
    if m is None:
        if text.lstrip()[:9].upper() != "HIERARCHY":
            _parse_hierarchy(text[:200], source)  # raises "not a BVH file"
        raise BVHError(f"{source}: no MOTION section (truncated file?)")
    joints = _parse_hierarchy(text[: m.start()], source)
    n_ch = sum(len(j.channels) for j in joints)
    if n_ch == 0:
        raise BVHError(f"{source}: the skeleton has no channels, so there is no motion to read")
    rest = text[m.end() :]
    h = _MOTION_HEADER.match(rest)
    if h is None:
        raise BVHError(f"{source}: MOTION section lacks 'Frames:' and 'Frame Time:' lines")
    try:
        header_frames = int(h.group(1))
    except ValueError:
        raise BVHError(f"{source}: Frames: expected an integer, found {h.group(1)[:40]!r}") from None
    frame_time = _float(h.group(2), "Frame Time", source)
    if frame_time <= 0:
        raise BVHError(f"{source}: Frame Time is {h.group(2)[:40]}; it must be positive")
    if header_frames < 1:
        raise BVHError(f"{source}: Frames: {header_frames}: the file has no motion")
    data = rest[h.end() :]
    first_line = text.count("\n", 0, m.end() + h.end()) + 1
    motion = _parse_motion_table(data, n_ch, first_line, source)
    bad = ~np.isfinite(motion)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise BVHError(f"{source}: MOTION row {r}, channel {c}: value {motion[r, c]} (NaN or infinite)")
    rows = motion.shape[0]
    notes: list[str] = []
    if rows < header_frames:
        raise BVHError(f"{source}: truncated file: header says {header_frames} frames, MOTION has {rows} rows")
    if rows == header_frames + 1:
        notes.append(f"header says {header_frames} frames, the file has {rows} rows (exporter off by one)")
    elif rows > header_frames + 1:
        notes.append(f"header says {header_frames} frames, the file has {rows} rows; all rows read")
        log.warning("%s: header says %d frames, the file has %d rows; reading all rows", source, header_frames, rows)
    return BVHData(joints, motion, frame_time, header_frames, source, notes)


# ---------------------------------------------------------------------------------------------- forward kinematics
def _compose_axis_rotations(axes: str, deg: np.ndarray) -> np.ndarray:
    """(3, 3, T) = R_axes[0](deg[:, 0]) @ R_axes[1](deg[:, 1]) @ ..., elementwise over frames (frames last).

    Right-multiplying by a rotation about axis i mixes only the two other columns, so each channel costs a few
    (3, T) operations instead of a matrix product.
    """
    rad = np.radians(deg.T)  # (k, T)
    c, s = np.cos(rad), np.sin(rad)
    out = np.zeros((3, 3, deg.shape[0]))
    out[0, 0] = out[1, 1] = out[2, 2] = 1.0
    for q, axis in enumerate(axes):
        i = "XYZ".index(axis)
        j, k = (i + 1) % 3, (i + 2) % 3
        col_j, col_k = out[:, j].copy(), out[:, k].copy()
        out[:, j] = col_j * c[q] + col_k * s[q]
        out[:, k] = col_k * c[q] - col_j * s[q]
    return out


def _rotation_channels(joint: BVHJoint) -> tuple[str, list[int]]:
    cols = [(joint.channel_start + k, c[0]) for k, c in enumerate(joint.channels) if c in ROTATION_CHANNELS]
    return "".join(a for _, a in cols), [k for k, _ in cols]


def local_rotations(joint: BVHJoint, motion: np.ndarray) -> np.ndarray | None:
    """(T, 3, 3) local rotation of a joint from its rotation channels, applied in file order; None if it has none.

    Channels ``Zrotation Xrotation Yrotation`` give R = Rz @ Rx @ Ry (intrinsic, the BVH convention), angles in
    degrees; any angle, past +-180 deg included, is a valid input.
    """
    axes, cols = _rotation_channels(joint)
    if not cols:
        return None
    return np.moveaxis(_compose_axis_rotations(axes, motion[:, cols]), -1, 0)


def _local_translation(joint: BVHJoint, motion: np.ndarray) -> np.ndarray:
    """(3, T) or (3, 1): the OFFSET, with each position channel replacing its component."""
    pos = [(joint.channel_start + k, "XYZ".index(c[0])) for k, c in enumerate(joint.channels) if c in POSITION_CHANNELS]
    if not pos:
        return joint.offset[:, None]
    t = np.repeat(joint.offset[:, None], motion.shape[0], axis=1)
    for col, ax in pos:
        t[ax] = motion[:, col]
    return t


def local_translations(joint: BVHJoint, motion: np.ndarray) -> np.ndarray:
    """(T, 3) local translation: the OFFSET, with each position channel replacing its component."""
    return np.broadcast_to(_local_translation(joint, motion).T, (motion.shape[0], 3))


def _fk(data: BVHData, wanted: Sequence[int], motion: np.ndarray) -> tuple[dict, dict]:
    """World positions (3, T) and rotations (3, 3, T) (None = identity) of ``wanted`` and their ancestors."""
    need: set[int] = set()
    for j in wanted:
        while j >= 0 and j not in need:
            need.add(j)
            j = data.joints[j].parent
    T = motion.shape[0]
    pos: dict[int, np.ndarray] = {}
    rot: dict[int, np.ndarray | None] = {}
    for j in sorted(need):  # parents precede children in file order
        jt = data.joints[j]
        t = _local_translation(jt, motion)
        axes, cols = _rotation_channels(jt)
        r = _compose_axis_rotations(axes, motion[:, cols]) if cols and not jt.end_site else None
        if jt.parent < 0:
            pos[j] = np.broadcast_to(t, (3, T))
            rot[j] = r
            continue
        pr = rot[jt.parent]
        pos[j] = pos[jt.parent] + (t if pr is None else np.einsum("ikt,kt->it", pr, np.broadcast_to(t, (3, T))))
        if r is None or pr is None:
            rot[j] = pr if r is None else r
        else:
            rot[j] = np.einsum("ikt,kjt->ijt", pr, r)
    return pos, rot


def forward_kinematics(
    data: BVHData, joints: Sequence[int] | None = None, motion: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World positions and orientations of joints, vectorised over frames (one loop over joints).

    Position channels replace the joint's OFFSET components; rotations compose in channel order.

    Args:
        data: parsed file.
        joints: indices to return (End Sites allowed); None for all. Only their ancestors are computed.
        motion: (T, channels) rows to use; default ``data.motion``.

    Returns:
        positions (T, J, 3) in file units and rotations (T, J, 3, 3) world-from-joint (an End Site has its parent's).
    """
    motion = data.motion if motion is None else motion
    wanted = list(range(len(data.joints))) if joints is None else [int(j) for j in joints]
    pos, rot = _fk(data, wanted, motion)
    T = motion.shape[0]
    eye = np.eye(3)[:, :, None]
    positions = np.stack([pos[j] for j in wanted]).transpose(2, 0, 1)
    rotations = np.stack([np.broadcast_to(eye if rot[j] is None else rot[j], (3, 3, T)) for j in wanted])
    return np.ascontiguousarray(positions), np.ascontiguousarray(rotations.transpose(3, 0, 1, 2))


# --------------------------------------------------------------------------------------------------------- reading
def _chain_length(data: BVHData, tip: int, wrist: int) -> float:
    """Sum of rest bone lengths from the wrist down to ``tip`` (file units)."""
    total, j = 0.0, tip
    while j != wrist and j >= 0:
        total += float(np.linalg.norm(data.joints[j].offset))
        j = data.joints[j].parent
    return total


def _hand_keypoints(data: BVHData, hmap: skeletons.HandMap, motion: np.ndarray) -> tuple[np.ndarray, float]:
    """(T, 21, 3) keypoints in file units, and how far (file units) any of them moves in the wrist's own frame."""
    pos_d, rot_d = _fk(data, hmap.keypoints, motion)
    pos = np.stack([pos_d[j] for j in hmap.keypoints], axis=-1).transpose(1, 2, 0)  # (T, 21, 3)
    r_wrist = rot_d[hmap.wrist]  # (3, 3, T) world-from-wrist, None = identity
    rel = pos[:, 1:] - pos[:, :1]  # (T, 20, 3)
    local = rel if r_wrist is None else np.einsum("jit,tkj->tki", r_wrist, rel)  # arm and wrist motion removed
    moved = float(np.linalg.norm(local - local[:1], axis=-1).max())
    return pos, moved


def detect_units(hand_length: float) -> str | None:
    """The unit in which ``hand_length`` (file units, wrist -> middle tip) is a human hand, or None."""
    if not (hand_length > 0 and math.isfinite(hand_length)):
        return None
    best = min(UNITS, key=lambda u: abs(math.log(hand_length * UNITS[u] / _TYPICAL_HAND_LENGTH)))
    lo, hi = HAND_LENGTH_RANGE
    return best if lo <= hand_length * UNITS[best] <= hi else None


def _read_source(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise BVHError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BVHError(f"{path}: is a directory, not a BVH file") from None
    except OSError as exc:
        raise BVHError(f"{path}: cannot read: {exc.strerror or exc}") from None


def read_bvh(
    path: str | Path,
    *,
    hand: str | None = None,
    units: str | None = None,
    convention: str | None = None,
    allow_static: bool = False,
    skeleton_map: str | Path | skeletons.SkeletonMap | None = None,
) -> Recording:
    """Read a BVH hand recording into 21 MANO-order keypoints in metres, right-hand chirality.

    Args:
        path: the .bvh file.
        hand: "right" or "left"; None = the hand the file has (right if it has both).
        units: "m", "cm" or "mm"; None = detect from the hand's size (wrist -> middle tip bone lengths).
        convention: a name from :data:`vqace.data.skeletons.CONVENTIONS` or ``"anatomical"``; None = detect.
        allow_static: accept a file whose fingers do not move (otherwise refused).
        skeleton_map: a ``--skeleton-map`` JSON file (BVH joint name -> MANO keypoint name or index) or a parsed
            :class:`~vqace.data.skeletons.SkeletonMap`, for a skeleton that is not recognised; replaces detection.

    Returns:
        :class:`~vqace.data.recording.Recording` with keypoints (T, 21, 3) float64 in the BVH world frame, metres
        (a left hand is mirrored by negating world x), times (T,) = arange(T) * frame_time, and notes.

    Raises:
        BVHError: ``"<path>: <problem>"`` for every bad input.
    """
    path = Path(path)
    if hand not in (None, "right", "left"):
        raise BVHError(f"{path}: hand must be 'right' or 'left', not {hand!r}")
    if units is not None and units not in UNITS:
        raise BVHError(f"{path}: units must be one of {', '.join(UNITS)}, not {units!r}")
    if skeleton_map is not None and not isinstance(skeleton_map, skeletons.SkeletonMap):
        skeleton_map = skeletons.load_skeleton_map(skeleton_map)
    data = parse_bvh(_read_source(path), str(path))
    return recording_from_bvh(data, path, hand=hand, units=units, convention=convention, allow_static=allow_static,
                              skeleton_map=skeleton_map)


def recording_from_bvh(
    data: BVHData,
    path: str | Path,
    *,
    hand: str | None = None,
    units: str | None = None,
    convention: str | None = None,
    allow_static: bool = False,
    skeleton_map: skeletons.SkeletonMap | None = None,
) -> Recording:
    """The second half of :func:`read_bvh` on parsed data: skeleton mapping, rest row, units, FK, mirroring, static
    check. Arguments as for :func:`read_bvh`; ``path`` only names the source in messages and the Recording."""
    path = Path(path)
    where = str(path)
    notes = list(data.notes)
    hands = skeletons.find_hands(data.names, data.parents, convention=convention, where=where,
                                 skeleton_map=skeleton_map)
    side = hand if hand is not None else ("right" if "right" in hands else "left")
    only = next(iter(hands.values()))
    if side not in hands and len(hands) == 1 and not only.side_known:
        hands = {side: only}  # a skeleton that names no side is whichever hand the user says
    if side not in hands:
        raise BVHError(f"{where}: no {side} hand in the file (found: {', '.join(hands)} hand)")
    hmap = hands[side]
    both = " (the file has both hands)" if len(hands) == 2 else ""
    unsided = "" if hmap.side_known else " (the joint names give no side; --hand says which)"
    notes.append(f"skeleton {hmap.convention}, {side} hand{both}{unsided}")

    motion = data.motion
    if motion.shape[0] > 1 and not motion[0].any():
        motion = motion[1:]
        notes.append("dropped a leading all-zero rest row")

    wrist = hmap.wrist
    middle_tip = hmap.keypoints[12]
    length = _chain_length(data, middle_tip, wrist)
    detected = detect_units(length)
    if units is None:
        if detected is None:
            raise BVHError(
                f"{where}: cannot tell the units: wrist -> middle tip is {length:.4g} file units, which is no human "
                f"hand in m, cm or mm; pass units"
            )
        units = detected
        notes.append(f"units {units} (detected: hand length {length:.3g} {units})")
    else:
        metres = length * UNITS[units]
        notes.append(f"units {units} (given; hand length {metres:.3f} m)")
        if not HAND_LENGTH_RANGE[0] <= metres <= HAND_LENGTH_RANGE[1]:
            log.warning("%s: with units %s the hand is %.3f m long; check the units", where, units, metres)
    scale = UNITS[units]

    pos, moved = _hand_keypoints(data, hmap, motion)
    keypoints = pos * scale  # (T, 21, 3) metres
    if side == "left":
        keypoints[..., 0] *= -1.0
        notes.append("left hand mirrored into the right-hand frame (world x negated)")
    other = "left" if side == "right" else "right"
    other_hand = (other, lambda: _hand_keypoints(data, hands[other], motion)[0] * scale) if other in hands else None
    check_fingers_move(keypoints, where, allow_static=allow_static, notes=notes, error=BVHError, other_hand=other_hand)
    times = np.arange(keypoints.shape[0], dtype=np.float64) * data.frame_time
    log.debug("%s: %d frames; %s", where, len(times), "; ".join(notes))
    return Recording(source=path, times=times, keypoints=keypoints, hand=side, convention=hmap.convention, notes=notes)


# --------------------------------------------------------------------------------------------------------- writing
def bvh_text(
    data: BVHData,
    *,
    header_frames: int | None = None,
    final_newline: bool = True,
    precision: int = 6,
    frame_time_text: str | None = None,
) -> str:
    """Serialise a hierarchy + motion table as BVH text (for the synthetic generator and edge-case tests).

    Args:
        data: joints and (rows, channels) motion.
        header_frames: the ``Frames:`` value to write; default the number of rows (pass rows - 1 to imitate the
            off-by-one exporters).
        final_newline: end the file with a newline.
        precision: decimals of the motion values.
        frame_time_text: the ``Frame Time:`` text verbatim (default ``repr(frame_time)``).
    """
    children: list[list[int]] = [[] for _ in data.joints]
    roots = []
    for i, j in enumerate(data.joints):
        (children[j.parent] if j.parent >= 0 else roots).append(i)
    out = ["HIERARCHY"]
    order: list[int] = []  # writing order = channel order of the motion columns
    # Iterative depth-first walk: ("open", i, depth) writes a joint's head, ("close", i, depth) its brace.
    todo: list[tuple[str, int, int]] = [("open", r, 0) for r in reversed(roots)]
    while todo:
        what, i, depth = todo.pop()
        ind = "\t" * depth
        if what == "close":
            out.append(f"{ind}}}")
            continue
        j = data.joints[i]
        head = "End Site" if j.end_site else ("ROOT " if j.parent < 0 else "JOINT ") + j.name
        out.append(f"{ind}{head}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(f"{v:.6f}" for v in j.offset))
        if not j.end_site:
            out.append(f"{ind}\tCHANNELS {len(j.channels)}" + "".join(f" {c}" for c in j.channels))
            order.append(i)
        todo.append(("close", i, depth))
        todo.extend(("open", c, depth + 1) for c in reversed(children[i]))
    cols = np.concatenate(
        [np.arange(data.joints[i].channel_start, data.joints[i].channel_start + len(data.joints[i].channels))
         for i in order] or [np.zeros(0, dtype=int)]
    ).astype(int)  # fmt: skip
    motion = np.asarray(data.motion, dtype=np.float64)[:, cols]
    rows = motion.shape[0]
    out.append("MOTION")
    out.append(f"Frames: {rows if header_frames is None else header_frames}")
    out.append(f"Frame Time: {frame_time_text if frame_time_text is not None else repr(float(data.frame_time))}")
    fmt = " ".join([f"%.{precision}f"] * motion.shape[1])
    body = "\n".join(fmt % tuple(r) for r in motion)
    return "\n".join(out) + "\n" + body + ("\n" if final_newline else "")


def write_bvh(path: str | Path, data: BVHData, **kwargs) -> Path:
    """Write :func:`bvh_text` to ``path``; keyword arguments as there. Returns the path."""
    path = Path(path)
    path.write_text(bvh_text(data, **kwargs))
    return path
