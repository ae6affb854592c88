"""Speed of the VQ-ACE tokenizer; prints ONE JSON line.

* ``train_windows_per_s``: paper-sized training steps (forward + backward + Adam) at batch 256.
* ``train_peak_frac``: FLOPs of one forward + backward (``torch.utils.flop_counter.FlopCounterMode``) / step time,
  as a fraction of the fp32 peak of a 2048^3 ``torch.matmul`` measured in the same run.
* ``train_speedup_vs_pure_torch_dropout``: step time with the fused CPU dropout kernels switched off (the
  pure-torch dropout of ``layer_forward``) over the step with them, interleaved in the same run.
* ``train_speedup_vs_torch_layers``: step time of the same model run through ``nn.TransformerEncoderLayer.forward``
  (``F.dropout``, ``nn.MultiheadAttention``; with the ``every_layer`` position scheme the same modules called with
  the positions on queries and keys) over ours, interleaved in the same run.
* ``decode_ratio_b{1,40,200}``: ``decode`` latency / that of a bare ``nn.TransformerEncoder`` of the same size and
  token count (inference mode both), same run.
* ``dedup_saved_frac``: share of decode time ``decode_unique`` saves on 40 MPC-like candidates (nominal tokens plus
  copies with each token flipped with probability 0.1).

Usage: ``.venv/bin/python bench/tokenizer.py [--threads 2] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from vqace import keys
from vqace.policies.vqace import VQACEConfig, VQACETokenizer, fused_dropout


def _best_time(fn, reps: int, warmup: int = 2) -> float:
    """Best of ``reps`` timings (on a shared machine other load only adds time)."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def _paired(*fns, reps: int, warmup: int = 3) -> tuple[float, ...]:
    """Best times of several functions measured interleaved: other users' load only ever adds time, so the
    minimum over many interleaved repetitions is the steadiest estimate of each on a shared machine."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(reps):
        for fn, ts in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return tuple(min(ts) for ts in times)


def matmul_peak(n: int = 2048, reps: int = 5) -> float:
    """fp32 FLOP/s of an n^3 matmul."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    t = _best_time(lambda: torch.matmul(a, b), reps, warmup=1)
    return 2 * n**3 / t


def synthetic_batch(cfg: VQACEConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(cfg.ctrlrange).T
    q = lo + (hi - lo) * torch.rand(batch, cfg.action_dim, generator=g)
    t = torch.arange(1, cfg.chunk_size + 1) / cfg.fps
    freq = 0.5 + torch.rand(batch, 1, cfg.action_dim, generator=g)
    a = q[:, None] + 0.2 * torch.sin(2 * torch.pi * freq * t[None, :, None])
    return {keys.Q: q, keys.ACTION_CHUNK: a}


class TorchLayersTokenizer(VQACETokenizer):
    """Reference: the same model run through ``nn.TransformerEncoderLayer.forward`` (F.dropout, MHA) in training."""

    @staticmethod
    def _run(stack, x, mask, rows, pos=None):
        for layer in stack.layers:
            if pos is None:
                x = layer(x, src_mask=mask)
            else:  # the authors' (DETR) layer: positions on queries and keys, through the same modules
                qk = x + pos
                att = layer.self_attn(qk, qk, x, attn_mask=mask, need_weights=False)[0]
                x = layer.norm1(x + layer.dropout1(att))
                ff = layer.linear2(layer.dropout(layer.activation(layer.linear1(x))))
                x = layer.norm2(x + layer.dropout2(ff))
        return x[:, rows[0]: rows[1]]


def _train_step(model: VQACETokenizer, data: dict):
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, fused=True)  # one kernel per tensor, not ~10 tiny ops

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss, _ = model(data)
        loss.backward()
        opt.step()

    return step


def _without_fused_dropout(step):
    """The same step with the fused dropout kernels switched off (the pure-torch dropout of layer_forward)."""
    def run() -> None:
        usable = fused_dropout.usable
        fused_dropout.usable = lambda x: False
        try:
            step()
        finally:
            fused_dropout.usable = usable

    return run


def bench_train(cfg: VQACEConfig, batch: int, reps: int) -> tuple[float, float, float, float]:
    """(seconds per training step, FLOPs of one forward + backward, step time of the torch-layers reference,
    step time with the pure-torch dropout)."""
    torch.manual_seed(0)
    model = VQACETokenizer(cfg).train()
    ref = TorchLayersTokenizer(cfg).train()
    ref.load_state_dict(model.state_dict())
    plain = VQACETokenizer(cfg).train()
    plain.load_state_dict(model.state_dict())
    data = synthetic_batch(cfg, batch)
    with FlopCounterMode(display=False) as fc:
        loss, _ = model(data)
        loss.backward()
    flops = fc.get_total_flops()
    t_ours, t_ref, t_plain = _paired(_train_step(model, data), _train_step(ref, data),
                                     _without_fused_dropout(_train_step(plain, data)), reps=reps, warmup=1)
    return t_ours, flops, t_ref, t_plain


def bench_decode(cfg: VQACEConfig, batches: tuple[int, ...], reps: int) -> dict[str, float]:
    model = VQACETokenizer(cfg).eval()
    n_tok = (1 if cfg.conditional else 0) + cfg.num_tokens + cfg.chunk_size
    layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.n_heads, cfg.dim_feedforward, cfg.dropout,
                                       batch_first=True)
    bare = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False).eval()
    out = {}
    for b in batches:
        data = synthetic_batch(cfg, b, seed=b)
        q = data[keys.Q]
        idx = torch.randint(0, cfg.codebook_size, (b, cfg.num_tokens))
        x = torch.randn(b, n_tok, cfg.d_model)
        with torch.inference_mode():
            t_dec, t_bare = _paired(lambda: model.decode(q, idx), lambda: bare(x), reps=max(15, reps * 100 // b))
        out[f"decode_ratio_b{b}"] = round(t_dec / t_bare, 3)
        out[f"decode_ms_b{b}"] = round(1e3 * t_dec, 3)
        out[f"bare_ms_b{b}"] = round(1e3 * t_bare, 3)
    return out


def mpc_candidates(cfg: VQACEConfig, n: int = 40, p: float = 0.1, seed: int = 0) -> torch.Tensor:
    """(n, m) token candidates: row 0 the nominal, the others with each token replaced by another code w.p. p."""
    g = torch.Generator().manual_seed(seed)
    nominal = torch.randint(0, cfg.codebook_size, (cfg.num_tokens,), generator=g)
    cand = nominal.repeat(n, 1)
    flip = torch.rand(n, cfg.num_tokens, generator=g) < p
    flip[0] = False
    shift = torch.randint(1, cfg.codebook_size, (n, cfg.num_tokens), generator=g)
    return torch.where(flip, (cand + shift) % cfg.codebook_size, cand)


def bench_dedup(cfg: VQACEConfig, reps: int) -> dict[str, float]:
    model = VQACETokenizer(cfg).eval()
    cand = mpc_candidates(cfg)
    q = synthetic_batch(cfg, 1)[keys.Q].expand(cand.shape[0], -1).contiguous()  # all candidates share q_t
    with torch.inference_mode():
        t_full, t_uniq = _paired(lambda: model.decode(q, cand), lambda: model.decode_unique(q, cand), reps=reps)
    return {"dedup_saved_frac": round(1 - t_uniq / t_full, 3),
            "dedup_distinct": int(torch.unique(cand, dim=0).shape[0]), "dedup_candidates": int(cand.shape[0])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (noisier)")
    ap.add_argument("--only", choices=["train", "decode", "dedup"], help="run one part only")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    reps = 3 if args.quick else 8
    cfg = VQACEConfig.paper()
    res: dict[str, float] = {}
    if args.only in (None, "train"):
        peak = matmul_peak()
        step_s, flops, ref_s, plain_s = bench_train(cfg, args.batch, reps)
        peak = max(peak, matmul_peak())  # measured again after the training steps; the better one counts
        res.update({
            "train_windows_per_s": round(args.batch / step_s, 1),
            "train_peak_frac": round(flops / step_s / peak, 3),
            "train_step_ms": round(1e3 * step_s, 1),
            "train_speedup_vs_torch_layers": round(ref_s / step_s, 3),
            "train_speedup_vs_pure_torch_dropout": round(plain_s / step_s, 3),
            "fused_dropout": fused_dropout.available(),
            "train_gflop_per_step": round(flops / 1e9, 2),
            "matmul_peak_gflops": round(peak / 1e9, 1),
        })
    if args.only in (None, "decode"):
        res.update(bench_decode(cfg, (1, 40, 200), reps))
    if args.only in (None, "dedup"):
        res.update(bench_dedup(cfg, reps * 5))
    res["threads"] = args.threads
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
