"""The VQ-ACE tokenizer: a conditional VQ autoencoder of 1 s hand-action chunks (paper section 3.B).

Encoder input ``[Linear(q_t), Linear(a_i) + sinusoidal PE (n steps), m learned query tokens]``; the m query outputs
-> Linear -> latents z (m, D). The bottleneck (EMA VQ by default, see :mod:`.quantizers`) maps each z_k to one of K
codes. Decoder input ``[Linear(q_t), Linear(z_k) + learned PE (m), n learned query tokens]``; the n query outputs ->
Linear -> actions. Both stacks are post-norm ReLU ``nn.TransformerEncoderLayer``s with a *time-based* mask: every
token has a time (q_t: -1, step i: i, latent k: 0, or with a causal encoder the end of its segment
[k n/m, (k+1) n/m) in the encoder and its start in the decoder) and token i may not attend token j when t_i < t_j. Inputs are min/max-normalised to [-1, 1] inside; the loss is L1 in radians.

Because the causal decoder's first ``s + w`` outputs never depend on later query tokens, a window decode runs the
stack on ``s + w`` queries only, which is what MPC time-shifting and the short RL chunk use.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from huggingface_hub import PyTorchModelHubMixin
import torch.nn.functional as F
from torch import Tensor, nn

from vqace import keys
from vqace.errors import CompatibilityError, ShapeError
from vqace.hand.compat import check_compatible
from vqace.policies.vqace.configuration_vqace import VQACEConfig
from vqace.policies.vqace.layers import build_stack, run_stack
from vqace.policies.vqace.quantizers import build_quantizer

logger = logging.getLogger(__name__)


def sinusoidal_embedding(n: int, dim: int) -> Tensor:
    """Fixed sinusoidal position embedding (Vaswani et al.), (n, dim)."""
    pos = torch.arange(n, dtype=torch.float32).unsqueeze(1)
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(n, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div[: dim // 2])
    return pe


def time_mask(times: Tensor) -> Tensor:
    """Additive attention mask from token times (S,) -> (S, S): -inf where t_i < t_j (i may not attend j)."""
    blocked = times.unsqueeze(1) < times.unsqueeze(0)
    return torch.zeros(blocked.shape).masked_fill(blocked, float("-inf"))


def _stats_tensor(stats: Mapping[str, Any] | None, key: str, default: np.ndarray, dim: int) -> Tensor:
    value = default if stats is None else stats.get(key)
    if value is None:
        raise CompatibilityError(f"stats: missing {key!r} (expected {{'min': ({dim},), 'max': ({dim},)}})")
    t = torch.as_tensor(np.asarray(value, dtype=np.float32).copy())
    if t.shape != (dim,):
        raise ShapeError(f"stats[{key!r}]: expected shape ({dim},), got {tuple(t.shape)}")
    return t


class VQACETokenizer(nn.Module, PyTorchModelHubMixin, library_name="vqace", license="apache-2.0",
                     pipeline_tag="robotics", tags=["robotics", "vq-ace", "action-tokenizer"]):
    """VQ-ACE: encode (q_t, a_{t+1..t+n}) into ``num_tokens`` code indices, decode them back to an action chunk.

    Args:
        config: Hyperparameters, see :class:`VQACEConfig`.
        stats: ``{"min": (action_dim,), "max": (action_dim,)}`` per-joint range (radians) from the dataset, used
            for the [-1, 1] normalisation of q_t and actions and saved in the checkpoint. ``None`` uses
            ``config.ctrlrange``.
    """

    def __init__(self, config: VQACEConfig, stats: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        if not isinstance(config, VQACEConfig):
            raise TypeError(f"config: expected VQACEConfig, got {type(config).__name__}")
        self.config = cfg = config
        n, m, d, a = cfg.chunk_size, cfg.num_tokens, cfg.d_model, cfg.action_dim
        rng = np.asarray(cfg.ctrlrange, dtype=np.float32)
        lo = _stats_tensor(stats, "min", rng[:, 0], a)
        hi = _stats_tensor(stats, "max", rng[:, 1], a)
        if bool((hi < lo).any()):
            raise CompatibilityError(f"stats: max < min for joints {torch.nonzero(hi < lo).flatten().tolist()}")
        self.register_buffer("stat_min", lo)
        self.register_buffer("stat_max", hi)
        for name in ("_half", "_mid", "_inv_half", "_neg_mid_over_half"):
            self.register_buffer(name, torch.empty(a), persistent=False)
        self.refresh_normalization()

        # encoder: [q_t | a_1..a_n | m queries] -> z
        self._every_layer = cfg.position_scheme == "every_layer"
        n_q = 1 if cfg.conditional else 0
        self.enc_q = nn.Linear(a, d) if cfg.conditional else None
        self.enc_action = nn.Linear(a, d)
        pe = sinusoidal_embedding(n, d)  # (n, d)
        if self._every_layer:  # added to q and k of every layer: the steps' PE, zero on q_t and the queries
            pe = F.pad(pe, (0, 0, n_q, m))  # (S_enc, d)
        self.register_buffer("enc_pe", pe, persistent=False)
        # The position embeddings that tell the five latent tokens apart start at N(0, 1) (nn.Embedding's
        # default, which the authors' ACT-based code uses) on both sides of the bottleneck. At GPT-style std 0.02
        # the encoder's five query outputs come out as near copies (0.6-0.9 % apart), the decoder cannot tell
        # the latents apart, and training settles on constant sequences (k, k, k, k, k): about 2 of the 10 bits
        # (docs/results.md, "Token collapse"). The decoder's 50 step queries stay at 0.02: at N(0, 1) they
        # drown the latents and nothing is learned. With positions on q and k of every layer (the authors' scheme)
        # the latent PE is no content and all learned tokens start at N(0, 1), as the authors' nn.Embeddings.
        self.enc_queries = nn.Parameter(torch.randn(m, d))  # (m, d)
        self.encoder = build_stack(cfg)
        head = cfg.latent_dim * (2 if cfg.quantizer == "vae" else 1)
        self.enc_out = nn.Linear(d, head)
        self.quantizer = build_quantizer(cfg)
        # decoder: [q_t | Linear(z_k) + PE_k | n queries] -> actions
        self.dec_q = nn.Linear(a, d) if cfg.conditional else None
        self.dec_latent = nn.Linear(cfg.latent_dim, d)
        self.dec_latent_pe = nn.Parameter(torch.randn(m, d))  # (m, d), N(0, 1) as enc_queries
        self.dec_queries = nn.Parameter(torch.randn(n, d) * (1.0 if self._every_layer else 0.02))  # (n, d)
        self.decoder = build_stack(cfg)
        self.dec_out = nn.Linear(d, a)
        if cfg.decode_residual:  # q_t + 0: an untrained residual decoder holds q_t
            nn.init.zeros_(self.dec_out.weight)
            nn.init.zeros_(self.dec_out.bias)

        # token times and the additive masks they imply (float, so the layers do not re-convert them per call)
        qt = [-1.0] * n_q
        steps = [float(i) for i in range(n)]
        if cfg.encoder_causal:
            # token k stands for its segment of the chunk, steps [k n/m, (k+1) n/m): in the encoder latent k sees
            # every step before the segment's end, in the decoder a step sees the latents whose segment has begun
            # (so the first n/m steps depend on token 0 only: the RL short chunk, MPC shifts by token periods)
            seg = n / m
            enc_lat_t = [(k + 1) * seg - 1e-3 for k in range(m)]
            dec_lat_t = [k * seg for k in range(m)]
        else:
            enc_lat_t = dec_lat_t = [0.0] * m
        enc_times = torch.tensor(qt + steps + enc_lat_t)
        dec_times = torch.tensor(qt + dec_lat_t + steps)
        self._n_prefix = len(qt) + m  # decoder tokens before the output queries
        self.register_buffer("enc_mask", time_mask(enc_times) if cfg.encoder_causal else None, persistent=False)
        self.register_buffer("dec_mask", time_mask(dec_times) if cfg.decoder_causal else None, persistent=False)

    # ------------------------------------------------------------------ normalisation
    @torch.no_grad()
    def refresh_normalization(self) -> None:
        """Recompute the derived normalisation constants from ``stat_min`` / ``stat_max`` (after loading them)."""
        # A joint that never moves in the data would divide by 0: give it a small half-range instead.
        half = ((self.stat_max - self.stat_min) / 2).clamp_min(1e-3)
        mid = (self.stat_max + self.stat_min) / 2
        self._half.copy_(half)
        self._mid.copy_(mid)
        self._inv_half.copy_(1.0 / half)
        self._neg_mid_over_half.copy_(-mid / half)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self.refresh_normalization()  # load_state_dict() of new statistics keeps the derived constants in step

    def normalize(self, x: Tensor) -> Tensor:
        """Physical (..., action_dim) -> [-1, 1] by the stored min/max."""
        return torch.addcmul(self._neg_mid_over_half, x, self._inv_half)

    def unnormalize(self, x: Tensor) -> Tensor:
        """[-1, 1] (..., action_dim) -> physical units."""
        return torch.addcmul(self._mid, x, self._half)

    @property
    def stats(self) -> dict[str, Tensor]:
        """The normalisation statistics ``{"min": (A,), "max": (A,)}``."""
        return {"min": self.stat_min.clone(), "max": self.stat_max.clone()}

    # ------------------------------------------------------------------ checks
    def _as_float(self, x: Tensor, name: str, shape: tuple) -> Tensor:
        if not isinstance(x, Tensor):
            x = torch.as_tensor(np.asarray(x))
        if x.dim() != len(shape) or any(s is not None and x.shape[i] != s for i, s in enumerate(shape)):
            want = "(" + ", ".join("B" if s is None else str(s) for s in shape) + ")"
            raise ShapeError(f"{name}: expected shape {want}, got {tuple(x.shape)}")
        return x.to(self.stat_min.dtype)

    def _check_q(self, q: Tensor | None, batch: int | None = None) -> Tensor | None:
        if not self.config.conditional:
            return None
        if q is None:
            raise ShapeError("q: required by a conditional tokenizer (config.conditional=True)")
        q = self._as_float(q, "q", (None, self.config.action_dim))
        if batch is not None and q.shape[0] != batch:
            raise ShapeError(f"q: batch size {q.shape[0]} does not match {batch}")
        return q

    def _check_indices(self, indices: Tensor, name: str = "indices", check_range: bool = True) -> Tensor:
        cfg = self.config
        if not isinstance(indices, Tensor):
            indices = torch.as_tensor(np.asarray(indices))
        if indices.dim() != 2 or indices.shape[1] != cfg.num_tokens:
            raise ShapeError(f"{name}: expected shape (B, {cfg.num_tokens}), got {tuple(indices.shape)}")
        if indices.dtype.is_floating_point or indices.dtype == torch.bool:
            raise ShapeError(f"{name}: expected integer code indices, got {indices.dtype}")
        indices = indices.long()
        if check_range and indices.numel():
            lo, hi = torch.stack(torch.aminmax(indices)).tolist()  # one sync
            if lo < 0 or hi >= cfg.codebook_size:
                raise ShapeError(f"{name}: code indices must be in [0, {cfg.codebook_size}), got [{lo}, {hi}]")
        return indices

    def _window(self, start_step: int, num_steps: int | None) -> tuple[int, int]:
        n = self.config.chunk_size
        num = n - start_step if num_steps is None else num_steps
        if not (0 <= start_step < n) or not (1 <= num <= n - start_step):
            raise ShapeError(f"start_step/num_steps: window [{start_step}, {start_step + num}) is not inside "
                             f"the chunk [0, {n})")
        return start_step, num

    # ------------------------------------------------------------------ stacks
    @staticmethod
    def _run(stack: nn.TransformerEncoder, x: Tensor, mask: Tensor | None, rows: tuple[int, int],
             pos: Tensor | None = None) -> Tensor:
        """Run a stack on x (B, S, d) (``pos`` (S, d) on q and k of every layer); returns the tokens ``rows``
        (B, R, d) of the last layer (:func:`run_stack`)."""
        return run_stack(stack, x, mask, rows, pos)

    def _encode_latents(self, qn: Tensor | None, an: Tensor) -> Tensor:
        """Normalised q (B, A) | None, actions (B, n, A) -> encoder head output (B, m, D or 2D)."""
        b = an.shape[0]
        parts = [] if qn is None else [self.enc_q(qn).unsqueeze(1)]  # (B, 1, d)
        if self.config.decode_residual:  # the motion relative to q_t, in residual units
            an = (an - qn.unsqueeze(1)) * (1.0 / self.config.residual_scale)
        act = self.enc_action(an)  # (B, n, d)
        pos = self.enc_pe if self._every_layer else None
        parts += [act if self._every_layer else act + self.enc_pe, self.enc_queries.expand(b, -1, -1)]
        x = torch.cat(parts, dim=1)  # (B, S_enc, d)
        s = x.shape[1]
        x = self._run(self.encoder, x, self.enc_mask, (s - self.config.num_tokens, s), pos)  # (B, m, d)
        return self.enc_out(x)

    def _decode_norm(self, qn: Tensor | None, z: Tensor, start: int, num: int) -> Tensor:
        """Normalised q (B, A) | None, latents (B, m, D) -> normalised actions of steps [start, start+num)."""
        b = z.shape[0]
        n_out = start + num if self.config.decoder_causal else self.config.chunk_size
        parts = [] if qn is None else [self.dec_q(qn).unsqueeze(1)]
        lat = self.dec_latent(z)  # (B, m, d)
        pos = None
        if self._every_layer:  # the latent PE on q and k of every layer, zero on q_t and the step queries
            pos = F.pad(self.dec_latent_pe, (0, 0, self._n_prefix - self.config.num_tokens, n_out))
        parts += [lat if self._every_layer else lat + self.dec_latent_pe, self.dec_queries[:n_out].expand(b, -1, -1)]
        x = torch.cat(parts, dim=1)  # (B, P + n_out, d)
        mask = self.dec_mask
        if mask is not None and n_out < self.config.chunk_size:
            s = self._n_prefix + n_out
            mask = mask[:s, :s]
        p = self._n_prefix
        x = self._run(self.decoder, x, mask, (p + start, p + start + num), pos)  # (B, num, d)
        if self.config.decode_residual:
            return qn.unsqueeze(1) + self.config.residual_scale * self.dec_out(x)  # q_t + scale * delta
        return self.dec_out(x)  # (B, num, A)

    # ------------------------------------------------------------------ training
    def _core(self, q: Tensor | None, actions: Tensor) -> tuple[Tensor, Tensor | None, dict[str, Tensor]]:
        qn = None if q is None else self.normalize(q)
        h = self._encode_latents(qn, self.normalize(actions))
        z, idx, aux = self.quantizer(h)
        pred = self.unnormalize(self._decode_norm(qn, z, 0, self.config.chunk_size))
        return pred, idx, aux

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Training objective on a batch of chunk windows.

        Args:
            batch: ``keys.Q`` (B, A) q_t in radians, ``keys.ACTION_CHUNK`` (B, n, A) target chunk in radians,
                optional ``keys.CHUNK_MASK`` (B, n) bool, True on valid steps (a window past an episode end);
                invalid steps are replaced by the last valid action before encoding and left out of the loss.

        Returns:
            ``(loss, metrics)``: loss = L1 (radians, over valid steps) + the bottleneck's weighted term
            (commitment for VQ, KL for the VAE); metrics are floats: ``loss``, ``l1``, ``commit`` or ``kl``,
            ``perplexity`` and ``usage`` (share of codes used in the batch) for discrete bottlenecks.
        """
        cfg = self.config
        actions = self._as_float(batch[keys.ACTION_CHUNK], keys.ACTION_CHUNK, (None, cfg.chunk_size, cfg.action_dim))
        q = self._check_q(batch[keys.Q] if cfg.conditional else None, actions.shape[0])
        mask = batch[keys.CHUNK_MASK] if keys.CHUNK_MASK in batch else None
        if mask is not None:
            m = self._as_float(mask, keys.CHUNK_MASK, (actions.shape[0], cfg.chunk_size)) > 0.5  # (B, n)
            # Steps past the episode end hold the last valid action (as LeRobot pads), so whatever the loader
            # put there never reaches the encoder; they are left out of the loss.
            pos = torch.arange(cfg.chunk_size, device=m.device).expand_as(m).masked_fill(~m, -1)
            pos = pos.cummax(dim=1).values.clamp_min(0)  # (B, n) index of the last valid step at or before each
            actions = actions.gather(1, pos.unsqueeze(-1).expand(-1, -1, cfg.action_dim))
        pred, _, aux = self._core(q, actions)
        err = (pred - actions).abs()  # (B, n, A)
        if mask is not None:
            w = m.unsqueeze(-1).to(err.dtype)
            l1 = (err * w).sum() / (w.sum() * cfg.action_dim).clamp_min(1.0)
        else:
            l1 = err.mean()
        loss = l1 + aux["loss"]
        metrics = {"loss": float(loss.detach()), "l1": float(l1.detach())}
        metrics.update({k: float(v.detach()) for k, v in aux.items() if k != "loss"})
        return loss, metrics

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def encode(self, q: Tensor | None, actions: Tensor) -> Tensor:
        """Chunks -> token indices.

        Args:
            q: (B, A) q_t in radians (ignored, may be None, when unconditional).
            actions: (B, n, A) chunk in radians.

        Returns:
            (B, m) int64 code indices; for the VAE the latent means (B, m, latent_dim) instead.
        """
        cfg = self.config
        actions = self._as_float(actions, "actions", (None, cfg.chunk_size, cfg.action_dim))
        q = self._check_q(q, actions.shape[0])
        h = self._encode_latents(None if q is None else self.normalize(q), self.normalize(actions))
        if cfg.quantizer == "vae":
            return h[..., : cfg.latent_dim].clone()
        if cfg.quantizer == "ema_vq":
            return self.quantizer.quantize(h)[1]
        training = self.quantizer.training
        self.quantizer.eval()  # no EMA update from an encode call
        try:
            return self.quantizer(h)[1]
        finally:
            self.quantizer.train(training)

    @torch.no_grad()
    def lookup(self, indices: Tensor) -> Tensor:
        """Token indices (B, m) -> quantised latents (B, m, latent_dim)."""
        return self._lookup(indices)

    def _lookup(self, indices: Tensor) -> Tensor:
        if self.config.quantizer != "ema_vq":  # FSQ / RVQ decode digits arithmetically: check the range first
            return self.quantizer.lookup(self._check_indices(indices))
        indices = self._check_indices(indices, check_range=False)
        try:  # F.embedding bounds-checks for free; a range check would cost a sync per call
            return self.quantizer.lookup(indices)
        except IndexError:
            self._check_indices(indices)  # raises the ShapeError naming the argument and the range
            raise

    @torch.no_grad()
    def decode(self, q: Tensor | None, indices: Tensor, start_step: int = 0,
               num_steps: int | None = None) -> Tensor:
        """Token indices -> action chunk (or a window of it) in radians.

        Args:
            q: (B, A) q_t in radians (ignored when unconditional).
            indices: (B, m) int64 codes; for the VAE, float latents (B, m, latent_dim) are accepted too.
            start_step: First step of the window.
            num_steps: Steps in the window (default: to the end of the chunk).

        Returns:
            (B, num_steps, A) actions for steps ``start_step .. start_step + num_steps - 1`` of the chunk.
        """
        if isinstance(indices, Tensor) and indices.dtype.is_floating_point:
            return self.decode_latents(q, indices, start_step, num_steps)
        if not self.config.is_discrete:
            raise ShapeError("indices: a VAE tokenizer decodes float latents (B, m, latent_dim), not code indices")
        z = self._lookup(indices)
        return self._decode_latents(q, z, start_step, num_steps)

    @torch.no_grad()
    def decode_latents(self, q: Tensor | None, z: Tensor, start_step: int = 0,
                       num_steps: int | None = None) -> Tensor:
        """Continuous latents (B, m, latent_dim) -> actions (B, num_steps, A) in radians (see :meth:`decode`)."""
        return self._decode_latents(q, z, start_step, num_steps)

    def _decode_latents(self, q: Tensor | None, z: Tensor, start_step: int, num_steps: int | None) -> Tensor:
        cfg = self.config
        z = self._as_float(z, "z", (None, cfg.num_tokens, cfg.latent_dim))
        q = self._check_q(q, z.shape[0])
        start, num = self._window(start_step, num_steps)
        out = self._decode_norm(None if q is None else self.normalize(q), z, start, num)
        return self.unnormalize(out)

    @torch.no_grad()
    def decode_unique(self, q: Tensor | None, indices: Tensor, start_step: int = 0,
                      num_steps: int | None = None) -> Tensor:
        """:meth:`decode` that evaluates each distinct (q_t, indices) row once and scatters the result back.

        MPC candidates repeat the nominal tokens often; with 40 candidates and a 0.1 flip rate most rows are
        duplicates. Same arguments and result as :meth:`decode`.
        """
        indices = self._check_indices(indices)
        q = self._check_q(q, indices.shape[0])
        rows = indices.to(torch.float32) if q is None else torch.cat([q, indices.to(q.dtype)], dim=1)
        uniq, inverse = torch.unique(rows, dim=0, return_inverse=True)
        if uniq.shape[0] == rows.shape[0]:
            return self.decode(q, indices, start_step, num_steps)
        first = torch.empty(uniq.shape[0], dtype=torch.long, device=rows.device).scatter_(
            0, inverse, torch.arange(rows.shape[0], device=rows.device))  # one representative row per distinct sequence
        out = self.decode(None if q is None else q[first], indices[first], start_step, num_steps)
        return out[inverse]

    @torch.no_grad()
    def decode_short(self, q: Tensor | None, index: Tensor, num_steps: int | None = None) -> Tensor:
        """The one-token short chunk used for RL: token 0 = ``index``, tokens 1..m-1 = code 0, first steps only.

        Args:
            q: (B, A) q_t in radians.
            index: (B,) int64 code of the first token.
            num_steps: Steps returned from the start of the chunk (default ``config.short_chunk_steps``).

        Returns:
            (B, num_steps, A) actions in radians.
        """
        if not isinstance(index, Tensor):
            index = torch.as_tensor(np.asarray(index))
        if index.dim() != 1:
            raise ShapeError(f"index: expected shape (B,), got {tuple(index.shape)}")
        indices = torch.zeros(index.shape[0], self.config.num_tokens, dtype=torch.long, device=index.device)
        indices[:, 0] = index
        return self.decode(q, indices, 0, self.config.short_chunk_steps if num_steps is None else num_steps)

    @torch.no_grad()
    def reconstruct(self, q: Tensor | None, actions: Tensor) -> Tensor:
        """The eval-mode forward reconstruction (B, n, A) of chunks (B, n, A), radians; no EMA update."""
        cfg = self.config
        actions = self._as_float(actions, "actions", (None, cfg.chunk_size, cfg.action_dim))
        q = self._check_q(q, actions.shape[0])
        training = self.training
        self.eval()
        try:
            return self._core(q, actions)[0]
        finally:
            self.train(training)

    # ------------------------------------------------------------------ compatibility
    def check_compatible(self, joint_names, *, fps: float | None = None, where: str = "dataset") -> None:
        """Raise :class:`CompatibilityError` unless ``joint_names`` (and ``fps``) match what the model was trained on.

        Args:
            joint_names: Joint names in order of the dataset or env the tokenizer is used with.
            fps: Its control rate, checked when given.
            where: Name of that dataset or env, for the message.
        """
        check_compatible({"joint_names": list(joint_names), "fps": fps}, joint_names=self.config.joint_names,
                         fps=self.config.fps, where=where, against="the tokenizer's")

    # ------------------------------------------------------------------ hub (PyTorchModelHubMixin's API)
    def save_pretrained(self, save_directory: str | Path, *, extra: dict | None = None, repo_id: str | None = None,
                        push_to_hub: bool = False, **push_to_hub_kwargs: Any) -> Any:
        """Write ``config.json`` (with ``"type": "vqace"``), ``model.safetensors``, ``README.md`` (the card) and,
        from ``extra``, ``training.json``; absolute local paths in ``extra`` are reduced to their last component.

        Args:
            save_directory: The folder (created if needed).
            extra: Training metadata (dataset, split, metrics) for ``training.json`` and the card.
            repo_id: Hub repo to push to when ``push_to_hub`` (default: the folder's name, as the mixin does).
            push_to_hub: Also upload the folder (:meth:`push_to_hub`, which takes ``push_to_hub_kwargs``).

        Returns:
            The folder's path; with ``push_to_hub=True``, :meth:`push_to_hub`'s result instead (as the mixin).
        """
        from vqace.policies.vqace import hub

        path = hub.save_pretrained(self, save_directory, extra=extra, repo_id=repo_id)
        if push_to_hub:
            return self.push_to_hub(repo_id or Path(save_directory).name, extra=extra, **push_to_hub_kwargs)
        return path

    def _save_pretrained(self, save_directory: Path) -> None:
        """The mixin's hook, for code that calls ``ModelHubMixin.save_pretrained`` generically."""
        from vqace.policies.vqace import hub

        hub.save_pretrained(self, save_directory)

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: str | Path, *, force_download: bool = False,
                        token: str | bool | None = None, cache_dir: str | Path | None = None,
                        local_files_only: bool = False, revision: str | None = None,
                        map_location: str | torch.device = "cpu", expected_joint_names=None) -> VQACETokenizer:
        """Load from a local folder or a hub repo id, in eval mode, on ``map_location``.

        Args:
            pretrained_model_name_or_path: A checkpoint folder, or a hub repo id ``"owner/name"`` (fetched with
                ``snapshot_download``, which reads the local cache when ``HF_HUB_OFFLINE=1``).
            force_download, token, cache_dir, local_files_only, revision: As ``ModelHubMixin.from_pretrained``.
            map_location: Device the model is put on (``"cpu"``, ``"cuda:0"``, a ``torch.device``).
            expected_joint_names: Raise :class:`CompatibilityError` unless the checkpoint's joints are these.

        Raises:
            InputError: One line naming the folder/file/repo: missing or corrupt files, unknown config fields,
                a ``type`` other than ``"vqace"``, a repo that cannot be fetched.
            CompatibilityError: Tensors that do not match the config; joint names differ from the expected.
        """
        from vqace.policies.vqace import hub

        return hub.from_pretrained(cls, pretrained_model_name_or_path, revision=revision, cache_dir=cache_dir,
                                   force_download=force_download, token=token, local_files_only=local_files_only,
                                   map_location=map_location, expected_joint_names=expected_joint_names)

    @classmethod
    def _from_pretrained(cls, *, model_id: str, revision: str | None, cache_dir: str | Path | None,
                         force_download: bool, local_files_only: bool, token: str | bool | None,
                         map_location: str | torch.device = "cpu", **_: Any) -> VQACETokenizer:
        """The mixin's hook, for code that calls ``ModelHubMixin.from_pretrained`` generically."""
        return cls.from_pretrained(model_id, revision=revision, cache_dir=cache_dir, force_download=force_download,
                                   token=token, local_files_only=local_files_only, map_location=map_location)

    def push_to_hub(self, repo_id: str, *, commit_message: str = "Upload VQ-ACE tokenizer",
                    private: bool | None = None, token: str | None = None, branch: str | None = None,
                    create_pr: bool | None = None, allow_patterns: list[str] | str | None = None,
                    ignore_patterns: list[str] | str | None = None, delete_patterns: list[str] | str | None = None,
                    extra: dict | None = None) -> Any:
        """Create (if needed) the model repo ``repo_id`` and upload the :meth:`save_pretrained` folder to it.

        Args as ``ModelHubMixin.push_to_hub`` (``private=None``: the hub's default; ``branch`` is created from
        ``main`` if missing; ``create_pr`` opens a pull request against it), plus ``extra`` for ``training.json``.

        Returns:
            ``HfApi.upload_folder``'s ``CommitInfo``.
        """
        from vqace.policies.vqace import hub

        return hub.push_to_hub(self, repo_id, commit_message=commit_message, private=private, token=token,
                               branch=branch, create_pr=create_pr, allow_patterns=allow_patterns,
                               ignore_patterns=ignore_patterns, delete_patterns=delete_patterns, extra=extra)
