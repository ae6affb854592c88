"""Plain keypoint arrays (``.npz``), the common output of vision hand trackers (MediaPipe, Vision Pro, Quest).

Schema (docs/data.md, "Keypoint arrays"):

| key | required | content |
|---|---|---|
| ``keypoints`` | yes | (T, 21, 3) numbers, MANO order (wrist; thumb CMC, MCP, IP, tip; fingers MCP, PIP, DIP, tip) |
| ``fps`` | one of the two | scalar frames per second (frame k at k / fps) |
| ``timestamps`` | one of the two | (T,) seconds, strictly increasing (any origin) |
| ``units`` | no | ``"m"`` (default), ``"cm"`` or ``"mm"`` |
| ``hand`` | no | ``"right"`` (default) or ``"left"`` (mirrored into the right-hand frame, x -> -x) |

Write one with ``numpy.savez(path, keypoints=kp, fps=30.0, units="m", hand="right")``. The
``observation.keypoints`` a dataset stores with ``--keypoints`` is such an array (metres, right-hand chirality, at the
dataset's fps), so it converts back to the same joints.
"""

from __future__ import annotations

import logging
import zipfile
from pathlib import Path

import numpy as np

from vqace.data.recording import NUM_KEYPOINTS, Recording, check_fingers_move
from vqace.errors import InputError

log = logging.getLogger(__name__)

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
HANDS = ("right", "left")
KNOWN_KEYS = ("keypoints", "fps", "timestamps", "units", "hand")


def _text(arr: np.ndarray, key: str, path: Path) -> str:
    if arr.shape != () or arr.dtype.kind not in "US":
        raise InputError(f"{path}: '{key}' must be a string, got an array of dtype {arr.dtype} and shape {arr.shape}")
    value = arr.item()
    return (value.decode() if isinstance(value, bytes) else str(value)).strip().lower()


def _numbers(arr: np.ndarray, key: str, path: Path) -> np.ndarray:
    if arr.dtype.kind not in "iuf":
        raise InputError(f"{path}: '{key}' must hold numbers, got dtype {arr.dtype}")
    out = arr.astype(np.float64)
    if not np.isfinite(out).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(out))[0])
        raise InputError(f"{path}: '{key}' has a NaN or infinite value (first at index {idx})")
    return out


def read_keypoint_npz(
    path: str | Path,
    *,
    hand: str | None = None,
    units: str | None = None,
    allow_static: bool = False,
) -> Recording:
    """Read an ``.npz`` of MANO-order keypoints (module docstring) into a :class:`Recording`.

    Args:
        path: the ``.npz`` file.
        hand: "right" or "left" when the file has no ``hand`` entry (left is mirrored); None = the file's, else
            right. A value that contradicts the file's ``hand`` is an error.
        units: overrides the file's ``units`` ("m", "cm", "mm").
        allow_static: accept keypoints whose fingers do not move (otherwise refused, as for the other readers).

    Returns:
        :class:`~vqace.data.recording.Recording` with keypoints (T, 21, 3) float64 in metres, right-hand chirality;
        times (T,) seconds from 0.

    Raises:
        InputError: one line naming the file and the key that is wrong.
    """
    path = Path(path)
    if hand not in (None, *HANDS):
        raise InputError(f"--hand: expected right or left, got {hand!r}")
    if units is not None and units not in UNITS:
        raise InputError(f"--units: expected one of {', '.join(UNITS)}, got {units!r}")
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if magic == b"\x93NUMPY":
        raise InputError(f"{path}: a single .npy array, not an .npz archive with a 'keypoints' entry")
    if magic[:4] not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise InputError(f"{path}: not a NumPy .npz archive (no zip header; write it with numpy.savez)")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files if k in KNOWN_KEYS}
            others = [k for k in npz.files if k not in KNOWN_KEYS]
    except (zipfile.BadZipFile, EOFError, OSError) as exc:
        raise InputError(f"{path}: not a NumPy .npz archive ({type(exc).__name__}: {exc})") from None
    except ValueError as exc:  # pickled object arrays, an unreadable member
        raise InputError(f"{path}: cannot read the .npz ({exc})") from None
    notes = [f"keypoint arrays (.npz){'; ignored entries ' + ', '.join(others) if others else ''}"]

    if "keypoints" not in data:
        raise InputError(f"{path}: no 'keypoints' entry (expected (T, 21, 3) MANO-order keypoints; found "
                         f"{', '.join(sorted(data) + others) or 'nothing'})")
    kp = _numbers(data["keypoints"], "keypoints", path)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
        raise InputError(f"{path}: 'keypoints' has shape {kp.shape}, expected (T, {NUM_KEYPOINTS}, 3) "
                         "(MANO order, x y z per keypoint)")
    T = kp.shape[0]
    if T < 2:
        raise InputError(f"{path}: 'keypoints' has {T} frame(s); need at least 2")

    if ("fps" in data) == ("timestamps" in data):
        both = "both 'fps' and 'timestamps'" if "fps" in data else "neither 'fps' nor 'timestamps'"
        raise InputError(f"{path}: {both}; give exactly one (fps: a scalar, timestamps: (T,) seconds)")
    if "fps" in data:
        fps = _numbers(data["fps"], "fps", path)
        if fps.shape != () or not fps > 0:
            raise InputError(f"{path}: 'fps' must be one positive number, got {data['fps'].tolist()!r}"[:200])
        times = np.arange(T, dtype=np.float64) / float(fps)
    else:
        stamps = _numbers(data["timestamps"], "timestamps", path)
        if stamps.shape != (T,):
            raise InputError(f"{path}: 'timestamps' has shape {stamps.shape}, expected ({T},) (one per frame)")
        steps = np.diff(stamps)
        if not (steps > 0).all():
            k = int(np.argmax(~(steps > 0)))
            raise InputError(f"{path}: 'timestamps' must increase strictly (seconds); frame {k + 1} is at "
                             f"{stamps[k + 1]:.6g}, after {stamps[k]:.6g}")
        times = stamps - stamps[0]

    file_units = _text(data["units"], "units", path) if "units" in data else None
    if file_units is not None and file_units not in UNITS:
        raise InputError(f"{path}: 'units' is {file_units!r}; expected one of {', '.join(UNITS)}")
    used = units or file_units or "m"
    if units is not None and file_units is not None and units != file_units:
        notes.append(f"units {units} (given; the file says {file_units})")
    else:
        notes.append(f"units {used}" + ("" if file_units else " (the default)"))
    kp *= UNITS[used]

    file_hand = _text(data["hand"], "hand", path) if "hand" in data else None
    if file_hand is not None and file_hand not in HANDS:
        raise InputError(f"{path}: 'hand' is {file_hand!r}; expected right or left")
    if hand is not None and file_hand is not None and hand != file_hand:
        raise InputError(f"{path}: holds a {file_hand} hand ('hand' entry); --hand {hand} asks for the other")
    side = file_hand or hand or "right"
    if side == "left":
        kp[..., 0] *= -1.0
        notes.append("left hand mirrored into the right-hand frame (x negated)")
    check_fingers_move(kp, str(path), allow_static=allow_static, notes=notes)
    log.info("%s: %d frames over %.2f s", path, T, times[-1])
    return Recording(source=path, times=times, keypoints=kp, hand=side, convention="keypoints_npz", notes=notes)
