"""Latent bottlenecks of the VQ-ACE tokenizer: EMA vector quantiser (the paper's), FSQ, residual VQ, Gaussian (VAE).

Written in the compact style of vector-quantize-pytorch: helpers, then one class per bottleneck, every option a
keyword with a default. All share one interface, so the tokenizer never branches on the kind:

* ``forward(z) -> (z_q, indices, aux)`` with ``z`` of shape (B, M, D): ``z_q`` (B, M, D) carries the
  straight-through gradient, ``indices`` (B, M) int64 in ``[0, codebook_size)`` (``None`` for the VAE), ``aux`` a
  dict of scalar tensors (``loss`` is what the tokenizer adds to its objective, already weighted). EMA statistics
  are updated only in training mode.
* ``lookup(indices) -> z_q`` for decoding, (B, M) -> (B, M, D).

We write these ourselves rather than depend on vector-quantize-pytorch: the paper's EMA VQ needs the exact dead-code
rule of the authors (replace by the farthest batch input) and a codebook of 4 codes shared by all tokens, the
decoder must export to ONNX without the library's einops/ dynamic control flow, and the three quantisers together
are about 250 lines that a reader can check against the papers.
"""

from __future__ import annotations

import math

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor, nn


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized()


def _all_reduce_(t: Tensor) -> Tensor:
    if _distributed():
        dist.all_reduce(t)
    return t


def _perplexity(counts: Tensor) -> Tensor:
    """exp(entropy) of the code-usage distribution; counts (K,) -> scalar."""
    p = counts / counts.sum().clamp_min(1e-12)
    return torch.exp(-(p * torch.log(p.clamp_min(1e-12))).sum())


class EMAVectorQuantizer(nn.Module):
    """Vector quantiser with an EMA codebook (van den Oord et al. 2017, appendix; Sonnet's ``VectorQuantizerEMA``).

    Args:
        dim: Latent dimension D.
        codebook_size: Number of codes K (shared by all M tokens).
        decay: EMA decay of cluster sizes and sums.
        eps: Laplace smoothing epsilon of the cluster sizes.
        commitment_weight: Weight of ||z - sg(z_q)||^2 in ``aux["loss"]``.
        dead_code_steps: A code unused in this many consecutive updates is replaced by the batch input farthest
            from its nearest code (0 disables).
        init_from_data: Initialise the codebook from random inputs of the first training batch.
    """

    def __init__(self, dim: int, codebook_size: int, *, decay: float = 0.99, eps: float = 1e-5,
                 commitment_weight: float = 0.1, dead_code_steps: int = 256, init_from_data: bool = True) -> None:
        super().__init__()
        self.dim, self.codebook_size = dim, codebook_size
        self.decay, self.eps = decay, eps
        self.commitment_weight = commitment_weight
        self.dead_code_steps = dead_code_steps
        embed = torch.randn(codebook_size, dim)
        self.register_buffer("embed", embed)  # (K, D) the codes
        # cluster_size starts at 1 with embed_avg = embed, so the first update is a convex step toward the data
        # (Sonnet starts at 0, which makes the first codes jump far past their inputs).
        self.register_buffer("cluster_size", torch.ones(codebook_size))  # (K,)
        self.register_buffer("embed_avg", embed.clone())  # (K, D)
        self.register_buffer("steps_unused", torch.zeros(codebook_size, dtype=torch.long))  # (K,)
        self.register_buffer("initted", torch.tensor(not init_from_data))

    # -------------------------------------------------------------- helpers
    def _nearest(self, flat: Tensor) -> tuple[Tensor, Tensor]:
        """flat (N, D) -> (indices (N,), squared distance to the nearest code (N,))."""
        # ||x||^2 - 2 x.e + ||e||^2; with K = 4 this is one tiny matmul.
        d = (flat.pow(2).sum(1, keepdim=True) - 2 * flat @ self.embed.t() + self.embed.pow(2).sum(1))
        dist_min, idx = d.min(dim=1)
        return idx, dist_min

    @torch.no_grad()
    def _init_from(self, flat: Tensor) -> None:
        pick = torch.randint(0, flat.shape[0], (self.codebook_size,), device=flat.device)
        if flat.shape[0] >= self.codebook_size:
            pick = torch.randperm(flat.shape[0], device=flat.device)[: self.codebook_size]
        self.embed.copy_(flat[pick])
        if _distributed():
            dist.broadcast(self.embed, 0)
        self.embed_avg.copy_(self.embed)
        self.cluster_size.fill_(1.0)
        self.initted.fill_(True)

    @torch.no_grad()
    def ema_update(self, flat: Tensor, idx: Tensor, dist_min: Tensor) -> Tensor:
        """One EMA step from inputs ``flat`` (N, D) assigned to codes ``idx`` (N,); returns batch counts (K,).

        Moves each used code toward the mean of its inputs, then replaces codes that stayed unused for
        ``dead_code_steps`` updates by the inputs farthest from their nearest code.
        """
        onehot = F.one_hot(idx, self.codebook_size).type(flat.dtype)  # (N, K)
        counts = _all_reduce_(onehot.sum(0))  # (K,)
        sums = _all_reduce_(onehot.t() @ flat)  # (K, D)
        self.cluster_size.mul_(self.decay).add_(counts, alpha=1 - self.decay)
        self.embed_avg.mul_(self.decay).add_(sums, alpha=1 - self.decay)
        n = self.cluster_size.sum()
        smoothed = (self.cluster_size + self.eps) / (n + self.codebook_size * self.eps) * n
        self.embed.copy_(self.embed_avg / smoothed.unsqueeze(1))
        used = counts > 0
        self.steps_unused.add_(1).masked_fill_(used, 0)
        if self.dead_code_steps > 0:
            self._replace_dead(flat, dist_min)
        return counts

    @torch.no_grad()
    def _replace_dead(self, flat: Tensor, dist_min: Tensor) -> None:
        dead = torch.nonzero(self.steps_unused >= self.dead_code_steps).flatten()
        if dead.numel() == 0:
            return
        k = min(dead.numel(), flat.shape[0])
        far = torch.topk(dist_min, k).indices  # the k inputs worst served by the current codebook
        dead = dead[:k]
        self.embed[dead] = flat[far]
        if _distributed():
            dist.broadcast(self.embed, 0)
        self.embed_avg[dead] = self.embed[dead]
        self.cluster_size[dead] = 1.0
        self.steps_unused[dead] = 0

    # -------------------------------------------------------------- interface
    def quantize(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """Nearest codes without any update: z (..., D) -> (z_q (..., D), indices (...))."""
        idx, _ = self._nearest(z.reshape(-1, self.dim))
        idx = idx.view(z.shape[:-1])
        return F.embedding(idx, self.embed), idx

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """z (B, M, D) -> z_q (B, M, D) straight-through, indices (B, M), aux (commit, loss, perplexity, usage)."""
        flat = z.detach().reshape(-1, self.dim)
        if self.training and not bool(self.initted):
            self._init_from(flat)
        idx, dist_min = self._nearest(flat)
        if self.training:
            counts = self.ema_update(flat, idx, dist_min)
        else:
            counts = torch.bincount(idx, minlength=self.codebook_size).to(flat.dtype)
        idx = idx.view(z.shape[:-1])
        q = F.embedding(idx, self.embed)
        commit = F.mse_loss(z, q.detach())
        z_q = z + (q - z).detach()
        aux = {
            "commit": commit,
            "loss": self.commitment_weight * commit,
            "perplexity": _perplexity(counts),
            "usage": (counts > 0).float().mean(),
        }
        return z_q, idx, aux

    def lookup(self, indices: Tensor) -> Tensor:
        """indices (...) int64 -> codes (..., D)."""
        return F.embedding(indices, self.embed)


class PerTokenVQ(nn.Module):
    """One :class:`EMAVectorQuantizer` per token position instead of one codebook shared by all tokens.

    Token k's index still takes ``codebook_size`` values (the same bits per chunk), but the k-th codes live in
    their own codebook, fitted by EMA to the latents of position k only. With one shared codebook the five
    positions must split the latent space into the same four cells; here each position places its own four.

    Args:
        num_tokens: Token positions M.
        dim / codebook_size / **vq_kwargs: As :class:`EMAVectorQuantizer`, for every position.
    """

    def __init__(self, num_tokens: int, dim: int, codebook_size: int, **vq_kwargs) -> None:
        super().__init__()
        self.dim, self.codebook_size, self.num_tokens = dim, codebook_size, num_tokens
        self.codebooks = nn.ModuleList(EMAVectorQuantizer(dim, codebook_size, **vq_kwargs)
                                       for _ in range(num_tokens))

    @property
    def embed(self) -> Tensor:
        """(M, K, D) the codes of every position."""
        return torch.stack([vq.embed for vq in self.codebooks])

    def _check(self, z: Tensor) -> None:
        if z.shape[1] != self.num_tokens:
            raise ValueError(f"PerTokenVQ: expected {self.num_tokens} tokens, got shape {tuple(z.shape)}")

    def quantize(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """Nearest codes without any update: z (B, M, D) -> (z_q (B, M, D), indices (B, M))."""
        self._check(z)
        parts = [vq.quantize(z[:, k: k + 1]) for k, vq in enumerate(self.codebooks)]
        return torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """z (B, M, D) -> z_q (B, M, D), indices (B, M), aux (commit, loss, and the mean over positions of each
        position's code perplexity and usage)."""
        self._check(z)
        parts = [vq(z[:, k: k + 1]) for k, vq in enumerate(self.codebooks)]
        aux = {key: torch.stack([p[2][key] for p in parts]).mean() for key in parts[0][2]}
        return torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1), aux

    def lookup(self, indices: Tensor) -> Tensor:
        """indices (B, M) int64 -> codes (B, M, D), index k read from position k's codebook."""
        return torch.cat([vq.lookup(indices[:, k: k + 1]) for k, vq in enumerate(self.codebooks)], 1)


class FSQ(nn.Module):
    """Finite scalar quantisation (Mentzer et al. 2023): project to len(levels) dims, bound, round, project back.

    The implicit codebook has ``prod(levels)`` codes; no EMA state, no dead codes, no commitment loss.

    Args:
        dim: Latent dimension D of the tokenizer.
        levels: Quantisation levels per FSQ dimension.
    """

    def __init__(self, dim: int, levels: list[int]) -> None:
        super().__init__()
        self.dim = dim
        self.codebook_size = math.prod(levels)
        lv = torch.tensor(levels, dtype=torch.long)
        basis = torch.cumprod(torch.tensor([1] + list(levels[:-1]), dtype=torch.long), 0)
        self.register_buffer("levels", lv, persistent=False)
        self.register_buffer("basis", basis, persistent=False)
        self.project_in = nn.Linear(dim, len(levels))
        self.project_out = nn.Linear(len(levels), dim)

    def _bound(self, z: Tensor, eps: float = 1e-3) -> Tensor:
        half_l = (self.levels - 1) * (1 + eps) / 2
        offset = torch.where(self.levels % 2 == 0, 0.5, 0.0)
        shift = torch.atanh(offset / half_l)
        return torch.tanh(z + shift) * half_l - offset

    def _codes(self, z: Tensor) -> Tensor:
        """(..., L) -> quantised codes in [-1, 1] (..., L), straight-through rounding."""
        b = self._bound(z)
        q = b + (torch.round(b) - b).detach()
        return q / (self.levels // 2)

    def _to_indices(self, codes: Tensor) -> Tensor:
        half = self.levels // 2
        digits = torch.round(codes * half + half).long()
        return (digits * self.basis).sum(-1)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """z (B, M, D) -> z_q (B, M, D), indices (B, M), aux (loss = 0, perplexity, usage)."""
        codes = self._codes(self.project_in(z))
        idx = self._to_indices(codes.detach())
        counts = torch.bincount(idx.flatten(), minlength=self.codebook_size).float()
        aux = {"loss": z.new_zeros(()), "perplexity": _perplexity(counts), "usage": (counts > 0).float().mean()}
        return self.project_out(codes), idx, aux

    def lookup(self, indices: Tensor) -> Tensor:
        """indices (...) -> (..., D)."""
        half = self.levels // 2
        digits = (indices.unsqueeze(-1) // self.basis) % self.levels
        return self.project_out((digits - half).float() / half)


class ResidualVQ(nn.Module):
    """Residual VQ (Zeghidour et al. 2021): ``depth`` EMA quantisers, each coding the residual of the previous.

    A token's index is the mixed-radix number of its stage indices, ``sum_d i_d * k**d``, so a token still takes
    ``k ** depth`` values and downstream code (MPC token flips, RL) sees one index per token.

    Args:
        dim: Latent dimension D.
        codebook_size: Codes per token in total (``k ** depth``).
        depth: Number of stages.
        **vq_kwargs: Passed to each :class:`EMAVectorQuantizer`.
    """

    def __init__(self, dim: int, codebook_size: int, depth: int, **vq_kwargs) -> None:
        super().__init__()
        self.dim, self.codebook_size, self.depth = dim, codebook_size, depth
        self.per_stage = round(codebook_size ** (1.0 / depth))
        self.stages = nn.ModuleList(EMAVectorQuantizer(dim, self.per_stage, **vq_kwargs) for _ in range(depth))
        self.commitment_weight = vq_kwargs.get("commitment_weight", 0.1)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """z (B, M, D) -> z_q (B, M, D), indices (B, M), aux (commit, loss, perplexity, usage)."""
        residual = z.detach()
        total = torch.zeros_like(z)
        idx = torch.zeros(z.shape[:-1], dtype=torch.long, device=z.device)
        for d, stage in enumerate(self.stages):
            _, i, _ = stage(residual)
            q = stage.lookup(i)
            total = total + q
            residual = residual - q
            idx = idx + i * self.per_stage**d
        commit = F.mse_loss(z, total.detach())
        counts = torch.bincount(idx.flatten(), minlength=self.codebook_size).float()
        aux = {"commit": commit, "loss": self.commitment_weight * commit, "perplexity": _perplexity(counts),
               "usage": (counts > 0).float().mean()}
        return z + (total - z).detach(), idx, aux

    def lookup(self, indices: Tensor) -> Tensor:
        """indices (...) -> (..., D): the sum of each stage's code."""
        out = None
        for d, stage in enumerate(self.stages):
            q = stage.lookup((indices // self.per_stage**d) % self.per_stage)
            out = q if out is None else out + q
        return out


class GaussianBottleneck(nn.Module):
    """The VAE ablation: the encoder predicts (mu, logvar) per token; reparameterised sample in training.

    Args:
        dim: Latent dimension D (the encoder head outputs 2 * D).
        kl_weight: Weight of KL(q(z|x) || N(0, I)), summed over tokens and dims, averaged over the batch.
    """

    codebook_size = 0

    def __init__(self, dim: int, kl_weight: float = 1e-3) -> None:
        super().__init__()
        self.dim, self.kl_weight = dim, kl_weight

    def forward(self, params: Tensor) -> tuple[Tensor, None, dict[str, Tensor]]:
        """params (B, M, 2D) -> z (B, M, D) (mu in eval mode), None, aux (kl, loss)."""
        mu, logvar = params.chunk(2, dim=-1)
        logvar = logvar.clamp(-10.0, 10.0)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if self.training else mu
        kl = -0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(dim=(1, 2)).mean()
        return z, None, {"kl": kl, "loss": self.kl_weight * kl}

    def lookup(self, indices: Tensor) -> Tensor:  # pragma: no cover - guarded by the tokenizer
        raise TypeError("the VAE bottleneck has no codebook: pass latents (B, M, D) to decode_latents")


def build_quantizer(config) -> nn.Module:
    """The bottleneck a :class:`VQACEConfig` asks for."""
    kw = dict(decay=config.ema_decay, eps=config.laplace_eps, commitment_weight=config.commitment_weight,
              dead_code_steps=config.dead_code_steps)
    if config.quantizer == "ema_vq" and config.codebook_per_token:
        return PerTokenVQ(config.num_tokens, config.latent_dim, config.codebook_size, **kw)
    if config.quantizer == "ema_vq":
        return EMAVectorQuantizer(config.latent_dim, config.codebook_size, **kw)
    if config.quantizer == "rvq":
        return ResidualVQ(config.latent_dim, config.codebook_size, config.rvq_depth, **kw)
    if config.quantizer == "fsq":
        return FSQ(config.latent_dim, list(config.fsq_levels))
    if config.quantizer == "vae":
        return GaussianBottleneck(config.latent_dim, config.kl_weight)
    raise ValueError(f"unknown quantizer {config.quantizer!r}")
