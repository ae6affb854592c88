"""MuJoCo MPC's predictive sampling (``mjpc/planners/sampling``), the paper's baseline planner.

The plan is one spline per actuator with P knots evenly spaced over the horizon. Each iteration:

1. shift the plan to start at the current time: re-sample the spline at the knot times moved forward by the
   control steps elapsed since the last iteration (past its end the last knot's value holds);
2. candidate 0 is the shifted plan; candidates 1..N-1 add N(0, (sigma * 0.5 * ctrl range)^2) to every knot,
   clamped to the ctrl range;
3. roll all out from the current state on the planning model and sum each one's cost over the H steps;
4. the argmin becomes the plan.
"""

from __future__ import annotations

import numpy as np

from vqace.policies.mpc.base import SamplingPlanner
from vqace.policies.mpc.config import PredictiveSamplingConfig
from vqace.policies.mpc.splines import interpolation_matrix, knot_times


class SplinePlan:
    """Spline plans of several envs over one horizon: knots ``(N, P, D)`` at :func:`knot_times` ``(horizon, P)``,
    with times counted in control steps from the plan's start.

    Args:
        horizon_steps: H, control steps in the horizon (the knots span ``[0, H]``).
        num_knots: P.
        interpolation: ``zero`` / ``linear`` / ``cubic``.
        low, high: ``(D,)`` the range that knots are clamped to.
    """

    def __init__(self, horizon_steps: int, num_knots: int, interpolation: str, low: np.ndarray,
                 high: np.ndarray) -> None:
        self.h = int(horizon_steps)
        self.p = int(num_knots)
        self.kind = interpolation
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self.times = knot_times(self.h, self.p)  # (P,) in control steps
        self.knots = np.zeros((0, self.p, len(self.low)))
        self._shift: dict[int, np.ndarray] = {}
        self.w_horizon = interpolation_matrix(self.times, np.arange(self.h), self.kind)  # (H, P)

    def allocate(self, n: int) -> None:
        self.knots = np.zeros((n, self.p, len(self.low)))

    def hold(self, ids: np.ndarray, value: np.ndarray) -> None:
        """Plans of envs ``ids`` that hold ``value`` ``(n, D)`` over the horizon."""
        self.knots[ids] = np.clip(value, self.low, self.high)[:, None, :]

    def shift_matrix(self, steps: int) -> np.ndarray:
        """``(P, P)``: knots of a plan moved ``steps`` control steps later."""
        if steps not in self._shift:
            self._shift[steps] = interpolation_matrix(self.times, self.times + steps, self.kind)
        return self._shift[steps]

    def shifted(self, ids: np.ndarray, elapsed: np.ndarray) -> np.ndarray:
        """The plans of envs ``ids`` shifted ``elapsed`` ``(n,)`` steps to now: knots ``(n, P, D)``."""
        out = np.empty((len(ids), self.p, self.knots.shape[-1]))
        for j, (i, e) in enumerate(zip(ids, elapsed)):
            out[j] = self.shift_matrix(int(e)) @ self.knots[i] if e else self.knots[i]
        return out

    def perturb(self, nominal: np.ndarray, k: int, std: np.ndarray, rng: np.random.Generator,
                mean: np.ndarray | None = None) -> np.ndarray:
        """``k`` candidates per env ``(n, k, P, D)``: candidate 0 = ``nominal`` ``(n, P, D)``, the others
        ``mean + N(0, std^2)`` (``mean`` ``(n, k, P, D)`` or None: the nominal), clamped to the range."""
        n = nominal.shape[0]
        base = np.broadcast_to(nominal[:, None], (n, k) + nominal.shape[1:]) if mean is None else mean
        cand = base + rng.normal(size=(n, k) + nominal.shape[1:]) * std
        cand = np.clip(cand, self.low, self.high)
        cand[:, 0] = nominal
        return cand

    def values(self, knots: np.ndarray) -> np.ndarray:
        """Controls over the horizon ``(..., H, D)`` of knots ``(..., P, D)``."""
        return self.w_horizon @ knots

    def at(self, ids: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Values ``(n, D)`` of the plans of envs ``ids`` at ``offset`` ``(n,)`` steps after their start."""
        w = interpolation_matrix(self.times, np.asarray(offset, dtype=np.float64), self.kind)  # (n, P)
        return np.einsum("np,npd->nd", w, self.knots[ids])


class PredictiveSampling(SamplingPlanner):
    """MJPC's predictive sampling over all actuators as a TorchRL policy (see :mod:`vqace.policies.mpc.base`).

    Args:
        config: a :class:`PredictiveSamplingConfig`.

    Example:
        >>> env = make_env("ball_rolling", emit_state=True)
        >>> planner = PredictiveSampling(PredictiveSamplingConfig(task="ball_rolling", num_samples=40))
        >>> td = env.rollout(100, policy=planner)
    """

    def __init__(self, config: PredictiveSamplingConfig) -> None:
        if not isinstance(config, PredictiveSamplingConfig):
            raise TypeError(f"config: expected PredictiveSamplingConfig, got {type(config).__name__}")
        super().__init__(config)
        self.plan = SplinePlan(self.horizon_steps, config.num_knots, config.interpolation, self.ctrl_low,
                               self.ctrl_high)
        self.noise_std = config.sigma * self.ctrl_half_range  # (nu,)

    def _allocate(self, n: int) -> None:
        self.plan.allocate(n)

    def _start(self, ids: np.ndarray, state: np.ndarray, goal: np.ndarray) -> None:
        # a new episode's plan holds the controls the env was reset with
        self.plan.hold(ids, state[:, self.env.ctrl_columns])

    def candidates(self, ids: np.ndarray, elapsed: np.ndarray) -> np.ndarray:
        """Candidate knots ``(n, N, P, nu)`` of envs ``ids``: the shifted plans, then the noised ones."""
        nominal = self.plan.shifted(ids, elapsed)
        return self.plan.perturb(nominal, self.config.num_samples, self.noise_std, self.rng)

    def _iterate(self, ids, state, goal, elapsed):
        knots = self.candidates(ids, elapsed)  # (n, N, P, nu)
        controls = self.clip(self.plan.values(knots))  # (n, N, H, nu)
        ev = self.evaluate(state, controls, goal)
        total = ev.costs.reshape(len(ids), self.config.num_samples, -1).sum(axis=-1)  # (n, N)
        best = np.argmin(total, axis=1)
        self.plan.knots[ids] = knots[np.arange(len(ids)), best]
        return total[np.arange(len(ids)), best] / self.horizon_steps

    def _control(self, ids, offset):
        return self.plan.at(ids, offset)
