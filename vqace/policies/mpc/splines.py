"""Splines over a planning horizon, as MuJoCo MPC's sampling planner uses them (``mjpc/spline``).

A spline is ``P`` knot values ``(..., P, D)`` at knot times ``(P,)``. Every interpolation here is linear in the knot
values, so evaluating a spline at ``T`` times is one matrix product ``W @ knots`` with an interpolation matrix
``W`` ``(T, P)`` that depends on the times only: the planner builds it once per iteration and applies it to all
candidates at once (``(K, P, D) -> (K, T, D)``), and shifting a plan to a later start time is the same product
with the new knot times.

Interpolations (MJPC's ``PolicyRepresentation``):
    ``zero``: the value of the last knot at or before ``t`` (piecewise constant).
    ``linear``: linear between neighbouring knots.
    ``cubic``: cubic Hermite between neighbouring knots with finite-difference slopes, the mean of the two
        neighbouring secant slopes (one-sided at the end knots), as MJPC's cubic spline.
Outside ``[t_0, t_{P-1}]`` every interpolation holds the end knot's value.
"""

from __future__ import annotations

import numpy as np

from vqace.errors import InputError

#: Interpolation names understood by :func:`interpolation_matrix`.
INTERPOLATIONS = ("zero", "linear", "cubic")


def knot_times(horizon: float, num_knots: int, start: float = 0.0) -> np.ndarray:
    """Evenly spaced knot times ``(P,)`` over ``[start, start + horizon]`` (one knot: ``[start]``)."""
    if num_knots < 1:
        raise InputError(f"num_knots: expected >= 1, got {num_knots}")
    if num_knots == 1:
        return np.array([float(start)])
    return start + np.linspace(0.0, float(horizon), int(num_knots))


def slope_matrix(times: np.ndarray) -> np.ndarray:
    """``(P, P)`` matrix ``S`` with ``S @ knots`` the finite-difference slopes of the cubic spline at the knots."""
    p = len(times)
    s = np.zeros((p, p))
    if p < 2:
        return s
    h = np.diff(times)  # (P-1,)
    for i in range(p):
        secants = []
        if i > 0:  # secant to the left neighbour
            row = np.zeros(p)
            row[i], row[i - 1] = 1.0 / h[i - 1], -1.0 / h[i - 1]
            secants.append(row)
        if i < p - 1:
            row = np.zeros(p)
            row[i + 1], row[i] = 1.0 / h[i], -1.0 / h[i]
            secants.append(row)
        s[i] = np.mean(secants, axis=0)
    return s


def interpolation_matrix(times: np.ndarray, query: np.ndarray, kind: str) -> np.ndarray:
    """The ``(T, P)`` matrix ``W`` with ``W @ knots`` the spline through ``knots`` at knot ``times`` ``(P,)``
    evaluated at ``query`` ``(T,)``.

    Args:
        times: strictly increasing knot times ``(P,)``.
        query: evaluation times ``(T,)``, any order; outside the knot span the end knot's value holds.
        kind: one of :data:`INTERPOLATIONS`.

    Raises:
        InputError: unknown ``kind`` or knot times that do not increase.
    """
    if kind not in INTERPOLATIONS:
        raise InputError(f"interpolation: expected one of {list(INTERPOLATIONS)}, got {kind!r}")
    times = np.asarray(times, dtype=np.float64)
    query = np.asarray(query, dtype=np.float64)
    p, t = len(times), len(query)
    w = np.zeros((t, p))
    if p == 1:
        w[:, 0] = 1.0
        return w
    if np.any(np.diff(times) <= 0):
        raise InputError(f"knot times must increase strictly, got {times.tolist()}")
    rows = np.arange(t)
    # tolerance: a query that lands on a knot up to rounding belongs to that knot's interval
    eps = 1e-9 * max(1.0, float(np.abs(times).max()))
    if kind == "zero":
        idx = np.clip(np.searchsorted(times, query + eps, side="right") - 1, 0, p - 1)
        w[rows, idx] = 1.0
        return w
    q = np.clip(query, times[0], times[-1])
    i = np.clip(np.searchsorted(times, q + eps, side="right") - 1, 0, p - 2)  # interval [t_i, t_{i+1}]
    h = times[i + 1] - times[i]
    s = (q - times[i]) / h  # (T,) in [0, 1]
    if kind == "linear":
        w[rows, i] = 1.0 - s
        w[rows, i + 1] += s
        return w
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    slopes = slope_matrix(times)
    w[rows, i] += h00
    w[rows, i + 1] += h01
    w += (h * h10)[:, None] * slopes[i] + (h * h11)[:, None] * slopes[i + 1]
    return w


def interpolate(times: np.ndarray, knots: np.ndarray, query: np.ndarray, kind: str) -> np.ndarray:
    """Splines ``knots`` ``(..., P, D)`` at knot ``times`` ``(P,)`` evaluated at ``query`` ``(T,)``: ``(..., T, D)``."""
    knots = np.asarray(knots, dtype=np.float64)
    if knots.ndim < 2 or knots.shape[-2] != len(times):
        raise InputError(f"knots: expected (..., {len(times)}, D), got {knots.shape}")
    return interpolation_matrix(times, query, kind) @ knots


def shift_matrix(horizon: float, num_knots: int, shift: float, kind: str) -> np.ndarray:
    """``(P, P)`` matrix that re-samples a plan's knots at knot times moved ``shift`` later (MJPC's plan shift).

    The plan's knots lie at :func:`knot_times` ``(horizon, P)``; the shifted plan's knots lie at the same times
    plus ``shift`` and take the old spline's values there (the last knot's value past its end).
    """
    old = knot_times(horizon, num_knots)
    return interpolation_matrix(old, old + shift, kind)
