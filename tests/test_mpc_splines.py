"""Spline helpers of the planners against scipy, and the planner configs' validation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline, interp1d

from vqace.errors import InputError
from vqace.policies.mpc import LatentSamplingConfig, PredictiveSamplingConfig
from vqace.policies.mpc.splines import interpolate, interpolation_matrix, knot_times, shift_matrix


@pytest.fixture()
def spline():
    rng = np.random.default_rng(0)
    times = knot_times(1.0, 6)
    knots = rng.normal(size=(3, 6, 4))  # (K, P, D)
    query = np.linspace(0.0, 1.0, 37)
    return times, knots, query


def test_knot_times_span_horizon():
    np.testing.assert_allclose(knot_times(1.0, 5), [0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(knot_times(1.0, 1, start=0.3), [0.3])


def test_zero_order_matches_scipy_previous(spline):
    times, knots, query = spline
    ref = interp1d(times, knots, kind="previous", axis=1)(query)
    np.testing.assert_allclose(interpolate(times, knots, query, "zero"), ref, atol=1e-12)


def test_linear_matches_scipy(spline):
    times, knots, query = spline
    ref = interp1d(times, knots, kind="linear", axis=1)(query)
    np.testing.assert_allclose(interpolate(times, knots, query, "linear"), ref, atol=1e-12)


def test_cubic_matches_scipy_hermite_with_mjpc_slopes(spline):
    times, knots, query = spline
    secant = np.diff(knots, axis=1) / np.diff(times)[None, :, None]  # (K, P-1, D)
    slopes = np.concatenate([secant[:, :1], 0.5 * (secant[:, 1:] + secant[:, :-1]), secant[:, -1:]], axis=1)
    ref = CubicHermiteSpline(times, knots, slopes, axis=1)(query)
    out = interpolate(times, knots, query, "cubic")
    np.testing.assert_allclose(out, ref, atol=1e-12)
    # through the knots
    np.testing.assert_allclose(interpolate(times, knots, times, "cubic"), knots, atol=1e-12)


@pytest.mark.parametrize("kind", ["zero", "linear", "cubic"])
def test_hold_end_values_outside_the_span(spline, kind):
    times, knots, _ = spline
    out = interpolate(times, knots, np.array([-0.5, 1.0, 1.7]), kind)
    np.testing.assert_allclose(out[:, 0], knots[:, 0], atol=1e-12)
    np.testing.assert_allclose(out[:, 1], knots[:, -1], atol=1e-12)
    np.testing.assert_allclose(out[:, 2], knots[:, -1], atol=1e-12)


@pytest.mark.parametrize("kind", ["zero", "linear", "cubic"])
def test_shift_resamples_the_old_spline_at_later_knot_times(spline, kind):
    times, knots, _ = spline
    w = shift_matrix(1.0, 6, 0.13, kind)
    np.testing.assert_allclose(w @ knots, interpolate(times, knots, times + 0.13, kind), atol=1e-12)
    np.testing.assert_allclose(shift_matrix(1.0, 6, 0.0, kind), np.eye(6), atol=1e-12)


def test_bad_interpolation_is_refused():
    with pytest.raises(InputError, match="interpolation"):
        interpolation_matrix(np.arange(3.0), np.arange(3.0), "quadratic")


@pytest.mark.parametrize("cls,field,value", [
    (PredictiveSamplingConfig, "num_samples", 0),
    (PredictiveSamplingConfig, "interpolation", "spline"),
    (PredictiveSamplingConfig, "sigma", -1.0),
    (PredictiveSamplingConfig, "horizon", 0.013),
    (PredictiveSamplingConfig, "num_knots", 0),
    (LatentSamplingConfig, "flip_prob", 1.5),
    (LatentSamplingConfig, "time_shift", "jump"),
    (LatentSamplingConfig, "token_shift", "rotate"),
])
def test_config_errors_name_the_field(cls, field, value):
    with pytest.raises(InputError, match=rf"{cls.__name__}\.{field}:"):
        cls(**{field: value})


def test_config_round_trips_and_refuses_unknown_fields():
    cfg = LatentSamplingConfig(num_samples=12, flip_prob=0.2)
    assert LatentSamplingConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(InputError, match="unknown field 'samples'"):
        PredictiveSamplingConfig.from_dict({"samples": 3}, where="mpc.yaml")
    assert PredictiveSamplingConfig(horizon=1.0).horizon_steps == 50
