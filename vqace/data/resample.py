"""Resampling recordings to the output rate.

* :func:`resample`: linear interpolation of positions or joint values (never of Euler angles).
* :func:`resample_keypoints`: hand keypoints interpolated in the wrist's frame, the wrist's rotation by slerp, so a
  fast wrist turn between two source frames does not deform the hand.
* :func:`distinct_samples`: which samples to interpolate through when a source repeats samples (a ROS bag at 200 Hz
  whose keypoints change at 26 Hz): interpolating through the repeats gives a staircase.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vqace.data.recording import hand_frames

# Frame counts like (rows - 1) * frame_time * fps land a hair below an integer in floating point.
_EPS = 1e-9


def num_resampled_frames(duration: float, fps: float) -> int:
    """Output frames for a recording spanning ``duration`` seconds: floor(duration * fps) + 1."""
    return int(math.floor(duration * fps + _EPS)) + 1


def resampled_times(times: np.ndarray, fps: float) -> np.ndarray:
    """(K,) output times ``times[0] + k / fps`` for k = 0 .. floor((times[-1] - times[0]) * fps)."""
    times = np.asarray(times, dtype=np.float64)
    _check_times(times, fps)
    k = num_resampled_frames(float(times[-1] - times[0]), fps)
    return times[0] + np.arange(k, dtype=np.float64) / fps


def _check_times(times: np.ndarray, fps: float) -> None:
    if times.ndim != 1 or times.shape[0] < 1:
        raise ValueError(f"times: expected shape (T,) with T >= 1, got {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("times: must be finite")
    if times.shape[0] > 1 and not np.all(np.diff(times) > 0):
        raise ValueError("times: must be strictly increasing")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be positive and finite, got {fps}")


def resample(values: np.ndarray, times: np.ndarray, fps: float) -> np.ndarray:
    """Linearly interpolate ``values`` sampled at ``times`` onto a uniform ``fps`` grid starting at ``times[0]``.

    Args:
        values: (T, ...) samples, e.g. (T, 21, 3) keypoint positions. Positions only: interpolating Euler angles
            across a wrap-around would be wrong.
        times: (T,) strictly increasing seconds (need not be uniform).
        fps: output rate (Hz).

    Returns:
        (K, ...) float64 with K = floor((times[-1] - times[0]) * fps) + 1; for a uniformly sampled input of
        ``rows`` rows that is floor((rows - 1) * frame_time * fps) + 1. Frame k is at ``times[0] + k / fps``.

    Raises:
        ValueError: naming the argument (shapes, non-increasing or non-finite times, bad fps).
    """
    values = np.asarray(values, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    _check_times(times, fps)
    if values.ndim < 1 or values.shape[0] != times.shape[0]:
        raise ValueError(f"values: expected shape ({times.shape[0]}, ...) to match times, got {values.shape}")
    tq = resampled_times(times, fps)
    if times.shape[0] == 1:
        return values[:1].copy()
    i = np.clip(np.searchsorted(times, tq, side="right") - 1, 0, times.shape[0] - 2)  # (K,) left neighbours
    w = np.clip((tq - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (values.ndim - 1))
    return values[i] * (1.0 - w) + values[i + 1] * w


def resample_keypoints(keypoints: np.ndarray, times: np.ndarray, fps: float) -> np.ndarray:
    """Resample hand keypoints onto the uniform ``fps`` grid of :func:`resample`, interpolating in the wrist frame.

    Each source frame's keypoints are expressed relative to the wrist in that frame's hand frame
    (:func:`vqace.data.recording.hand_frames`: wrist -> middle MCP, pinky MCP -> index MCP); those local positions
    are interpolated linearly, the wrist position linearly and the hand frame's rotation by slerp
    (``scipy.spatial.transform.Slerp``), and the hand is put back together. A rigid hand that turns fast between
    two source frames stays rigid (world-frame interpolation would cut the chord and shrink or bend it); the
    retargeter only reads hand-frame vectors, which are now interpolated directly. At the source times the result
    equals the input. If some frame's hand frame is degenerate (wrist and MCPs collinear), the whole recording is
    interpolated in the world frame instead.

    Args:
        keypoints: (T, 21, 3) MANO-order keypoints.
        times: (T,) strictly increasing seconds.
        fps: output rate (Hz).

    Returns:
        (K, 21, 3) float64, K as for :func:`resample`.

    Raises:
        ValueError: naming the argument (shapes, times, fps).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise ValueError(f"keypoints: expected shape (T, 21, 3), got {kp.shape}")
    _check_times(times, fps)
    rot = hand_frames(kp)  # (T, 3, 3) world-from-hand
    if kp.shape[0] < 2 or not np.isfinite(rot).all():
        return resample(kp, times, fps)
    wrist = kp[:, :1]
    local = np.einsum("tji,tkj->tki", rot, kp - wrist)  # (T, 21, 3) hand frame
    tq = np.clip(resampled_times(times, fps), times[0], times[-1])
    rot_q = Slerp(times, Rotation.from_matrix(rot))(tq).as_matrix()  # (K, 3, 3)
    return resample(wrist, times, fps) + np.einsum("tij,tkj->tki", rot_q, resample(local, times, fps))


def distinct_samples(values: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices of the samples to interpolate through when consecutive samples repeat exactly.

    A repeated sample (bit-identical to the one before it) carries no new measurement: the source published faster
    than its tracker updated. Each run of repeats is represented by its first sample (when the value was measured),
    so interpolation runs straight between updates instead of holding and jumping. A run that lasts more than
    twice the median time between updates is a real hold and keeps its last sample too (the value holds, then
    moves). The last sample is always kept, so the span, and the frame count, do not change.

    Args:
        values: (T, ...) samples (keypoints or joint values).
        times: (T,) strictly increasing seconds.

    Returns:
        (K,) increasing indices into the samples, and the number of samples that repeat the previous one.
    """
    values = np.asarray(values)
    T = values.shape[0]
    if T < 3:
        return np.arange(T), 0
    flat = values.reshape(T, -1)
    same = np.concatenate([[False], np.all(flat[1:] == flat[:-1], axis=1)])  # (T,) repeats the previous sample
    repeats = int(same.sum())
    if repeats == 0:
        return np.arange(T), 0
    first = np.flatnonzero(~same)  # (D,) the updates
    typical = float(np.median(np.diff(times[first]))) if first.size > 1 else float("inf")
    last = np.append(first[1:] - 1, T - 1)  # the last sample of each run: the one before the next update
    hold = times[last] - times[first] > 2.0 * typical
    keep = np.union1d(np.concatenate([first, last[hold]]), [T - 1])
    return keep, repeats
