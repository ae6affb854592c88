"""Resampling keypoints to the output rate: frame count formula, exact on linear motion, argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vqace.data.resample import num_resampled_frames, resample, resampled_times


@pytest.mark.parametrize(
    ("rows", "frame_time", "fps", "expected"),
    [(191, 0.025, 50, 238), (345, 0.027, 50, 465), (1800, 1 / 60, 50, 1500), (2, 0.01, 50, 1), (5, 0.02, 50, 5)],
)
def test_frame_count(rows, frame_time, fps, expected):
    times = np.arange(rows) * frame_time
    out = resample(np.zeros((rows, 21, 3)), times, fps)
    assert out.shape == (expected, 21, 3)
    assert expected == math.floor((rows - 1) * frame_time * fps + 1e-9) + 1


@settings(max_examples=200, deadline=None)
@given(
    rows=st.integers(1, 400),
    frame_time=st.floats(0.001, 0.2),
    fps=st.sampled_from([10.0, 25.0, 30.0, 50.0, 60.0, 100.0, 120.0]),
)
def test_frame_count_formula_property(rows, frame_time, fps):
    times = np.arange(rows) * frame_time
    k = resampled_times(times, fps).shape[0]
    assert k == num_resampled_frames((rows - 1) * frame_time, fps)
    span = (rows - 1) * frame_time
    assert (k - 1) / fps <= span + 1e-9 and k / fps > span - 1e-9  # the last output lies inside the input


def test_linear_motion_is_reproduced_exactly_on_nonuniform_times():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.005, 0.05, 200))
    a, b = rng.normal(size=(21, 3)), rng.normal(size=(21, 3))
    values = a + b * times[:, None, None]
    out = resample(values, times, 50.0)
    tq = times[0] + np.arange(out.shape[0]) / 50.0
    np.testing.assert_allclose(out, a + b * tq[:, None, None], atol=1e-12)


def test_interpolates_between_neighbours_only():
    times = np.array([0.0, 0.1, 0.2])
    values = np.array([0.0, 10.0, -10.0])
    np.testing.assert_allclose(resample(values, times, 20.0), [0.0, 5.0, 10.0, 0.0, -10.0], atol=1e-12)


def test_single_frame_and_offset_start():
    np.testing.assert_array_equal(resample(np.ones((1, 3)), np.array([2.0]), 50.0), np.ones((1, 3)))
    out = resample(np.arange(4.0), np.array([1.0, 1.5, 2.0, 2.5]), 4.0)
    np.testing.assert_allclose(out, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])


@pytest.mark.parametrize(
    ("values", "times", "fps", "arg"),
    [
        (np.zeros((3, 2)), np.array([0.0, 0.1]), 50.0, "values"),
        (np.zeros((2, 2)), np.array([0.0, 0.0]), 50.0, "times"),
        (np.zeros((2, 2)), np.array([0.0, np.nan]), 50.0, "times"),
        (np.zeros((2, 2)), np.zeros((2, 1)), 50.0, "times"),
        (np.zeros((2, 2)), np.array([0.0, 0.1]), 0.0, "fps"),
        (np.zeros((2, 2)), np.array([0.0, 0.1]), float("inf"), "fps"),
    ],
)
def test_bad_arguments_name_the_argument(values, times, fps, arg):
    with pytest.raises(ValueError, match=f"^{arg}:"):
        resample(values, times, fps)


def test_real_recording_frame_count(glove_dir):
    from vqace.data.bvh import read_bvh

    rec = read_bvh(glove_dir / "leapmotion_jaanga" / "clenching.bvh")  # 190 frames at 0.025 s after its rest row
    out = resample(rec.keypoints, rec.times, 50.0)
    assert out.shape == (237, 21, 3)
    np.testing.assert_allclose(out[0], rec.keypoints[0])
    # the last output frame, 236 / 50 = 4.72 s, lies 4/5 of the way from row 188 (4.700 s) to row 189 (4.725 s)
    np.testing.assert_allclose(out[-1], 0.2 * rec.keypoints[188] + 0.8 * rec.keypoints[189], atol=1e-12)


def test_distinct_samples_skips_repeats_but_keeps_real_holds():
    from vqace.data.resample import distinct_samples

    times = np.arange(14) * 0.01
    # updates every 3 samples (repeats), then a hold of 0.07 s (samples 6..13 equal), more than twice the 0.03 s
    # between updates: a real hold, whose last sample is kept
    values = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2, 2, 2, 2], dtype=float)[:, None]
    keep, repeats = distinct_samples(values, times)
    assert repeats == 11
    np.testing.assert_array_equal(keep, [0, 3, 6, 13])
    values[9:] = 3.0  # short runs only: nothing held, the last sample kept
    keep, repeats = distinct_samples(values, times)
    np.testing.assert_array_equal(keep, [0, 3, 6, 9, 13])
    assert repeats == 10
    keep, repeats = distinct_samples(np.arange(5.0), np.arange(5.0))
    assert repeats == 0 and keep.tolist() == [0, 1, 2, 3, 4]


def test_resample_keypoints_exact_at_source_times_and_rigid_between():
    from scipy.spatial.transform import Rotation

    from vqace.data.resample import resample_keypoints

    rng = np.random.default_rng(1)
    hand = rng.normal(scale=0.05, size=(21, 3))
    times = np.arange(6) * 0.1  # 10 Hz -> 50 fps: 4 new frames between source frames
    rot = Rotation.from_rotvec(np.outer(np.deg2rad([0, 40, 100, 130, 135, 200]), [0.3, 0.9, 0.3])).as_matrix()
    kp = np.einsum("tij,kj->tki", rot, hand) + times[:, None, None] * np.array([0.2, 0.0, -0.1])
    out = resample_keypoints(kp, times, 50.0)
    assert out.shape == (26, 21, 3)
    np.testing.assert_allclose(out[::5], kp, atol=1e-12)  # the source frames come back
    dist = np.linalg.norm(out[:, :, None] - out[:, None], axis=-1)  # (T', 21, 21) pairwise distances
    np.testing.assert_allclose(dist, dist[:1].repeat(26, 0), atol=1e-12)  # rigid in between
    lin = resample(kp, times, 50.0)  # world-frame interpolation cuts the chord: the hand shrinks
    assert np.abs(np.linalg.norm(lin[:, :, None] - lin[:, None], axis=-1) - dist).max() > 0.01
