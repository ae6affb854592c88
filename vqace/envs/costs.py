"""Task costs as MuJoCo MPC writes them: ``l(x, u) = sum_i w_i * n_i(r_i(x, u))``.

A task declares its terms (:class:`CostTerm`: a name, a norm with its parameters and a default weight) and computes
one residual vector ``r_i`` per term; the norms below turn residuals into the unweighted terms and the env's weights
(settable per instance, ``make_env(..., cost_weights={...})``) sum them into the cost. The norms are MJPC's
(``mjpc/norm.cc``), vectorised over any leading shape: a residual ``(..., d)`` gives a term ``(...,)``.

=============== ======================================= ==========
norm            formula                                 parameters
=============== ======================================= ==========
``quadratic``   ``0.5 * ||r||^2``                       none
``l22``         ``((||r||^2)^(q/2) + p^q)^(1/q) - p``   ``p, q``
``l2``          ``sqrt(||r||^2 + p^2) - p``             ``p``
``cosh``        ``sum p^2 (cosh(r_i / p) - 1)``         ``p``
``power``       ``sum |r_i|^p``                         ``p``
``smooth_abs``  ``sum sqrt(r_i^2 + p^2) - p``           ``p``
``smooth_abs2`` ``sum (|r_i|^q + p^q)^(1/q) - p``       ``p, q``
``rectify``     ``sum p log(1 + exp(r_i / p))``         ``p``
=============== ======================================= ==========

Every norm but ``power`` with ``p <= 1`` and ``rectify`` has a zero slope at a zero residual, so a regulariser
(effort, posture, velocity) charges a small motion only to second order and does not forbid useful ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from vqace.errors import InputError


def _sq(r: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", r, r)


def _quadratic(r, params):
    return 0.5 * _sq(r)


def _l22(r, params):
    p, q = params
    return (np.power(_sq(r), q / 2.0) + p**q) ** (1.0 / q) - p


def _l2(r, params):
    (p,) = params
    return np.sqrt(_sq(r) + p * p) - p


def _cosh(r, params):
    (p,) = params
    return np.sum(p * p * (np.cosh(r / p) - 1.0), axis=-1)


def _power(r, params):
    (p,) = params
    return np.sum(np.abs(r) ** p, axis=-1)


def _smooth_abs(r, params):
    (p,) = params
    return np.sum(np.sqrt(r * r + p * p) - p, axis=-1)


def _smooth_abs2(r, params):
    p, q = params
    return np.sum((np.abs(r) ** q + p**q) ** (1.0 / q) - p, axis=-1)


def _rectify(r, params):
    (p,) = params
    # MJPC switches to the linear branch (r / p, as it writes it) above r / p = 4; we keep the smooth form
    return np.sum(p * np.logaddexp(0.0, r / p), axis=-1)


#: norm name -> (number of parameters, function(residual (..., d), params) -> (...,)).
NORMS: dict[str, tuple[int, Callable[[np.ndarray, tuple[float, ...]], np.ndarray]]] = {
    "quadratic": (0, _quadratic),
    "l22": (2, _l22),
    "l2": (1, _l2),
    "cosh": (1, _cosh),
    "power": (1, _power),
    "smooth_abs": (1, _smooth_abs),
    "smooth_abs2": (2, _smooth_abs2),
    "rectify": (1, _rectify),
}


@dataclass(frozen=True)
class CostTerm:
    """One cost term: ``weight * norm(residual)``.

    Attributes:
        name: the term's key (``("cost_terms", name)`` in the env's output, a key of ``cost_weights``).
        norm: one of :data:`NORMS`.
        weight: the default weight (an env instance may override it).
        params: the norm's parameters (see the module docstring), all positive.
        dim: the residual's length (for the docs and checks).
        source: where the term, norm and weight come from (documentation).
    """

    name: str
    norm: str
    weight: float
    params: tuple[float, ...] = ()
    dim: int = 1
    source: str = ""

    def __post_init__(self) -> None:
        if self.norm not in NORMS:
            raise ValueError(f"cost term {self.name!r}: unknown norm {self.norm!r}; expected one of {sorted(NORMS)}")
        n = NORMS[self.norm][0]
        if len(self.params) != n or any(p <= 0 for p in self.params):
            raise ValueError(f"cost term {self.name!r}: norm {self.norm} takes {n} positive parameters, got {self.params}")

    def __call__(self, residual: np.ndarray) -> np.ndarray:
        """The unweighted term ``(...,)`` of a residual ``(..., dim)``."""
        return NORMS[self.norm][1](np.asarray(residual, dtype=np.float64), self.params)


def apply_norm(norm: str, residual: np.ndarray, params: tuple[float, ...] = ()) -> np.ndarray:
    """``norm`` (a :data:`NORMS` name) of residuals ``(..., d)`` -> ``(...,)``."""
    if norm not in NORMS:
        raise InputError(f"norm: unknown norm {norm!r}; expected one of {sorted(NORMS)}")
    return NORMS[norm][1](np.asarray(residual, dtype=np.float64), tuple(params))


def resolve_weights(terms: tuple[CostTerm, ...], overrides: Mapping[str, float] | None, task: str) -> dict[str, float]:
    """The weights of ``terms`` with ``overrides`` applied.

    Raises:
        InputError: an override names no term of ``task``, or is not a finite number >= 0.
    """
    weights = {t.name: float(t.weight) for t in terms}
    for name, value in (overrides or {}).items():
        if name not in weights:
            raise InputError(f"cost_weights: {task} has no cost term {name!r}; its terms are {list(weights)}")
        try:
            w = float(value)
        except (TypeError, ValueError):
            raise InputError(f"cost_weights: {name!r} must be a number, got {value!r}") from None
        if not np.isfinite(w) or w < 0:
            raise InputError(f"cost_weights: {name!r} must be finite and >= 0, got {value!r}")
        weights[name] = w
    return weights


def quat_to_rotvec(quat: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in [0, pi]) of unit quaternions ``(..., 4)`` (wxyz)."""
    q = np.where(quat[..., :1] < 0, -quat, quat)  # the shorter way round
    v = q[..., 1:]
    s = np.sqrt(_sq(v))
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / s -> 2 / w as s -> 0
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0 / np.maximum(q[..., 0], 1e-12))
    return v * scale[..., None]


def sub_quat(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """MuJoCo's ``mju_subQuat(qa, qb)`` vectorised: the rotation vector ``(..., 3)`` ``r`` with ``qb * exp(r) = qa``
    (expressed in ``qb``'s frame), for unit quaternions ``(..., 4)`` (wxyz)."""
    from vqace.envs.base import quat_conj, quat_mul

    return quat_to_rotvec(quat_mul(quat_conj(qb), qa))
