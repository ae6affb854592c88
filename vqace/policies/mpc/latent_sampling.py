"""The paper's latent-space sampling MPC (section III-C) over a VQ-ACE tokenizer, and its two ablations.

A plan is the tokens ``z`` of one action chunk plus a noise spline ``theta`` on the hand's 11 DoF; the wrist /
arm actuators keep predictive-sampling splines. The hand's controls are

    ``u(t) = decode(q_a, z)(t - t_a) + s(t; theta)``

with ``q_a`` the hand position at the plan's anchor time ``t_a``. Each iteration:

1. shift the plan to now (see *Time shift*);
2. candidate 0 is the plan; in candidates 1..N-1 each token is replaced with probability p by a uniformly drawn
   code; ``theta ~ N(theta, sigma^2)`` for a candidate whose tokens equal the plan's, ``N(0, sigma^2)`` for one
   whose tokens changed (the offset belonged to the old tokens); the other DoF's knots get predictive sampling's
   noise;
3. decode each distinct token sequence once, all in one batch (the plan's own decode is cached), and roll all
   candidates out on the planning model; the argmin of the summed cost becomes the plan.

Ablations: an unconditional tokenizer runs in the same planner (its decoder ignores ``q_a``); a VAE tokenizer's
continuous latents are explored as splines: every latent dimension is a spline with the m tokens as knots, and
candidates add ``N(0, latent_sigma^2)`` to every knot (and ``theta ~ N(theta, sigma^2)``).

Time shift (``config.time_shift``): ``slide`` (default) keeps the anchor and moves along the decoded chunk,
decoding only the window ``[t - t_a, n)`` of each new candidate, and once a whole token period ``n / m`` has passed
slides the tokens by that period and re-anchors on the current ``q_t``: by rolling them (a causal encoder's token
k stands for time ``k n / m``) or by encoding the remaining decoded chunk from ``q_t`` (any tokenizer). The
alternative ``reanchor`` re-decodes the tokens from the current ``q_t`` every iteration. docs/mpc.md says why
``slide`` is the default.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch

from vqace import keys as K
from vqace.errors import CompatibilityError, InputError
from vqace.hand import joints as J
from vqace.policies.mpc.base import SamplingPlanner
from vqace.policies.mpc.config import LatentSamplingConfig
from vqace.policies.mpc.predictive_sampling import SplinePlan

log = logging.getLogger(__name__)


def sample_tokens(nominal: np.ndarray, k: int, p: float, codebook_size: int,
                  rng: np.random.Generator) -> np.ndarray:
    """``k`` token candidates per env ``(n, k, m)``: candidate 0 = ``nominal`` ``(n, m)``; in the others every
    token is replaced with probability ``p`` by a code drawn uniformly from ``[0, codebook_size)``."""
    n, m = nominal.shape
    flip = rng.random((n, k, m)) < p
    flip[:, 0] = False
    codes = rng.integers(0, codebook_size, size=(n, k, m))
    return np.where(flip, codes, nominal[:, None, :])


def resolve_tokenizer(tokenizer, default: str = "REFERENCE"):
    """A tokenizer object, a folder / hub id, or ``None`` (the shipped ``vqace.policies.vqace.<default>``, looked up
    only now, so that this module imports while the reference models are absent)."""
    import importlib
    from pathlib import Path

    from vqace.policies import vqace as vq

    if tokenizer is None:
        tokenizer = getattr(vq, default, None)
        if tokenizer is None:
            try:
                tokenizer = getattr(importlib.import_module("vqace.policies.vqace.reference"), default, None)
            except ModuleNotFoundError:
                tokenizer = None
        if tokenizer is None:
            raise InputError(f"tokenizer: vqace.policies.vqace.{default} is not available in this checkout; "
                             "pass a tokenizer folder or hub id")
        if Path(str(tokenizer)).is_absolute() and not Path(str(tokenizer)).exists():
            raise InputError(f"tokenizer: the shipped vqace.policies.vqace.{default} ({tokenizer}) is not there; "
                             "pass a tokenizer folder or hub id")
    if isinstance(tokenizer, vq.VQACETokenizer):
        return tokenizer
    tok = vq.VQACETokenizer.from_pretrained(tokenizer)
    tok.source = str(tokenizer)
    return tok


class LatentSampling(SamplingPlanner):
    """Latent-space sampling MPC as a TorchRL policy (see :mod:`vqace.policies.mpc.base` for the interface).

    Args:
        config: a :class:`LatentSamplingConfig`.
        tokenizer: a :class:`~vqace.policies.vqace.VQACETokenizer`, a folder or hub id; ``None``:
            ``config.tokenizer``, else ``vqace.policies.vqace.<default_tokenizer>``.
        default_tokenizer: the shipped tokenizer used when neither names one (``REFERENCE``,
            ``REFERENCE_UNCONDITIONAL``, ``REFERENCE_VAE``).

    Raises:
        CompatibilityError: the tokenizer's joint names / order or fps differ from the task's hand and rate.
    """

    def __init__(self, config: LatentSamplingConfig, tokenizer=None, default_tokenizer: str = "REFERENCE") -> None:
        if not isinstance(config, LatentSamplingConfig):
            raise TypeError(f"config: expected LatentSamplingConfig, got {type(config).__name__}")
        super().__init__(config)
        tok = resolve_tokenizer(tokenizer if tokenizer is not None else config.tokenizer, default_tokenizer)
        where = getattr(tok, "source", None) or config.tokenizer or f"vqace.policies.vqace.{default_tokenizer}"
        names = [self.env.model.actuator(i).name for i in range(J.NUM_JOINTS)]
        try:
            tok.check_compatible(names, fps=config.control_hz, where=f"{config.task} env")
        except CompatibilityError as exc:
            raise CompatibilityError(f"tokenizer {where}: {exc}") from None
        self.tokenizer = tok.eval()
        tc = tok.config
        self.discrete = tc.is_discrete
        self.chunk = tc.chunk_size  # n
        self.num_tokens = tc.num_tokens  # m
        self.codebook_size = tc.codebook_size
        self.period = max(1, int(round(self.chunk / self.num_tokens)))  # control steps per token
        shift = config.token_shift
        self.token_shift = ("roll" if tc.encoder_causal else "encode") if shift == "auto" else shift
        if self.token_shift == "roll" and not self.discrete:
            self.token_shift = "encode"
        n_hand = J.NUM_JOINTS
        span = self.ctrl_high[:n_hand] - self.ctrl_low[:n_hand]
        self.theta = SplinePlan(self.horizon_steps, config.num_knots, config.interpolation, -span, span)
        self.theta_std = config.sigma * self.ctrl_half_range[:n_hand]
        self.has_other = self.nu > n_hand
        if self.has_other:
            self.other = SplinePlan(self.horizon_steps, config.other_knots, config.interpolation,
                                    self.ctrl_low[n_hand:], self.ctrl_high[n_hand:])
            self.other_std = config.other_sigma * self.ctrl_half_range[n_hand:]
        self.out_keys = self.out_keys + [K.MPC_TOKENS if self.discrete else K.MPC_LATENTS]
        self.decode_calls = 0  # batched decodes run
        self.decoded_rows = 0  # token sequences decoded
        self.decode_ms = 0.0  # wall time spent decoding

    # ------------------------------------------------------------------ tokenizer access
    def _decode(self, q: np.ndarray, z: np.ndarray, start: int) -> np.ndarray:
        """One batched decode: hand positions ``q`` ``(B, 11)``, tokens ``(B, m)`` (or latents ``(B, m, D)``)
        -> actions ``(B, n - start, 11)`` of the chunk window ``[start, n)``."""
        self.decode_calls += 1
        self.decoded_rows += len(z)
        begin = time.perf_counter()
        qt = torch.as_tensor(q, dtype=torch.float32)
        zt = torch.as_tensor(z) if self.discrete else torch.as_tensor(z, dtype=torch.float32)
        with torch.no_grad():
            out = self.tokenizer.decode(qt, zt, start_step=int(start)).double().numpy()
        self.decode_ms += (time.perf_counter() - begin) * 1e3
        return out

    def _encode(self, q: np.ndarray, chunk: np.ndarray) -> np.ndarray:
        """Tokens ``(B, m)`` (or latent means ``(B, m, D)``) of chunks ``(B, n, 11)`` from ``q`` ``(B, 11)``."""
        with torch.no_grad():
            z = self.tokenizer.encode(torch.as_tensor(q, dtype=torch.float32),
                                      torch.as_tensor(chunk, dtype=torch.float32))
        return z.numpy().astype(np.int64 if self.discrete else np.float32)

    # ------------------------------------------------------------------ plan bookkeeping
    def _allocate(self, n: int) -> None:
        m = self.num_tokens
        self.z = (np.zeros((n, m), dtype=np.int64) if self.discrete
                  else np.zeros((n, m, self.tokenizer.config.latent_dim), dtype=np.float32))
        self.anchor_q = np.zeros((n, J.NUM_JOINTS))
        self.anchor_time = np.zeros(n)
        self.decoded = np.zeros((n, self.chunk, J.NUM_JOINTS))  # steps [plan_d, n) valid
        self.plan_d = np.zeros(n, dtype=np.int64)  # the plan's position in its chunk at plan_time
        self.theta.allocate(n)
        if self.has_other:
            self.other.allocate(n)

    def _anchor(self, ids: np.ndarray, q: np.ndarray, now: np.ndarray, z: np.ndarray | None = None) -> None:
        if z is not None:
            self.z[ids] = z
        self.anchor_q[ids] = q
        self.anchor_time[ids] = now
        self.plan_d[ids] = 0

    def _start(self, ids, state, goal):
        q = self.env.hand_q_from_state(state)
        ctrl = state[:, self.env.ctrl_columns]
        # the first plan's tokens encode holding the reset controls
        hold = np.repeat(ctrl[:, None, : J.NUM_JOINTS], self.chunk, axis=1)
        self._anchor(ids, q, state[:, 0], self._encode(q, hold))
        self.decoded[ids] = self._decode(q, self.z[ids], 0)
        self.theta.hold(ids, np.zeros((len(ids), J.NUM_JOINTS)))
        if self.has_other:
            self.other.hold(ids, ctrl[:, J.NUM_JOINTS:])

    def _shift_tokens(self, ids: np.ndarray, d: np.ndarray, q: np.ndarray, now: np.ndarray) -> np.ndarray:
        """Re-anchor the plans of envs ``ids`` (at chunk positions ``d``) on ``q`` now; returns which need their
        nominal decoded again (bool ``(n,)``)."""
        cfg = self.config
        if cfg.time_shift == "reanchor":
            self._anchor(ids, q, now)
            return np.ones(len(ids), dtype=bool)
        slide = d >= self.period
        if not slide.any():
            return slide
        sid = ids[slide]
        if self.token_shift == "roll":
            periods = d[slide] // self.period
            z = self.z[sid].copy()
            for j, s in enumerate(periods):
                s = int(min(s, self.num_tokens))
                z[j] = np.concatenate([z[j, s:], np.repeat(z[j, -1:], s, axis=0)])
        else:  # encode the rest of the decoded chunk (the last step held) from q_t
            steps = np.clip(d[slide, None] + np.arange(self.chunk), 0, self.chunk - 1)  # (s, n)
            rest = np.take_along_axis(self.decoded[sid], steps[..., None], axis=1)
            z = self._encode(q[slide], rest)
        self._anchor(sid, q[slide], now[slide], z)
        return slide

    # ------------------------------------------------------------------ one iteration
    def sample_theta(self, nominal: np.ndarray, changed: np.ndarray) -> np.ndarray:
        """Noise-spline candidates ``(n, K, P, 11)`` from the plans' knots ``nominal`` ``(n, P, 11)``: candidate 0
        the plan's, the others ``N(theta, sigma^2)`` where ``changed`` ``(n, K)`` is False, ``N(0, sigma^2)``
        where the candidate's tokens differ from the plan's."""
        mean = np.where(changed[:, :, None, None], 0.0, nominal[:, None])
        return self.theta.perturb(nominal, changed.shape[1], self.theta_std, self.rng, mean=mean)

    def _iterate(self, ids, state, goal, elapsed):
        cfg, k, n = self.config, self.config.num_samples, len(ids)
        now = state[:, 0]
        q = self.env.hand_q_from_state(state)
        d = np.rint((now - self.anchor_time[ids]) / self.dt).astype(np.int64)
        redo = self._shift_tokens(ids, d, q, now)
        d = np.where(redo, 0, np.minimum(d, self.chunk - 1))
        start = int(d.min())

        # candidate tokens / latents
        nominal = self.z[ids]
        if self.discrete:
            cand = sample_tokens(nominal, k, cfg.flip_prob, self.codebook_size, self.rng)  # (n, K, m)
            changed = (cand != nominal[:, None]).any(axis=-1)  # (n, K)
        else:
            cand = nominal[:, None] + self.rng.normal(size=(n, k) + nominal.shape[1:]).astype(np.float32) \
                * np.float32(cfg.latent_sigma)
            cand[:, 0] = nominal
            changed = np.zeros((n, k), dtype=bool)
        # each distinct sequence once, in one batch; the plan's own decode is cached unless it was re-anchored
        rows_q, rows_z, where = [], [], []
        for j in range(n):
            if self.discrete:
                uniq, inverse = np.unique(cand[j], axis=0, return_inverse=True)
                inverse = inverse.reshape(-1)
            else:
                uniq, inverse = cand[j], np.arange(k)
            keep = np.ones(len(uniq), dtype=bool)
            if not redo[j]:
                keep[inverse[0]] = False  # the nominal
            index = np.full(len(uniq), -1)
            index[keep] = len(rows_z) + np.arange(int(keep.sum()))
            rows_z.extend(uniq[keep])
            rows_q.extend([self.anchor_q[ids[j]]] * int(keep.sum()))
            where.append(index[inverse])  # (K,) row of each candidate in the batch, -1: the cached nominal
        decoded = self._decode(np.array(rows_q), np.array(rows_z), start) if rows_z else None  # (B, n - start, 11)

        # hand base over the horizon: the chunk from position d on, its last step held past its end
        h = self.horizon_steps
        steps = np.minimum(d[:, None] + np.arange(h), self.chunk - 1)  # (n, H) chunk positions
        base = np.empty((n, k, h, J.NUM_JOINTS))
        for j in range(n):
            w = where[j]
            cached = w < 0
            if cached.any():
                base[j, cached] = self.decoded[ids[j], steps[j]]
            if (~cached).any():
                base[j, ~cached] = decoded[w[~cached]][:, steps[j] - start]
        theta = self.sample_theta(self.theta.shifted(ids, elapsed), changed)  # (n, K, P, 11)
        hand = base + self.theta.values(theta)
        parts = [hand]
        if self.has_other:
            other = self.other.perturb(self.other.shifted(ids, elapsed), k, self.other_std, self.rng)
            parts.append(self.other.values(other))
        controls = self.clip(np.concatenate(parts, axis=-1))  # (n, K, H, nu)
        ev = self.evaluate(state, controls, goal)
        total = ev.costs.reshape(n, k, -1).sum(axis=-1)
        best = np.argmin(total, axis=1)
        rows = np.arange(n)
        for j in range(n):
            i, b = ids[j], best[j]
            w = where[j][b]
            if w >= 0:
                self.decoded[i, start:] = decoded[w]
            self.z[i] = cand[j, b]
        self.plan_d[ids] = d
        self.theta.knots[ids] = theta[rows, best]
        if self.has_other:
            self.other.knots[ids] = other[rows, best]
        return total[rows, best] / h

    def _control(self, ids, offset):
        pos = np.minimum(self.plan_d[ids] + offset, self.chunk - 1)
        hand = self.decoded[ids, pos] + self.theta.at(ids, offset)
        if not self.has_other:
            return hand
        return np.concatenate([hand, self.other.at(ids, offset)], axis=-1)

    def _extra_outputs(self, td):
        dev = td.get(K.GOAL).device
        if self.discrete:
            td.set(K.MPC_TOKENS, torch.as_tensor(self.z.copy()).to(dev))
        else:
            td.set(K.MPC_LATENTS, torch.as_tensor(self.z.copy()).to(dev))

