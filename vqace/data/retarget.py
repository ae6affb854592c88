"""Keyvector retargeting of human hand keypoints to the 11 actuators of a Faive-style hand, over a whole recording.

The objective (one Huber term per keyvector norm, a smoothness term that couples neighbouring frames, and a split
term per finger)::

    f(q) = sum_t sum_i w_i * huber(|| s * v_human_i(t) - v_robot_i(q_t) ||) + w_s * sum_t || q_t - q_(t-1) ||^2
           + w_a * sum_t sum_f ((q_pp - q_mp)_f,t - (qh_pp - qh_mp)_f,t)^2

with ``q`` (T, 11) in actuator space inside the ctrl ranges, ``s`` the human -> robot scale factor and 13 keyvectors:
palm -> each of the 5 fingertips, thumb tip -> each other fingertip, and index -> middle, middle -> ring,
ring -> pinky, index -> pinky (the palm point is the mean of the thumb base and the pinky base, DESIGN.md). The split
term (index .. pinky; ``qh`` = the human's MCP and PIP flexion halved, :meth:`Retargeter.target_angles`) decides
which of a finger's two joints bends: fingertip keyvectors alone leave that to the mismatch of finger lengths and
directions between the human and the robot, which put a human MCP bend into the robot's PIP. It constrains only the
difference of the two joints, so how far a finger curls is still set by the keyvectors.

Frames. Keypoints arrive in the mocap's world frame and the wrist moves, so each frame's human keyvectors are
expressed in a hand frame built from that frame's keypoints: forward = wrist (0) -> middle MCP (9), lateral =
pinky MCP (17) -> index MCP (5) made orthogonal to forward, normal = lateral x forward. The robot's matching frame
uses its palm-fixed points read from the model: lateral = pinky base anchor -> index base anchor; forward = the
middle finger's direction at q = 0 (its base anchor -> its fingertip), so a straight human finger (along its
metacarpal) maps to a straight robot finger. Human keyvectors are rotated into the robot's palm frame once.

Solver (no Python loop over frames): Gauss-Newton on the whole trajectory, with Huber handled by IRLS weights.
The normal matrix is block-tridiagonal with 11x11 blocks, and its off-diagonal blocks are multiples of the identity
(the smoothness term), so the (11 T) system is banded with half-bandwidth 11 and is solved by one
``scipy.linalg.solveh_banded`` call per iteration. Joint limits: projected Newton (Bertsekas 1982) with an
eps-active set (variables near a bound and pushed outwards take a scaled gradient step, the others the Newton
step), the step projected onto the box, and an Armijo backtracking line search on the true objective.

Initialisation and basins. Fingers: per frame, the nearest fingertip in a precomputed grid of the finger's two
joints (a KD-tree query) to the palm -> tip target. The thumb tip does not fix the thumb's three joints (two
branches can reach one point exactly; unreachable targets have compromises on both sides of the opposition joint),
so the thumb gets candidates from three regions of its joint space, each refined per frame, and one candidate per
frame is chosen by the cheapest path over the recording (tip error + smoothness: a Viterbi path computed with
vectorised (min, +) scans). Two discrete moves then escape basins that Gauss-Newton alone only leaves one frame
per iteration: (1) a second start with the thumb unopposed, polished, and combined frame by frame with the first
along the cheapest path; (2) a thumb branch move that re-chooses, per frame, between the current thumb and
alternatives reaching the least-squares thumb-tip target. Both minimise the objective exactly over their candidate
sets, which include the current trajectory, so neither can make it worse.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.linalg import solveh_banded
from scipy.spatial import cKDTree

from vqace.data.handkin import HandKinematics
from vqace.errors import InputError
from vqace.hand import joints as J
from vqace.hand.model import actuator_ids, load_hand_model

log = logging.getLogger(__name__)

# Points a keyvector runs between: 0 = palm point, 1..5 = fingertips in FINGERS order.
_PALM = 0
_TIP = {f: i + 1 for i, f in enumerate(J.FINGERS)}
#: (name, head, tail): v = point[head] - point[tail].
KEYVECTORS: tuple[tuple[str, int, int], ...] = (
    *((f"palm->{f}", _TIP[f], _PALM) for f in J.FINGERS),
    *((f"thumb->{f}", _TIP[f], _TIP["thumb"]) for f in J.FINGERS[1:]),
    ("index->middle", _TIP["middle"], _TIP["index"]),
    ("middle->ring", _TIP["ring"], _TIP["middle"]),
    ("ring->pinky", _TIP["pinky"], _TIP["ring"]),
    ("index->pinky", _TIP["pinky"], _TIP["index"]),
)
KEYVECTOR_NAMES: tuple[str, ...] = tuple(k[0] for k in KEYVECTORS)
NUM_KEYVECTORS = len(KEYVECTORS)
#: Default weights: thumb -> finger vectors count double (pinching matters most), the others 1.
DEFAULT_WEIGHTS: dict[str, float] = {name: (2.0 if name.startswith("thumb->") else 1.0) for name in KEYVECTOR_NAMES}
DEFAULT_HUBER_DELTA = 0.02  # metres; dex-retargeting's beta
DEFAULT_SMOOTH_WEIGHT = 1e-3  # per rad^2 of frame-to-frame change; see docs/data.md (Retargeting)
#: Weight (per rad^2) of the split term: each finger's (MCP - PIP) actuator difference is pulled towards the
#: human's. The fingertip keyvectors alone fix where a tip goes, not which joint bends: with the robot's fingers
#: longer than the scaled human's and no sideways joint, a bend at the human MCP came out at the robot's PIP
#: (docs/data.md, Retargeting).
DEFAULT_ANGLE_WEIGHT = 1e-2

# MANO indices
_WRIST, _THUMB_CMC, _PINKY_MCP = 0, 1, 17
_MCP = {"index": 5, "middle": 9, "ring": 13, "pinky": 17}
_FINGER_TIPS_MANO = (4, 8, 12, 16, 20)

# (head, tail) point indices per keyvector, and for each tip the signs with which it enters each keyvector.
_HEAD = np.array([k[1] for k in KEYVECTORS])
_TAIL = np.array([k[2] for k in KEYVECTORS])
_SIGN = np.zeros((NUM_KEYVECTORS, 6))  # (13, 6): v_i = sum_p _SIGN[i, p] * point_p
_SIGN[np.arange(NUM_KEYVECTORS), _HEAD] += 1.0
_SIGN[np.arange(NUM_KEYVECTORS), _TAIL] -= 1.0
_TIP_SIGN = _SIGN[:, 1:]  # (13, 5)


@dataclass
class RetargetResult:
    """Output of :meth:`Retargeter.retarget`.

    Attributes:
        q: (T, 11) actuator-space joint values (joint-table order), within the model's ctrl ranges.
        scale: the scale factor s applied to the human keyvectors.
        err_mean_mm: mean over frames of the per-frame mean keyvector error ||s v_h - v_r||, millimetres.
        err_max_mm: max over frames and keyvectors of ||s v_h - v_r||, millimetres.
        objective: the total objective value f(q) (module docstring).
        per_frame_err_mm: (T,) per-frame mean keyvector error, millimetres.
        iterations: Gauss-Newton iterations used.
    """

    q: np.ndarray
    scale: float
    err_mean_mm: float
    err_max_mm: float
    objective: float
    per_frame_err_mm: np.ndarray
    iterations: int = 0


def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):  # degenerate frames become NaN and are reported
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _hand_frame(wrist, index_mcp, middle_mcp, pinky_mcp, forward=None) -> np.ndarray:
    """Rotation(s) (..., 3, 3) whose columns are lateral, forward, normal axes of a right hand."""
    y = _unit(middle_mcp - wrist if forward is None else forward)
    lat = index_mcp - pinky_mcp
    x = _unit(lat - np.sum(lat * y, axis=-1, keepdims=True) * y)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def huber(n: np.ndarray, delta: float) -> np.ndarray:
    """Huber function of non-negative norms: n^2/2 below ``delta``, delta (n - delta/2) above."""
    return np.where(n <= delta, 0.5 * n * n, delta * (n - 0.5 * delta))


def _minplus(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched (min, +) matrix product: (..., K, K) x (..., K, K) -> (..., K, K)."""
    return np.min(a[..., :, :, None] + b[..., None, :, :], axis=-2)


def _minplus_prefix(m: np.ndarray) -> np.ndarray:
    """Inclusive (min, +) prefix products p[t] = m[0] x ... x m[t] of (N, K, K), in O(N K^3) work.

    The sequence is cut into about sqrt(N) chunks: prefixes inside every chunk advance together (one vectorised
    step per position in a chunk), then each chunk is offset by the product of the chunks before it.
    """
    n, k = m.shape[0], m.shape[1]
    length = max(1, int(np.ceil(np.sqrt(n))))
    chunks = -(-n // length)
    ident = np.full((k, k), np.inf)
    np.fill_diagonal(ident, 0.0)
    pad = np.concatenate([m, np.broadcast_to(ident, (chunks * length - n, k, k))]).reshape(chunks, length, k, k)
    local = np.empty_like(pad)
    local[:, 0] = pad[:, 0]
    for i in range(1, length):  # positions within a chunk, all chunks at once
        local[:, i] = _minplus(local[:, i - 1], pad[:, i])
    offset = np.empty((chunks, k, k))
    offset[0] = ident
    for c in range(1, chunks):
        offset[c] = _minplus(offset[c - 1], local[c - 1, -1])
    return _minplus(offset[:, None], local).reshape(chunks * length, k, k)[:n]


def _min_marginal_path(unary: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """Per-frame state of the cheapest path of a chain (Viterbi), without a Python loop over frames.

    Forward and backward (min, +) products of the transfer matrices (:func:`_minplus_prefix`) give each state's
    cost to come and cost to go; each frame takes the state with the smallest sum (the min-marginal), which is
    the Viterbi path whenever that is unique.

    Args:
        unary: (T, K) cost of each state in each frame.
        pair: (T-1, K, K) cost of going from state k at frame t to state l at frame t+1.

    Returns:
        (T,) state indices.
    """
    T, K = unary.shape
    if T == 1:
        return np.argmin(unary, axis=1)
    m = pair + unary[1:, None, :]  # (T-1, K, K): transfer t -> t+1 including the unary of t+1
    pre = _minplus_prefix(m)  # pre[t] = m_0 ... m_t
    # suffix products m_t ... m_(T-2) = (m_(T-2)^T ... m_t^T)^T: a prefix of the reversed, transposed sequence
    suf = _minplus_prefix(np.ascontiguousarray(m[::-1].transpose(0, 2, 1)))[::-1].transpose(0, 2, 1)
    alpha = np.empty((T, K))
    alpha[0] = unary[0]
    alpha[1:] = np.min(unary[0][None, :, None] + pre, axis=1)  # cost to come
    beta = np.zeros((T, K))
    beta[:-1] = np.min(suf, axis=2)  # cost to go
    return np.argmin(alpha + beta, axis=1)


class Retargeter:
    """Keyvector retargeting over a whole recording, fast (vectorised, banded Gauss-Newton) and exact.

    Args:
        model: the hand; ``None`` loads the project's hand (:func:`vqace.hand.model.load_hand_model`). Any model
            with the joint table's actuator, fingertip body and palm body names works (e.g. the real P0 file loaded
            with :func:`vqace.hand.model.load_mjcf`); its kinematics and ctrl ranges are read from it.
        scale: human -> robot scale factor s; ``None`` calibrates it per recording (:meth:`calibrate_scale`).
        huber_delta: Huber threshold on each keyvector error norm, metres.
        smooth_weight: w_s, the weight of sum_t ||q_t - q_(t-1)||^2.
        weights: keyvector weights w_i: ``None`` (DEFAULT_WEIGHTS), a sequence of 13 in KEYVECTOR_NAMES order, or a
            mapping of some KEYVECTOR_NAMES to weights (the rest keep their default).
        max_iter: cap on Gauss-Newton iterations.
        tol: stop when an iteration lowers the objective by less than ``tol`` times its value.
        angle_weight: w_a, the weight of the split term sum_t sum_f ((q_pp - q_mp) - (qh_pp - qh_mp))^2 over index
            .. pinky, qh from :meth:`target_angles`; 0 turns it off.
    """

    def __init__(
        self,
        model: mujoco.MjModel | None = None,
        *,
        scale: float | None = None,
        huber_delta: float = DEFAULT_HUBER_DELTA,
        smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
        weights: Sequence[float] | Mapping[str, float] | None = None,
        max_iter: int = 30,
        tol: float = 1e-4,
        angle_weight: float = DEFAULT_ANGLE_WEIGHT,
    ) -> None:
        if model is None:
            model = load_hand_model()
        if scale is not None and not (np.isfinite(scale) and scale > 0):
            raise InputError(f"scale: must be a positive number, got {scale}")
        if not huber_delta > 0:
            raise InputError(f"huber_delta: must be positive, got {huber_delta}")
        if not smooth_weight >= 0:
            raise InputError(f"smooth_weight: must be >= 0, got {smooth_weight}")
        if not angle_weight >= 0:
            raise InputError(f"angle_weight: must be >= 0, got {angle_weight}")
        self.model = model
        self.kin = HandKinematics(model)
        self.scale = scale
        self.huber_delta = float(huber_delta)
        self.smooth_weight = float(smooth_weight)
        self.angle_weight = float(angle_weight)
        #: during :meth:`solve`: the split term's (11, 11) matrix M and (11, T) human values, or None
        self._prior: tuple[np.ndarray, np.ndarray] | None = None
        self.weights = self._parse_weights(weights)
        self.max_iter = int(max_iter)
        #: also start from an unopposed thumb and combine the two solutions per frame (see solve); its iterations
        self.second_start = True
        self.alt_iter = 6
        #: Gauss-Newton iterations between the discrete moves
        self.stage_iter = 8
        #: width (rad) of the band next to a bound inside which a variable pushed outwards counts as active
        self.active_eps = 0.05
        self.tol = float(tol)
        ids = actuator_ids(model)
        limited = model.actuator_ctrllimited[ids].astype(bool)
        rng = model.actuator_ctrlrange[ids]
        self.low = np.where(limited, rng[:, 0], J.CTRL_LOW)
        self.high = np.where(limited, rng[:, 1], J.CTRL_HIGH)

        kin = self.kin
        base = dict(zip(J.FINGERS, kin.bases))
        forward = kin.tips0[J.FINGERS.index("middle")] - base["middle"]
        #: (3, 3) robot hand frame in the palm frame (columns: lateral, forward, normal).
        self.robot_frame = _hand_frame(None, base["index"], None, base["pinky"], forward=forward)
        #: (3,) the robot's palm point (mean of thumb base and pinky base), palm frame.
        self.robot_palm = 0.5 * (base["thumb"] + base["pinky"])
        # robot palm length: |palm point - middle base|
        self.robot_size = float(self._palm_size(base["thumb"], base["middle"], base["pinky"]))
        self._trees: list[list[tuple[cKDTree, np.ndarray]]] | None = None

    # ------------------------------------------------------------------ set-up helpers
    @staticmethod
    def _parse_weights(weights) -> np.ndarray:
        if weights is None:
            w = np.array([DEFAULT_WEIGHTS[n] for n in KEYVECTOR_NAMES])
        elif isinstance(weights, Mapping):
            unknown = sorted(set(weights) - set(KEYVECTOR_NAMES))
            if unknown:
                raise InputError(f"weights: unknown keyvector names {unknown}; known: {list(KEYVECTOR_NAMES)}")
            w = np.array([float(weights.get(n, DEFAULT_WEIGHTS[n])) for n in KEYVECTOR_NAMES])
        else:
            w = np.asarray(weights, dtype=np.float64).reshape(-1)
            if w.shape != (NUM_KEYVECTORS,):
                raise InputError(f"weights: expected {NUM_KEYVECTORS} values ({list(KEYVECTOR_NAMES)}), got {w.size}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"weights: must be finite and >= 0, got {w.tolist()}")
        return w

    @staticmethod
    def _check_keypoints(keypoints: np.ndarray) -> np.ndarray:
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.ndim != 3 or kp.shape[1:] != (21, 3) or kp.shape[0] < 1:
            raise InputError(f"keypoints: expected shape (T >= 1, 21, 3) in MANO order, got {kp.shape}")
        if not np.all(np.isfinite(kp)):
            bad = np.unique(np.nonzero(~np.isfinite(kp))[0])
            raise InputError(f"keypoints: non-finite values in {bad.size} frame(s), first at frame {bad[0]}")
        return kp

    @staticmethod
    def _palm_size(cmc: np.ndarray, middle_mcp: np.ndarray, pinky_mcp: np.ndarray) -> np.ndarray:
        """Palm length: |palm point - middle MCP| (..., ), palm point = mean of thumb CMC and pinky MCP."""
        return np.linalg.norm(middle_mcp - 0.5 * (cmc + pinky_mcp), axis=-1)

    def calibrate_scale(self, keypoints: np.ndarray) -> float:
        """Scale factor s = robot palm length / human palm length over a recording.

        Palm length = |palm point - middle MCP| (palm point = mean of thumb CMC and pinky MCP, where the palm ->
        tip keyvectors start): with it the scaled human finger bases land on the robot's, so the fingertip
        targets are relative to the right place. The human's is the median over frames, the robot's is read from
        its joint anchors. Palm-based rather than finger-based on purpose: a robot whose fingers are long for its
        palm (the Faive hand's are) then curls them as far, relative to the palm, as the human does.

        Args:
            keypoints: (T, 21, 3) MANO-order keypoints, metres.
        """
        kp = self._check_keypoints(keypoints)
        size = self._palm_size(kp[:, _THUMB_CMC], kp[:, _MCP["middle"]], kp[:, _PINKY_MCP])
        human = float(np.median(size))
        if not human > 1e-6:
            raise InputError(f"keypoints: degenerate hand (palm length {human:.3g} m); cannot calibrate the scale")
        return self.robot_size / human

    def target_vectors(self, keypoints: np.ndarray, scale: float) -> np.ndarray:
        """The scaled human keyvectors s * v_human, expressed in the robot's palm frame.

        Args:
            keypoints: (T, 21, 3) MANO-order keypoints, metres, any world frame.
            scale: the scale factor s.

        Returns:
            (T, 13, 3) in KEYVECTOR_NAMES order.
        """
        kp = self._check_keypoints(keypoints)
        frame = _hand_frame(kp[:, _WRIST], kp[:, _MCP["index"]], kp[:, _MCP["middle"]], kp[:, _MCP["pinky"]])
        if not np.all(np.isfinite(frame)):
            bad = int(np.nonzero(~np.isfinite(frame).all(axis=(1, 2)))[0][0])
            raise InputError(f"keypoints: frame {bad}: wrist and MCPs are degenerate; no hand frame")
        points = np.concatenate([0.5 * (kp[:, [_THUMB_CMC]] + kp[:, [_PINKY_MCP]]), kp[:, _FINGER_TIPS_MANO]], axis=1)
        vecs = np.einsum("kp,tpd->tkd", _SIGN, points)  # (T, 13, 3) world frame
        # world -> human hand frame -> robot palm frame: R_robot @ R_human^T
        rot = np.einsum("ij,tkj->tik", self.robot_frame, frame)
        return scale * np.einsum("tij,tkj->tki", rot, vecs)

    def robot_vectors(self, q: np.ndarray) -> np.ndarray:
        """Robot keyvectors (T, 13, 3) in the palm frame for actuator values ``q`` (T, 11)."""
        tips = self.kin.fingertips(np.asarray(q, dtype=np.float64))
        return np.einsum("kp,tpd->tkd", _TIP_SIGN, tips) + _SIGN[:, 0, None] * self.robot_palm

    def target_angles(self, keypoints: np.ndarray) -> np.ndarray:
        """The human's flexion as actuator values (T, 11), for the split term; NaN where there is none.

        For index .. pinky: ``root2X_pp`` = the MCP flexion / 2 and ``X_pp2mp`` = the PIP flexion / 2 (rolling
        joints bend twice their command), clipped to the ctrl ranges. Flexion is measured in the hand frame
        (:func:`_hand_frame`) with both segments projected onto the plane normal to the lateral axis, so sideways
        spread does not count, signed towards the palm. The thumb gets none (NaN): its joints do not map one to one.

        Args:
            keypoints: (T, 21, 3) MANO order.
        """
        kp = self._check_keypoints(keypoints)
        frame = _hand_frame(kp[:, _WRIST], kp[:, _MCP["index"]], kp[:, _MCP["middle"]], kp[:, _MCP["pinky"]])
        out = np.full((kp.shape[0], J.NUM_JOINTS), np.nan)
        for finger, mcp in _MCP.items():
            seg = np.diff(kp[:, [_WRIST, mcp, mcp + 1, mcp + 2]], axis=1)  # (T, 3, 3): metacarpal, proximal, middle
            local = np.einsum("tji,tsj->tsi", frame, seg)  # hand frame: lateral, forward, normal
            a, b = local[:, :-1], local[:, 1:]  # (T, 2, 3) into and out of MCP and PIP
            cross = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]  # rotation about the lateral axis, y-z plane
            flex = np.arctan2(cross, a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2])
            cols = [J.JOINT_NAMES.index(f"root2{finger}_pp"), J.JOINT_NAMES.index(f"{finger}_pp2mp")]
            out[:, cols] = np.clip(self._flex_sign * flex / J.TOTAL_ANGLE_FACTOR[cols], self.low[cols], self.high[cols])
        return out

    @property
    def _flex_sign(self) -> float:
        """+1 if the robot's fingers flex towards +normal of its hand frame, else -1 (read from the model)."""
        if not hasattr(self, "_flex_sign_value"):
            q = np.zeros((2, J.NUM_JOINTS))
            q[1, J.JOINT_NAMES.index("root2middle_pp")] = 0.3
            tips = self.kin.fingertips(q)[:, J.FINGERS.index("middle")]
            self._flex_sign_value = 1.0 if float((tips[1] - tips[0]) @ self.robot_frame[:, 2]) > 0 else -1.0
        return self._flex_sign_value

    def _set_prior(self, angles: np.ndarray | None, T: int) -> None:
        if angles is None or self.angle_weight == 0:
            self._prior = None
            return
        angles = np.asarray(angles, dtype=np.float64)
        if angles.shape != (T, J.NUM_JOINTS):
            raise InputError(f"angles: expected shape ({T}, {J.NUM_JOINTS}), got {angles.shape}")
        have = np.isfinite(angles)
        self._prior = (self._prior_matrix(np.all(have, axis=0)), np.ascontiguousarray(np.where(have, angles, 0.0).T))

    def _prior_matrix(self, have: np.ndarray) -> np.ndarray:
        """(11, 11) M of the joint-angle term (x - x_human)^T M (x - x_human) per frame, for the actuators ``have``."""
        rows = []
        for finger in _MCP:
            a, b = J.JOINT_NAMES.index(f"root2{finger}_pp"), J.JOINT_NAMES.index(f"{finger}_pp2mp")
            if not (have[a] and have[b]):
                continue
            r = np.zeros(J.NUM_JOINTS)
            r[a], r[b] = 1.0, -1.0  # the split of the bend between the two joints, not the total
            rows.append(r)
        if not rows:
            return np.zeros((J.NUM_JOINTS, J.NUM_JOINTS))
        p = np.array(rows)
        return self.angle_weight * p.T @ p

    def _prior_cost(self, x: np.ndarray) -> np.ndarray:
        """Joint-angle term of each frame (T,) for x (11, T); zeros without a prior."""
        if self._prior is None:
            return np.zeros(x.shape[1])
        m, xhat = self._prior
        d = x - xhat
        return np.einsum("it,ij,jt->t", d, m, d)

    def objective(self, q: np.ndarray, targets: np.ndarray, angles: np.ndarray | None = None) -> float:
        """Total objective f(q) for targets (T, 13, 3) from :meth:`target_vectors`, q (T, 11) and the joint-angle
        targets (T, 11) from :meth:`target_angles` (None: no joint-angle term)."""
        q = np.asarray(q, dtype=np.float64)
        n = np.linalg.norm(targets - self.robot_vectors(q), axis=-1)
        smooth = self.smooth_weight * np.sum(np.diff(q, axis=0) ** 2)
        prior = 0.0
        if angles is not None and self.angle_weight > 0:
            have = np.isfinite(angles)
            d = q - np.where(have, angles, 0.0)
            prior = float(np.einsum("ti,ij,tj->", d, self._prior_matrix(np.all(have, axis=0)), d))
        return float(np.sum(self.weights * huber(n, self.huber_delta)) + smooth + prior)

    # ------------------------------------------------------------------ solver internals (component-first arrays)
    def _residuals_cf(self, x: np.ndarray, y: np.ndarray, jacobian: bool):
        """x (11, T), y (13, 3, T) -> r = y - v_robot (13, 3, T), norms (13, T), per-finger tip Jacobians."""
        tips, jacs = self.kin._fk_cf(x.T, jacobian)  # (5, 3, T)
        v = np.tensordot(_TIP_SIGN, tips, axes=(1, 0))  # (13, 3, T)
        v += (_SIGN[:, 0, None] * self.robot_palm)[:, :, None]
        r = y - v
        n = np.sqrt(np.einsum("kdt,kdt->kt", r, r))
        return r, n, jacs

    def _frame_cost(self, n: np.ndarray) -> np.ndarray:
        """Keyvector cost of each frame (T,) from norms (13, T)."""
        return self.weights @ huber(n, self.huber_delta)

    def _fval(self, x: np.ndarray, n: np.ndarray) -> float:
        f = float(np.dot(self.weights, huber(n, self.huber_delta).sum(axis=1)))
        if self._prior is not None:
            f += float(self._prior_cost(x).sum())
        if x.shape[1] > 1:
            f += self.smooth_weight * float(np.sum(np.diff(x, axis=1) ** 2))
        return f

    def _init_grid(self) -> list[list[tuple[cKDTree, np.ndarray]]]:
        """Per finger: KD-trees over fingertip positions on a grid of the finger's actuators (with their grids).

        A finger with 3 actuators (the thumb) gets one tree per third of its first actuator's range: its tip
        position is nearly the same for quite different configurations, and one candidate per region, each
        refined, avoids starting in the wrong basin.
        """
        if self._trees is None:
            self._trees = []
            for f, cols in enumerate(self.kin.finger_actuators):
                steps = 18 if len(cols) >= 3 else 24
                axes = [np.linspace(self.low[j], self.high[j], steps) for j in cols]
                grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(cols))
                c = np.zeros((grid.shape[0], J.NUM_JOINTS))
                c[:, cols] = grid
                tips = self.kin.fingertips(c)[:, f]
                if len(cols) >= 3:
                    first = np.arange(grid.shape[0]) // steps ** (len(cols) - 1)  # grid index of the first actuator
                    region = np.minimum((np.arange(steps) * 3) // steps, 2)[first]
                    self._trees.append([(cKDTree(tips[region == k]), grid[region == k]) for k in range(3)])
                else:
                    self._trees.append([(cKDTree(tips), grid)])
        return self._trees

    def _refine_finger(self, f: int, c: np.ndarray, want: np.ndarray, iters: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame damped Gauss-Newton on one finger's tip position, with box projection.

        Args:
            f: finger index.
            c: (N, n_f) start values of the finger's actuators.
            want: (N, 3) target tip positions, palm frame.

        Returns:
            refined c (N, n_f) and the remaining tip distance (N,).
        """
        cols = self.kin.finger_actuators[f]
        lo, hi = self.low[cols], self.high[cols]
        ct = np.zeros((J.NUM_JOINTS, c.shape[0]))
        for _ in range(iters):
            ct[cols] = c.T
            tip, jac = self.kin._finger_cf(f, ct, True)  # (3, N), (3, n_f, N)
            r = want.T - tip
            jt = jac.transpose(2, 0, 1)  # (N, 3, n_f)
            h = np.einsum("nda,ndb->nab", jt, jt)
            h += (1e-4 * np.trace(h, axis1=1, axis2=2) + 1e-12)[:, None, None] * np.eye(len(cols))
            step = np.linalg.solve(h, np.einsum("nda,dn->na", jt, r)[..., None])[..., 0]
            c = np.clip(c + step, lo, hi)
        ct[cols] = c.T
        tip, _ = self.kin._finger_cf(f, ct, False)
        return c, np.linalg.norm(want.T - tip, axis=0)

    def initial_guess(self, targets: np.ndarray) -> np.ndarray:
        """Per-frame start (T, 11), without a loop over frames.

        Fingers with two actuators: the grid configuration whose tip best matches the palm -> tip target (a
        KD-tree query). The thumb: candidates from three regions of its joint space (nearest grid points to the
        palm -> thumb target) are refined by a per-frame Gauss-Newton, and one candidate per frame is chosen by the
        cheapest path over the recording
        (tip error + smoothness): the thumb tip does not fix its configuration (two branches can reach the same
        point exactly), and choosing per frame alone would jump between branches.

        Args:
            targets: (T, 13, 3) from :meth:`target_vectors`.
        """
        T = targets.shape[0]
        q0 = np.zeros((T, J.NUM_JOINTS))
        trees_all = self._init_grid()
        order = sorted(range(5), key=lambda f: len(trees_all[f]))  # single-tree fingers first
        for f in order:
            trees = trees_all[f]
            cols = self.kin.finger_actuators[f]
            if len(trees) == 1:
                tree, grid = trees[0]
                want = self.robot_palm + targets[:, f]  # keyvectors 0..4 are palm -> tip
                q0[:, cols] = grid[tree.query(want, workers=1)[1]]
                continue
            want = self.robot_palm + targets[:, f]
            cands = np.concatenate([grid[tree.query(want, workers=1)[1]] for tree, grid in trees])  # (K T, n_f)
            cands, dist = self._refine_finger(f, cands, np.tile(want, (len(trees), 1)))
            k = len(trees)
            cands = cands.reshape(k, T, len(cols))
            w_f = float(np.sum(self.weights * np.abs(_TIP_SIGN[:, f])))
            unary = w_f * huber(dist.reshape(k, T), self.huber_delta).T  # (T, K)
            diff = cands[:, None, 1:] - cands[None, :, :-1]  # (K_next, K_prev, T-1, n_f)
            pair = max(self.smooth_weight, 1e-6) * np.einsum("lktj,lktj->tkl", diff, diff)  # (T-1, K_prev, K_next)
            best = _min_marginal_path(unary, pair)
            q0[:, cols] = cands[best, np.arange(T)]
        return q0

    def solve(
        self, targets: np.ndarray, q0: np.ndarray | None = None, angles: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, int]:
        """Minimise the objective for targets (T, 13, 3).

        Args:
            targets: (T, 13, 3) from :meth:`target_vectors`.
            q0: (T, 11) start, default :meth:`initial_guess`.
            angles: (T, 11) joint-angle targets from :meth:`target_angles`, or None (no joint-angle term).

        Returns:
            q (T, 11), the objective value, the number of iterations.
        """
        self._set_prior(angles, targets.shape[0])
        try:
            return self._solve(targets, q0)
        finally:
            self._prior = None

    def _solve(self, targets: np.ndarray, q0: np.ndarray | None) -> tuple[np.ndarray, float, int]:
        y = np.ascontiguousarray(targets.transpose(1, 2, 0))  # (13, 3, T)
        start = self.initial_guess(targets) if q0 is None else np.asarray(q0, dtype=np.float64)
        x = np.clip(start, self.low, self.high)
        x = np.ascontiguousarray(x.T)  # (11, T)
        x, f, iters = self._gauss_newton(x, y, min(self.max_iter, self.stage_iter))
        if q0 is None and self.second_start:
            # A second start: the thumb unopposed (first actuator at its lower limit, the others mid-range) in every
            # frame, polished the same way; each frame then takes the configuration of one start or the other along
            # the cheapest path (exact over those 2^T choices). The thumb's targets are often unreachable, and the
            # compromises on the two sides of its opposition joint are separate basins.
            x_b = x.copy()
            for cols in (c for c in self.kin.finger_actuators if len(c) >= 3):
                x_b[cols] = (0.5 * (self.low[cols] + self.high[cols]))[:, None]
                x_b[cols[0]] = self.low[cols[0]]
            x_b, _, _ = self._gauss_newton(x_b, y, min(self.max_iter, self.alt_iter))
            x = self._combine([x, x_b], y)
            _, n, _ = self._residuals_cf(x, y, False)
            f = self._fval(x, n)
        # Gauss-Newton is local: a stretch of frames whose thumb sits on the other branch only creeps over one
        # frame per iteration (the smoothness term holds it). A discrete move re-chooses the thumb's branch for
        # every frame at once, exactly minimising the thumb's part of the objective over a candidate set that
        # includes the current values; Gauss-Newton then polishes.
        for round_ in range(3):
            x_try = self._thumb_branch_move(x, y)
            _, n_try, _ = self._residuals_cf(x_try, y, False)
            f_try = self._fval(x_try, n_try)
            moved = f_try < f * (1.0 - self.tol)
            if moved:
                x, f = x_try, f_try
            log.debug("branch move %d: %s, f %.9g", round_, "taken" if moved else "no gain", f)
            if iters >= self.max_iter or (not moved and round_ > 0):
                break
            if not moved:  # no branch to fix: finish with Gauss-Newton alone
                x, f, more = self._gauss_newton(x, y, self.max_iter - iters)
                iters += more
                break
            budget = self.max_iter - iters if round_ == 2 else min(self.stage_iter, self.max_iter - iters)
            x, f, more = self._gauss_newton(x, y, budget)
            iters += more
        return np.ascontiguousarray(x.T), f, iters

    def _combine(self, xs: list[np.ndarray], y: np.ndarray) -> np.ndarray:
        """Per frame, one of the candidate trajectories xs (each (11, T)) along the cheapest path."""
        cands = np.stack(xs)  # (K, 11, T)
        unary = np.stack([self._frame_cost(self._residuals_cf(c, y, False)[1]) + self._prior_cost(c) for c in cands],
                         axis=1)  # (T, K)
        diff = cands[:, None, :, 1:] - cands[None, :, :, :-1]  # (K_next, K_prev, 11, T-1)
        pair = self.smooth_weight * np.einsum("lkjt,lkjt->tkl", diff, diff)
        best = _min_marginal_path(unary, pair)
        return np.ascontiguousarray(cands[best, :, np.arange(cands.shape[2])].T)

    def _thumb_branch_move(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """x (11, T) -> x with the multi-branch fingers' actuators re-chosen per frame by the cheapest path."""
        T = x.shape[1]
        x = x.copy()
        trees_all = self._init_grid()
        for f, trees in enumerate(trees_all):
            if len(trees) == 1:
                continue
            cols = self.kin.finger_actuators[f]
            tips, _ = self.kin._fk_cf(x.T, False)  # (5, 3, T)
            # candidates: the current values, and for the weighted least-squares tip position of all keyvectors
            # involving this finger given the other (current) tips, one per region of its joint space
            want = self._tip_target(f, y, tips)
            cands = [x[cols].T]
            for tree, grid in trees:
                c, _ = self._refine_finger(f, grid[tree.query(want, workers=1)[1]], want, iters=6)
                cands.append(c)
            cands = np.stack(cands)  # (K, T, n_f)
            k = cands.shape[0]
            unary = np.empty((T, k))
            ct = np.zeros((J.NUM_JOINTS, T))
            for i in range(k):
                ct[cols] = cands[i].T
                tip, _ = self.kin._finger_cf(f, ct, False)
                tips_i = tips.copy()
                tips_i[f] = tip
                v = np.tensordot(_TIP_SIGN, tips_i, axes=(1, 0)) + (_SIGN[:, 0, None] * self.robot_palm)[:, :, None]
                unary[:, i] = self._frame_cost(np.linalg.norm(y - v, axis=1))
            diff = cands[:, None, 1:] - cands[None, :, :-1]
            pair = self.smooth_weight * np.einsum("lktj,lktj->tkl", diff, diff)
            best = _min_marginal_path(unary, pair)
            x[cols] = cands[best, np.arange(T)].T
        return x

    def _tip_target(self, f: int, y: np.ndarray, tips: np.ndarray) -> np.ndarray:
        """Weighted least-squares position (T, 3) of tip f from every keyvector involving it, other tips fixed.

        Args:
            y: (13, 3, T) targets; tips: (5, 3, T) current tips.
        """
        num = np.zeros((3, y.shape[2]))
        den = 0.0
        for i in range(NUM_KEYVECTORS):
            sign = _TIP_SIGN[i, f]
            if sign == 0 or self.weights[i] == 0:
                continue
            other = _HEAD[i] if sign < 0 else _TAIL[i]  # the keyvector's other end
            p_other = self.robot_palm[:, None] if other == _PALM else tips[other - 1]
            num += self.weights[i] * (p_other + sign * y[i])
            den += self.weights[i]
        return (num / den).T if den > 0 else (self.robot_palm[:, None] + y[f]).T

    def _gauss_newton(self, x: np.ndarray, y: np.ndarray, max_iter: int) -> tuple[np.ndarray, float, int]:
        """Projected Gauss-Newton from x (11, T) on targets y (13, 3, T); returns x, f, iterations."""
        T = x.shape[1]
        lo, hi = self.low[:, None], self.high[:, None]
        nj = J.NUM_JOINTS
        ws2 = 2.0 * self.smooth_weight
        deg = np.full(T, 2.0)
        deg[0] = deg[-1] = 1.0
        if T == 1:
            deg[0] = 0.0
        cols = self.kin.finger_actuators
        # each finger's actuators are a contiguous block of the joint table: slice views instead of fancy indexing
        sl = [slice(c[0], c[-1] + 1) if list(c) == list(range(c[0], c[-1] + 1)) else np.array(c) for c in cols]
        pairs = [(a, b) for a in range(5) for b in range(a, 5) if a == b or np.any(_TIP_SIGN[:, a] * _TIP_SIGN[:, b])]
        delta = self.huber_delta
        prior_m, prior_x = self._prior if self._prior is not None else (None, None)
        r, n, jacs = self._residuals_cf(x, y, True)
        f = self._fval(x, n)
        it = 0
        for it in range(1, max_iter + 1):
            u = np.where(n <= delta, 1.0, delta / np.maximum(n, 1e-300))
            wu = self.weights[:, None] * u  # (13, T)
            # gradient: -sum_i W_i J_vi^T r_i + 2 w_s L x
            e = np.einsum("kp,kt,kdt->pdt", _TIP_SIGN, wu, r)  # (5, 3, T)
            g = np.zeros((nj, T))
            for p in range(5):
                g[cols[p]] -= np.einsum("dat,dt->at", jacs[p], e[p])
            if T > 1:
                dx = np.diff(x, axis=1)
                g[:, :-1] -= ws2 * dx
                g[:, 1:] += ws2 * dx
            if prior_m is not None:
                g += 2.0 * prior_m @ (x - prior_x)
            # per-frame Gauss-Newton blocks (11, 11, T), Huber by IRLS weights
            cw = np.einsum("kp,kq,kt->pqt", _TIP_SIGN, _TIP_SIGN, wu)  # (5, 5, T)
            H = np.zeros((nj, nj, T))
            for a, b in pairs:
                blk = cw[a, b] * np.einsum("dit,djt->ijt", jacs[a], jacs[b])
                H[sl[a], sl[b]] += blk
                if a != b:
                    H[sl[b], sl[a]] += blk.transpose(1, 0, 2)
            # Projected Newton (Bertsekas 1982): variables within eps of a bound whose gradient points outwards
            # take a diagonally scaled gradient step (the projection then puts them on the bound); the rest take
            # the Newton step of their block. A finite eps matters: with eps ~ 0, a variable a hair from its bound
            # is treated as free, the projection cuts its step, and the iteration crawls.
            if prior_m is not None:
                H += 2.0 * prior_m[:, :, None]
            diag = np.einsum("iit->it", H) + ws2 * deg
            eps = np.minimum(self.active_eps, np.abs(x - np.clip(x - g / (diag + 1e-12), lo, hi)))
            active = ((x <= lo + eps) & (g > 0)) | ((x >= hi - eps) & (g < 0))
            free = ~active
            # lower banded storage, as (nj + 1, T, nj): row k holds entries (t, b + k) x (t, b) of each frame's
            # block, i.e. its k-th subdiagonal; row nj the smoothness coupling (t + 1, b) x (t, b)
            ab3 = np.zeros((nj + 1, T, nj))
            free_t = free.T  # (T, nj)
            for k in range(1, nj):
                both_free = free_t[:, k:] & free_t[:, : nj - k]
                ab3[k, :, : nj - k] = np.diagonal(H, offset=-k, axis1=0, axis2=1) * both_free
            ab3[0] = (diag * (1.0 + 1e-6) + 1e-12).T
            if T > 1:
                ab3[nj, :-1] = -ws2 * (free[:, :-1] & free[:, 1:]).T
            ab = ab3.reshape(nj + 1, T * nj)
            step = solveh_banded(ab, -g.T.reshape(-1), lower=True, check_finite=False).reshape(T, nj).T
            alpha, accepted = 1.0, False
            for trial in range(12):
                x_new = np.clip(x + alpha * step, lo, hi)
                # the full step is nearly always taken: evaluate it with the Jacobian the next iteration needs
                r_new, n_new, jacs_new = self._residuals_cf(x_new, y, trial == 0)
                f_new = self._fval(x_new, n_new)
                if f_new <= f + 1e-4 * float(np.sum(g * (x_new - x))):
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                break
            decrease = f - f_new
            log.debug("iteration %d: f %.9g -> %.9g, step %.3g, %d active", it, f, f_new, alpha, int(active.sum()))
            x, f, r, n = x_new, f_new, r_new, n_new
            jacs = jacs_new if jacs_new is not None else self._residuals_cf(x, y, True)[2]
            if decrease <= self.tol * f or f <= 1e-14 * T:
                break
        return x, f, it

    # ------------------------------------------------------------------ public entry point
    def retarget(self, keypoints: np.ndarray) -> RetargetResult:
        """Retarget a recording.

        Args:
            keypoints: (T, 21, 3) metres, MANO order (:data:`vqace.data.recording.MANO_NAMES`), right-hand chirality,
                any world frame (the wrist may move).

        Returns:
            :class:`RetargetResult` with q (T, 11) in actuator space.
        """
        kp = self._check_keypoints(keypoints)
        s = self.calibrate_scale(kp) if self.scale is None else float(self.scale)
        targets = self.target_vectors(kp, s)
        angles = self.target_angles(kp) if self.angle_weight > 0 else None
        q, f, iters = self.solve(targets, angles=angles)
        n = np.linalg.norm(targets - self.robot_vectors(q), axis=-1) * 1000.0  # (T, 13) mm
        per_frame = n.mean(axis=1)
        log.info("retargeted %d frames: scale %.4f, %d iterations, error mean %.2f mm max %.2f mm",
                 kp.shape[0], s, iters, per_frame.mean(), n.max())  # fmt: skip
        return RetargetResult(
            q=q,
            scale=s,
            err_mean_mm=float(per_frame.mean()),
            err_max_mm=float(n.max()),
            objective=f,
            per_frame_err_mm=per_frame,
            iterations=iters,
        )


# ------------------------------------------------------------------------------------------ fidelity measures
#: MANO chains per finger (FINGERS order), wrist first: the bend angles at the joints in between are summed.
FLEXION_CHAINS: tuple[tuple[int, ...], ...] = ((0, 1, 2, 3, 4), (0, 5, 6, 7, 8), (0, 9, 10, 11, 12),
                                               (0, 13, 14, 15, 16), (0, 17, 18, 19, 20))  # fmt: skip
#: A finger whose human flexion varies by less than this (rad, peak to peak) gets no correlation (None).
MIN_FLEXION_RANGE = float(np.deg2rad(1.0))
#: A joint counts as sitting at a limit when within this (rad) of it.
LIMIT_TOL = 0.01


def human_flexion(keypoints: np.ndarray) -> np.ndarray:
    """Summed flexion of each human finger: the sum of the bend angles at its joints.

    The bend at a joint is the angle between the segment arriving at it and the one leaving it (0 = straight):
    CMC/MCP, PIP and DIP for a finger (wrist -> MCP is the first segment), CMC, MCP and IP for the thumb.

    Args:
        keypoints: (T, 21, 3) MANO order.

    Returns:
        (T, 5) radians, FINGERS order.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    out = np.zeros((kp.shape[0], len(FLEXION_CHAINS)))
    for f, chain in enumerate(FLEXION_CHAINS):
        seg = _unit(np.diff(kp[:, list(chain)], axis=1))  # (T, 4, 3)
        cos = np.clip(np.sum(seg[:, 1:] * seg[:, :-1], axis=-1), -1.0, 1.0)  # (T, 3)
        out[:, f] = np.nansum(np.arccos(cos), axis=1)
    return out


def robot_flexion(q: np.ndarray) -> np.ndarray:
    """Summed flexion of each robot finger: the sum of its actuated joints' total bend (a rolling joint bends the
    finger by twice its command, :data:`vqace.hand.joints.TOTAL_ANGLE_FACTOR`).

    Args:
        q: (T, 11) actuator space.

    Returns:
        (T, 5) radians, FINGERS order.
    """
    total = J.to_total_angle(np.asarray(q, dtype=np.float64))
    return np.stack([total[:, [j.finger == f for j in J.JOINTS]].sum(axis=1) for f in J.FINGERS], axis=1)


def flexion_correlations(human: np.ndarray, robot: np.ndarray) -> dict[str, float | None]:
    """Retargeting fidelity per finger: Pearson r between the human's and the robot's summed flexion.

    Args:
        human: (T, 5) from :func:`human_flexion`.
        robot: (T, 5) from :func:`robot_flexion`, same frames.

    Returns:
        ``{finger: r}`` in FINGERS order; None for a finger whose human flexion varies by less than
        :data:`MIN_FLEXION_RANGE` (1 degree) peak to peak; 0.0 where the robot's finger does not move at all.
    """
    human, robot = np.asarray(human, dtype=np.float64), np.asarray(robot, dtype=np.float64)
    out: dict[str, float | None] = {}
    for f, name in enumerate(J.FINGERS):
        h, r = human[:, f], robot[:, f]
        if h.size < 2 or np.ptp(h) < MIN_FLEXION_RANGE:
            out[name] = None
        elif np.ptp(r) == 0.0:
            out[name] = 0.0
        else:
            out[name] = float(np.corrcoef(h, r)[0, 1])
    return out


def joints_at_limit(q: np.ndarray, low: np.ndarray, high: np.ndarray, tol: float = LIMIT_TOL) -> np.ndarray:
    """(11,) fraction of frames each joint of q (T, 11) sits within ``tol`` of its lower or upper limit."""
    q = np.asarray(q, dtype=np.float64)
    return np.mean((q <= np.asarray(low) + tol) | (q >= np.asarray(high) - tol), axis=0)


#: A retargeted recording whose mean keyvector error exceeds this (mm) gets a warning: the hand did not follow.
#: The 12 real Leap Motion clips give 14-27 mm; a sweep of finger spreading (which the hand has no joint for) 33.
WARN_ERROR_MM = 25.0
#: ... as does one with at least this many joints at a limit most of the time and an error above WARN_LIMITS_ERROR_MM.
WARN_LIMIT_JOINTS = 6
WARN_LIMITS_ERROR_MM = 15.0


def follow_warning(q: np.ndarray, low: np.ndarray, high: np.ndarray, err_mean_mm: float) -> str | None:
    """A warning when retargeting could not follow the motion, or None.

    It fires when the mean keyvector error exceeds :data:`WARN_ERROR_MM`, or when at least
    :data:`WARN_LIMIT_JOINTS` joints sit at a limit in most frames and the error exceeds
    :data:`WARN_LIMITS_ERROR_MM` (an open hand sits at the flexion limits with a small error: no warning), and names
    the joints at a limit in most frames.

    Args:
        q: (T, 11) retargeted joints; low, high: (11,) their limits; err_mean_mm: the mean keyvector error.
    """
    frac = joints_at_limit(q, low, high)
    stuck = [i for i in np.argsort(-frac, kind="stable") if frac[i] > 0.5]
    if not (err_mean_mm > WARN_ERROR_MM or (len(stuck) >= WARN_LIMIT_JOINTS and err_mean_mm > WARN_LIMITS_ERROR_MM)):
        return None
    where = (", ".join(f"{J.JOINT_NAMES[i]} ({100 * frac[i]:.0f} %)" for i in stuck) if stuck
             else "none of the joints")  # fmt: skip
    return (f"the hand cannot follow this motion well (mean keyvector error {err_mean_mm:.1f} mm); at a limit in most "
            f"frames: {where}. Motion outside the hand's joints (e.g. spreading the fingers, which it has no joint "
            f"for) or a mis-detected skeleton or units?")
