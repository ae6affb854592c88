"""Leap Motion JSON recordings (leapjs-playback): ``.json`` and lz-string-compressed ``.json.lz`` -> 21 keypoints.

leapjs-playback (github.com/leapmotion/leapjs-playback) records the controller's frames as one JSON document,
``{"metadata": {"formatVersion": ..., ...}, "frames": [...]}``, optionally compressed with lz-string's
``compressToBase64`` (the ``.lz`` files; decompressed with the ``lzstring`` package).

- Format versions 0.1 and 1: every frame is an object (``timestamp``, ``hands``, ``pointables``, ...).
- Format version 2: ``frames[0]`` is the packing structure, a nested list of key names (``{"hands": [[keys]]}`` a
  list of objects, ``{"interactionBox": [keys]}`` one object) and each later frame a list of values in that shape.

Per frame, a hand has ``id``, ``type`` ("right"/"left"), ``palmPosition``, ``direction``, ``palmNormal`` and, in
newer files, ``wrist``; its five pointables (``handId``) carry ``type`` 0 thumb ... 4 pinky (older v2 files omit it;
then the finger is ``id - 10 * handId``, Leap's id scheme) and ``mcpPosition``, ``pipPosition``, ``dipPosition``,
``tipPosition`` (``btipPosition``, the end of the distal bone, where present). Millimetres, Leap's frame: x right,
y up, z toward the user (right-handed, y up, like a BVH world).

Mapping to MANO order (wrist; thumb CMC, MCP, IP, tip; four fingers MCP, PIP, DIP, tip): the four long fingers map
joint for joint. Leap models the thumb with a zero-length metacarpal (its ``carpPosition`` equals its
``mcpPosition``) so that it has the same four bones as a finger; Leap's thumb "proximal" bone is the anatomical
metacarpal. So the thumb's ``mcpPosition`` is the CMC joint, ``pipPosition`` the MCP, ``dipPosition`` the IP joint
and the tip the tip: again field for field.

The wrist is the hand's ``wrist`` where the file has it. Older files do not; then it is placed where Leap's own hand
model puts it: a fixed point of the palm frame (lateral toward the thumb, palm normal, direction) scaled by the hand's
breadth at the index and pinky MCPs. That point was read off ``finger-tap-54fps.json.lz``, which has Leap's wrist:
there the offset is constant to 1e-3 of the breadth over every frame, and the metacarpal bases of
``pinch-57fps.json.lz`` (a file without a wrist) sit at the same palm-frame point as in finger-tap.

Time stamps are the frames' ``timestamp`` (microseconds, irregular). Frames where the chosen hand is not tracked
(or lacks one of its five fingers) are left out; when it is lost for longer than :data:`MAX_GAP_S`, only the longest
stretch without such a gap is kept (noted), so that resampling never invents a second of motion.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from vqace.data.recording import NUM_KEYPOINTS, Recording, check_fingers_move
from vqace.errors import InputError

log = logging.getLogger(__name__)

#: Leap reports millimetres.
MM = 1e-3
#: The chosen hand may be untracked for at most this long (s) inside the kept stretch.
MAX_GAP_S = 0.25
#: Leap's wrist in the palm frame (toward the thumb, palm normal, direction), in units of the hand's breadth
#: |index MCP - pinky MCP| (measured on finger-tap-54fps.json.lz, which carries Leap's own wrist; module docstring).
WRIST_IN_PALM_FRAME = np.array([-0.117, -0.067, -0.832])
_FINGER_FIELDS = ("mcpPosition", "pipPosition", "dipPosition")
SUFFIXES = (".json", ".json.lz")


def is_leap_json(path: str | Path) -> bool:
    """True for a ``.json`` or ``.json.lz`` name (case-insensitive)."""
    name = Path(path).name.lower()
    return name.endswith(".json") or name.endswith(".json.lz")


def _lz_decompress_base64(text: str) -> str | None:
    """lz-string's ``decompressFromBase64``, with the base64 alphabet looked up in a table made once.

    ``LZString.decompressFromBase64`` (lzstring 1.0.4) rebuilds its reverse alphabet for every input character,
    4.6x slower than its own decoder fed from a table (a 1.8 MB recording: 25 s). Same decoder, same output.
    """
    import lzstring

    decoder = getattr(lzstring, "_decompress", None)
    alphabet = getattr(lzstring, "keyStrBase64", None)
    if decoder is None or alphabet is None:  # another lzstring release: its public API
        return lzstring.LZString().decompressFromBase64(text)
    table = {c: i for i, c in enumerate(alphabet)}
    values = [table[c] for c in text]  # KeyError: not base64
    return decoder(len(values), 32, values.__getitem__)


def _decompress(path: Path, text: str) -> str:
    try:
        out = _lz_decompress_base64("".join(text.split()))
    except Exception:  # noqa: BLE001 - lzstring raises assorted errors on input that is not its base64
        out = None
    if not out:
        raise InputError(f"{path}: not lz-string data (expected a JSON document compressed with lz-string's "
                         "compressToBase64, as leapjs-playback writes)")
    return out


def load_leap_document(path: str | Path) -> dict[str, Any]:
    """The recording's JSON document (decompressed when it is lz-string base64), unchanged.

    Raises:
        InputError: unreadable, not lz-string data, not JSON, or no ``frames`` list.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a Leap Motion JSON recording (not UTF-8 text)") from None
    if not text.lstrip().startswith(("{", "[")):  # lz-string base64, whatever the suffix says
        text = _decompress(path, text)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise InputError(f"{path}: not a Leap Motion recording (no 'frames' list; expected leapjs-playback's "
                         "{\"metadata\": ..., \"frames\": [...]})")
    return doc


def format_version(doc: dict[str, Any]) -> float:
    """The document's ``formatVersion`` (in ``metadata`` or at the top level); 1 when absent."""
    meta = doc.get("metadata") if isinstance(doc.get("metadata"), dict) else doc
    try:
        return float(meta.get("formatVersion", 1))
    except (TypeError, ValueError):
        return float("nan")


def unpack_frame(structure: list, values: list) -> dict[str, Any]:
    """One packed (format 2) frame as an object, following the packing structure ``frames[0]``.

    ``"key"`` takes the value as it is; ``{"name": [keys]}`` unpacks the value as one object, ``{"name": [[keys]]}``
    as a list of objects.
    """
    if not isinstance(values, list) or len(values) != len(structure):
        raise ValueError(f"expected a list of {len(structure)} values, got "
                         f"{len(values) if isinstance(values, list) else type(values).__name__}")
    out: dict[str, Any] = {}
    for key, value in zip(structure, values):
        if isinstance(key, str):
            out[key] = value
            continue
        if not (isinstance(key, dict) and len(key) == 1):
            raise ValueError(f"bad packing structure entry {str(key)[:60]}")
        ((name, sub),) = key.items()
        if isinstance(sub, list) and len(sub) == 1 and isinstance(sub[0], list):
            if not isinstance(value, list):
                raise ValueError(f"'{name}': expected a list")
            out[name] = [unpack_frame(sub[0], v) for v in value]
        else:
            out[name] = unpack_frame(sub, value)
    return out


def leap_frames(doc: dict[str, Any], path: Path) -> list[dict[str, Any]]:
    """The frames as objects, whatever the format version (1 or 0.1: as stored; 2: unpacked)."""
    frames = doc["frames"]
    version = format_version(doc)
    if not (0 < version < 3):
        raise InputError(f"{path}: unsupported formatVersion {version:g} (this reader knows 0.1, 1 and 2)")
    if version >= 2:
        if not frames or not isinstance(frames[0], list):
            raise InputError(f"{path}: format version {version:g} needs the packing structure as frame 0")
        structure = frames[0]
        out = []
        for k, values in enumerate(frames[1:]):
            try:
                out.append(unpack_frame(structure, values))
            except ValueError as exc:
                raise InputError(f"{path}: frame {k}: does not match the packing structure ({exc})") from None
        return out
    bad = next((k for k, f in enumerate(frames) if not isinstance(f, dict)), None)
    if bad is not None:
        raise InputError(f"{path}: frame {bad} is not an object (format version {version:g})")
    return frames


def _vec(obj: dict, key: str) -> np.ndarray:
    v = np.asarray(obj[key], dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{key}: expected 3 numbers, got shape {v.shape}")
    return v


def _finger_type(p: dict) -> int:
    t = p.get("type")
    if t is None:  # older format-2 files: Leap numbers a hand's fingers handId * 10 + type
        t = int(p["id"]) - 10 * int(p["handId"])
    return int(t)


def _estimate_wrist(hand: dict, mcp_index: np.ndarray, mcp_pinky: np.ndarray) -> np.ndarray:
    """Leap's wrist from the palm frame, for files without a ``wrist`` (module docstring)."""
    d = _vec(hand, "direction")
    n = _vec(hand, "palmNormal")
    lateral = np.cross(d, n)  # toward the thumb of a right hand
    if hand.get("type") == "left":
        lateral = -lateral
    breadth = float(np.linalg.norm(mcp_index - mcp_pinky))
    return _vec(hand, "palmPosition") + breadth * (WRIST_IN_PALM_FRAME @ np.stack([lateral, n, d]))


def hand_keypoints(frame: dict, side: str) -> tuple[np.ndarray, bool] | None:
    """(21, 3) keypoints (mm, Leap frame) of the ``side`` hand in one frame, and whether the wrist was estimated.

    None when that hand is not tracked or lacks one of its fingers. Two hands of one side: the more confident one.
    """
    hands = [h for h in frame.get("hands") or [] if isinstance(h, dict) and h.get("type") == side]
    if not hands:
        return None
    hand = max(hands, key=lambda h: float(h.get("confidence", 0.0) or 0.0))
    fingers: dict[int, dict] = {}
    for p in frame.get("pointables") or []:
        if isinstance(p, dict) and p.get("handId") == hand.get("id") and not p.get("tool", False):
            fingers.setdefault(_finger_type(p), p)
    if any(k not in fingers for k in range(5)):
        return None
    kp = np.empty((NUM_KEYPOINTS, 3))
    for k in range(5):
        p = fingers[k]
        tip = "btipPosition" if p.get("btipPosition") is not None else "tipPosition"
        kp[1 + 4 * k : 5 + 4 * k] = [_vec(p, f) for f in (*_FINGER_FIELDS, tip)]
    estimated = hand.get("wrist") is None
    kp[0] = _estimate_wrist(hand, kp[5], kp[17]) if estimated else _vec(hand, "wrist")
    return kp, estimated


def _longest_stretch(times: np.ndarray, max_gap: float) -> tuple[int, int]:
    """[start, stop) of the longest run of ``times`` with no step above ``max_gap``."""
    breaks = np.flatnonzero(np.diff(times) > max_gap) + 1
    edges = np.concatenate([[0], breaks, [times.size]])
    k = int(np.argmax(times[edges[1:] - 1] - times[edges[:-1]]))
    return int(edges[k]), int(edges[k + 1])


def read_leap_json(path: str | Path, *, hand: str | None = None, allow_static: bool = False) -> Recording:
    """Read a leapjs-playback recording into 21 MANO-order keypoints in metres, right-hand chirality.

    Args:
        path: the ``.json`` or ``.json.lz`` file.
        hand: "right" or "left"; None = the hand the file has (right if it has both).
        allow_static: accept a recording whose fingers do not move (otherwise refused, as for the other readers).

    Returns:
        :class:`~vqace.data.recording.Recording` with keypoints (T, 21, 3) in Leap's frame (x right, y up, z toward
        the user), metres, a left hand mirrored (x negated); times (T,) seconds from the first kept frame.

    Raises:
        InputError: one line naming the file and the problem.
    """
    path = Path(path)
    if hand not in (None, "right", "left"):
        raise InputError(f"--hand: expected right or left, got {hand!r}")
    doc = load_leap_document(path)
    frames = leap_frames(doc, path)
    if not frames:
        raise InputError(f"{path}: the recording has no frames")
    present = {s for f in frames for h in f.get("hands") or [] if isinstance(h, dict)
               for s in [h.get("type")] if s in ("right", "left")}  # fmt: skip
    if not present:
        raise InputError(f"{path}: no tracked hand in any of its {len(frames)} frames")
    side = hand if hand is not None else ("right" if "right" in present else "left")
    if side not in present:
        raise InputError(f"{path}: no {side} hand in the recording (found: {', '.join(sorted(present))} hand)")
    notes = [f"Leap Motion JSON (format {format_version(doc):g}), {side} hand"
             + (f" (the file has both hands; --hand {'left' if side == 'right' else 'right'} reads the other)"
                if len(present) == 2 else "")]
    stamps, points, n_estimated = [], [], 0
    for k, frame in enumerate(frames):
        try:
            got = hand_keypoints(frame, side)
            if got is None:
                continue
            ts = float(frame["timestamp"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: frame {k}: malformed ({type(exc).__name__}: {exc})") from None
        if not (np.isfinite(ts) and np.isfinite(got[0]).all()):
            raise InputError(f"{path}: frame {k}: NaN or infinite value")
        stamps.append(ts)
        points.append(got[0])
        n_estimated += got[1]
    if len(points) < len(frames):
        notes.append(f"{len(frames) - len(points)} of {len(frames)} frames without a tracked {side} hand left out")
    if len(points) < 2:
        raise InputError(f"{path}: the {side} hand is tracked in {len(points)} frame(s); need at least 2")
    ts_us = np.asarray(stamps)
    order = np.argsort(ts_us, kind="stable")
    ts_us, kp = ts_us[order], np.stack(points)[order]
    keep = np.concatenate([[True], np.diff(ts_us) > 0])
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} frames with a repeated timestamp")
        ts_us, kp = ts_us[keep], kp[keep]
    times = (ts_us - ts_us[0]) * 1e-6
    start, stop = _longest_stretch(times, MAX_GAP_S)
    if (start, stop) != (0, times.size):
        gaps = np.diff(times)
        notes.append(f"the {side} hand is lost for up to {gaps.max():.2f} s; kept the longest stretch without a gap "
                     f"over {MAX_GAP_S} s: {times[stop - 1] - times[start]:.1f} of {times[-1]:.1f} s "
                     f"({stop - start} of {times.size} frames)")
        times, kp = times[start:stop] - times[start], kp[start:stop]
        if times.size < 2:
            raise InputError(f"{path}: no stretch of 2 frames tracks the {side} hand without a gap over {MAX_GAP_S} s")
    if n_estimated:
        notes.append("wrist placed by Leap's hand model (the file has no wrist positions)")
    notes.append(f"units mm (Leap), {times.size} frames over {times[-1]:.2f} s, mean rate "
                 f"{(times.size - 1) / times[-1]:.0f} Hz (irregular time stamps)")
    kp = kp * MM
    if side == "left":
        kp[..., 0] *= -1.0
        notes.append("left hand mirrored into the right-hand frame (x negated)")
    check_fingers_move(kp, str(path), allow_static=allow_static, notes=notes)
    log.info("%s: %d frames over %.2f s (%s hand)", path, times.size, times[-1], side)
    return Recording(source=path, times=times, keypoints=kp, hand=side, convention="leap_json", notes=notes)
