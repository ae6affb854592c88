"""Compare VQ-ACE with baseline codecs at an equal bit budget on the same held-out episodes.

    python recipes/eval_tokenizer.py                                   # demo dataset, trains the variants (small)
    python recipes/eval_tokenizer.py --checkpoint outputs/tokenizer/model   # reuse a trained model and its split
    python recipes/eval_tokenizer.py --dataset outputs/glove --output-dir outputs/eval_glove --steps 800
    python recipes/eval_tokenizer.py --seeds 0 1 2 --val-sources grab.json.lz pinch.json.lz   # mean ± std, named split

Rows, all at 10 bits per 1-s chunk (5 tokens x 2 bits for VQ-ACE) except where noted:
VQ-ACE (conditional), VQ-ACE unconditional, VQ-ACE with one codebook per token position, k-means on chunks
relative to q_t (1024 centroids, or n_train/2 when there are fewer than 2048 training windows), PCA with uniformly
quantised coefficients, a FAST-style DCT truncation, the continuous VAE (not bit-limited; reported beside) and
"hold q_t" (predict no motion, 0 bits). Every codec is fitted on the training episodes and scored on every window
of the validation episodes: the split comes from the
``--checkpoint``'s training record when one is given, else from ``--val-sources`` (the episodes converted from
those files), else a fresh episode split (seed ``--split-seed``) that the trained variants share. Variants without
a checkpoint are trained here with the training recipe's code, once per ``--seeds`` value; the seeded baselines
(k-means, PCA, DCT candidate search) are refitted per seed too, and every row reports the mean ± sample std over the
seeds, with the ratio to "hold q_t" on the same windows.

Writes ``results.md``, ``results.json`` and ``trajectories.png`` (true vs reconstructed joints over the first
seconds of a validation episode, each chunk decoded from the true q_t at its start) into ``--output-dir``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
from tqdm import tqdm

from vqace.cli import main_wrapper
from vqace.demo import DEFAULT_DATASET
from vqace.errors import CompatibilityError, InputError
from vqace.hand import joints as J
from vqace.policies.baselines import DCTCodec, HoldCodec, KMeansCodec, PCACodec
from vqace.policies.vqace import VQACETokenizer
from vqace.policies.vqace.data import CHUNK_FROM, ChunkWindows, load_frames, split_episodes
from vqace.policies.vqace.reference import split_by_sources
from vqace.policies.vqace.training import PRESETS, TrainConfig, chunk_errors, train

PROG = "eval_tokenizer"
VARIANTS = {  # name -> (TrainConfig fields, checkpoint flag)
    "VQ-ACE": ({"conditional": True, "quantizer": "ema_vq"}, "checkpoint"),
    "VQ-ACE unconditional": ({"conditional": False, "quantizer": "ema_vq"}, "unconditional_checkpoint"),
    "VQ-ACE per-token codebooks": ({"conditional": True, "quantizer": "ema_vq",
                                    "model": {"codebook_per_token": True}}, "per_token_checkpoint"),
    "VQ-ACE continuous (VAE)": ({"conditional": True, "quantizer": "vae"}, "vae_checkpoint"),
    # the options of the shipped reference tokenizers (recipes/train_reference.py): causal encoder, residual decoding
    "VQ-ACE causal + residual": ({"conditional": True, "quantizer": "ema_vq",
                                  "model": {"encoder_causal": True, "decode_residual": True}}, "prior_checkpoint"),
}


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--dataset", default=DEFAULT_DATASET, help="LeRobot dataset root or hub repo id")
    p.add_argument("--output-dir", type=Path, default=Path("outputs/eval"))
    p.add_argument("--checkpoint", help="trained conditional VQ-ACE (folder or hub id); its split is used")
    p.add_argument("--unconditional-checkpoint", help="trained unconditional VQ-ACE")
    p.add_argument("--per-token-checkpoint", help="trained VQ-ACE with one codebook per token position")
    p.add_argument("--vae-checkpoint", help="trained continuous VAE variant")
    p.add_argument("--prior-checkpoint", help="trained VQ-ACE with a causal encoder and residual decoding")
    p.add_argument("--preset", default="small", choices=sorted(PRESETS), help="for variants trained here")
    p.add_argument("--steps", type=int, help="training steps of variants trained here (default: the preset's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seeds", type=int, nargs="+", default=[0],
                   help="seeds of the variants and baselines fitted here; rows give mean ± std over them")
    p.add_argument("--val-sources", nargs="+", metavar="FILE",
                   help="validation episodes = those converted from these file names (meta/vqace.json)")
    p.add_argument("--split-seed", type=int, default=0)
    p.add_argument("--chunk-from", choices=CHUNK_FROM, default="action",
                   help="target chunks from the action column or the next states (recipes/train_tokenizer.py's flag)")
    p.add_argument("--val-fraction", type=float, default=0.25)
    p.add_argument("--bits", type=int, default=10, help="bits per chunk of the PCA / DCT baselines")
    p.add_argument("--kmeans-centroids", type=int, default=1024)
    p.add_argument("--plot-seconds", type=float, default=4.0)
    p.add_argument("--skip-variants", nargs="*", default=[], choices=sorted(VARIANTS), metavar="NAME",
                   help="VQ-ACE variants to leave out")
    return p.parse_args(argv)


class TokenizerCodec:
    """A trained tokenizer seen through the codec interface of :mod:`vqace.policies.baselines`."""

    def __init__(self, name: str, model: VQACETokenizer):
        self.name, self.model = name, model.eval()
        self.bits = model.config.bits_per_chunk

    def encode(self, q, chunks):
        return torch.cat([self.model.encode(qb, cb) for qb, cb in zip(q.split(1024), chunks.split(1024))])

    def decode(self, q, codes):
        return torch.cat([self.model.decode(qb, cb) for qb, cb in zip(q.split(1024), codes.split(1024))])

    def describe(self) -> str:
        c = self.model.config
        if not c.is_discrete:
            return f"{c.num_tokens} continuous latents of dim {c.latent_dim} (not bit-limited)"
        books = ", one codebook per token" if c.codebook_per_token else ""
        return (f"{c.num_tokens} tokens x log2({c.codebook_size}) bits{books}, {c.n_layers} layers, "
                f"d_model {c.d_model}")


def checkpoint_record(path: str) -> dict:
    """The ``training.json`` a trained model folder carries (empty when it has none)."""
    record = Path(path) / "training.json"
    return json.loads(record.read_text()) if record.is_file() else {}


def checkpoint_split(path: str) -> dict | None:
    return checkpoint_record(path).get("split")


def resolve_split(args, table) -> tuple[dict, str]:
    for _, flag in VARIANTS.values():
        path = getattr(args, flag)
        if path and (split := checkpoint_split(path)):
            return {"train": sorted(split["train"]), "val": sorted(split["val"])}, f"from {path}"
    if args.val_sources:
        if not Path(table.source).is_dir():
            raise InputError(f"--val-sources: {table.source} is not a local vqace dataset folder")
        split = split_by_sources(table.source, args.val_sources)
        return split, f"held-out files {sorted(args.val_sources)}"
    train_eps, val_eps = split_episodes(table.episodes, args.val_fraction, args.split_seed)
    return {"train": train_eps, "val": val_eps}, f"episode split, seed {args.split_seed}"


def load_variant(path: str, split: dict, table, chunk_from: str = "action") -> VQACETokenizer:
    model = VQACETokenizer.from_pretrained(path, expected_joint_names=list(J.JOINT_NAMES))
    record = checkpoint_record(path)
    own = record.get("split")
    if own is not None and (sorted(own["train"]), sorted(own["val"])) != (split["train"], split["val"]):
        raise CompatibilityError(f"{path}: trained on split {own}, but this evaluation uses {split}: "
                                 "every codec must be scored on the same held-out episodes")
    trained_from = record.get("train_config", {}).get("chunk_from", "action")
    if trained_from != chunk_from:
        raise CompatibilityError(f"{path}: trained with chunk_from={trained_from!r}, but this evaluation scores "
                                 f"chunks from {chunk_from!r}: give --chunk-from {trained_from}")
    model.check_compatible(J.JOINT_NAMES, fps=table.fps, where=table.source)
    return model


def plot_trajectories(path: Path, table, split: dict, recons: dict, seconds: float) -> None:
    """True vs reconstructed joints over the first ``seconds`` of the first validation episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = split["val"][0]
    lo = table.ep_from[ep]
    n_chunks = max(1, min(int(seconds * table.fps) // 50, (table.episode_length(ep) - 1) // 50))
    starts = lo + 50 * torch.arange(n_chunks)
    t_idx = (starts[:, None] + torch.arange(50)).flatten()  # target frames of the consecutive chunks
    truth = table.action[t_idx]  # (n_chunks * 50, 11)
    time_s = (t_idx - lo + 1).double() / table.fps
    fig, axes = plt.subplots(4, 3, figsize=(15, 11), sharex=True)
    for j, ax in enumerate(axes.flat):
        if j >= J.NUM_JOINTS:
            ax.axis("off")
            continue
        ax.plot(time_s, truth[:, j], color="black", lw=2.2, label="true")
        for name, fn in recons.items():
            ax.plot(time_s, fn(starts)[:, j], lw=1.1, label=name)
        for s in range(1, n_chunks):
            ax.axvline(s * 50 / table.fps, color="grey", lw=0.5, ls=":")
        ax.set_title(J.JOINT_NAMES[j], fontsize=9)
        ax.set_ylabel("rad", fontsize=8)
    axes.flat[J.NUM_JOINTS - 1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{table.source}: validation episode {ep}, chunks of 1 s decoded from the true q_t at each start")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _pm(mean: float, std: float | None, fmt: str) -> str:
    return format(mean, fmt) if std is None else f"{format(mean, fmt)} ± {format(std, fmt)}"


def markdown_table(rows: list[dict], header: str) -> str:
    lines = [header, "", "| method | bits / chunk | val L1 (rad) | ratio to hold | max error (rad) | "
             "distinct codes on val | notes |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        bits = "continuous" if r["bits"] is None else f"{r['bits']:.3g}"
        distinct = "-" if r["distinct_codes"] is None else _pm(r["distinct_codes"], r["distinct_codes_std"], ".0f")
        lines.append(f"| {r['method']} | {bits} | {_pm(r['l1'], r['l1_std'], '.4f')} | "
                     f"{_pm(r['ratio_to_hold'], r['ratio_std'], '.3f')} | {r['max_err']:.3f} | {distinct} | "
                     f"{r['notes']} |")
    return "\n".join(lines) + "\n"


def _aggregate(per_seed: list[dict], seeds: list[int]) -> dict:
    """One row from the same method's rows of every seed: means, sample stds (None for one seed), per-seed values."""
    first = per_seed[0]
    n = len(per_seed)

    def stat(key):
        vals = [r[key] for r in per_seed]
        if any(v is None for v in vals):
            return None, None
        t = torch.tensor(vals, dtype=torch.float64)
        return float(t.mean()), (float(t.std()) if n > 1 else None)

    l1, l1_std = stat("l1")
    ratio, ratio_std = stat("ratio_to_hold")
    distinct, distinct_std = stat("distinct_codes")
    max_err, _ = stat("max_err")
    per_joint = {j: sum(r["per_joint_l1"][j] for r in per_seed) / n for j in first["per_joint_l1"]}
    return {"method": first["method"], "bits": first["bits"], "l1": l1, "l1_std": l1_std, "ratio_to_hold": ratio,
            "ratio_std": ratio_std, "max_err": max_err, "distinct_codes": distinct, "distinct_codes_std": distinct_std,
            "per_joint_l1": per_joint, "notes": first["notes"], "seeds": seeds,
            "per_seed": [{"seed": s, "l1": r["l1"], "distinct_codes": r["distinct_codes"]}
                         for s, r in zip(seeds, per_seed)]}


@main_wrapper(PROG)
def main(argv=None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    table = load_frames(args.dataset, chunk_from=args.chunk_from)
    split, split_note = resolve_split(args, table)
    train_w, val_w = ChunkWindows(table, split["train"]), ChunkWindows(table, split["val"])
    if len(val_w) == 0 or len(train_w) < 2:
        raise InputError(f"{table.source}: too few windows ({len(train_w)} train, {len(val_w)} val) to evaluate")
    q_tr, c_tr = train_w.gather(torch.arange(len(train_w)))
    q_va, c_va = val_w.gather(torch.arange(len(val_w)))
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)

    seeds = list(dict.fromkeys(args.seeds))
    todo = [v for v in VARIANTS if v not in args.skip_variants]
    given = [VARIANTS[v][1] for v in todo if getattr(args, VARIANTS[v][1])]
    if given and len(seeds) > 1:
        raise InputError(f"--{given[0].replace('_', '-')}: a trained model is one seed; give one --seeds value")
    hold_l1 = chunk_errors(q_va[:, None].expand_as(c_va), c_va)["l1"]
    per_seed_rows: dict[str, list[dict]] = {}
    first_codecs: dict[str, object] = {}
    for seed in tqdm(seeds, desc="seeds", unit="seed", disable=len(seeds) == 1):
        codecs: dict[str, object] = {}
        for name in tqdm(todo, desc="VQ-ACE variants", unit="model", leave=False):
            fields, flag = VARIANTS[name]
            path = getattr(args, flag)
            if path:
                model = load_variant(path, split, table, args.chunk_from)
            else:
                slug = name.lower().replace(" + ", "_").replace(" ", "_")
                slug = slug.replace("(", "").replace(")", "").replace("-", "")
                slug = slug if len(seeds) == 1 else f"{slug}_s{seed}"
                cfg = TrainConfig(dataset=table.source, output_dir=str(out / "models" / slug), preset=args.preset,
                                  steps=args.steps, device=args.device, seed=seed, checkpoint_every=0,
                                  chunk_from=args.chunk_from, **fields)
                model = train(cfg, split=split, table=table).model.cpu()
            codecs[name] = TokenizerCodec(name, model)
        baselines = [KMeansCodec(args.kmeans_centroids, seed=seed), PCACodec(args.bits, seed=seed),
                     DCTCodec(args.bits, joint_names=J.JOINT_NAMES, seed=seed), HoldCodec()]
        for codec in tqdm(baselines, desc="baselines", unit="codec", leave=False):
            codecs[codec.name] = codec.fit(q_tr, c_tr)
        for name, codec in codecs.items():
            codes = codec.encode(q_va, c_va)
            e = chunk_errors(codec.decode(q_va, codes), c_va)
            bits = None if math.isinf(codec.bits) else float(codec.bits)
            # how many different codes the validation chunks use: a codec that spends 10 bits but maps everything
            # to a few codes is really a smaller codec
            if codes.dtype.is_floating_point:
                distinct = None
            else:
                distinct = int(torch.unique(codes, dim=0).shape[0]) if codes.shape[1] else 1
            per_seed_rows.setdefault(name, []).append(
                {"method": name, "bits": bits, "l1": e["l1"], "ratio_to_hold": e["l1"] / hold_l1,
                 "max_err": e["max_err"], "distinct_codes": distinct, "per_joint_l1": e["per_joint_l1"],
                 "notes": codec.describe()})
        if not first_codecs:
            first_codecs = codecs
    rows = [_aggregate(r, seeds) for r in per_seed_rows.values()]
    codecs = first_codecs

    def chunk_recon(codec):
        def fn(starts):
            q, c = table.state[starts], table.action[starts[:, None] + torch.arange(50)]
            return codec.decode(q, codec.encode(q, c)).reshape(-1, J.NUM_JOINTS)
        return fn

    plot_names = [n for n in codecs if n != "hold q_t"]
    plot_trajectories(out / "trajectories.png", table, split, {n: chunk_recon(codecs[n]) for n in plot_names},
                      args.plot_seconds)
    header = (f"Dataset `{table.source}`: {len(table.episodes)} episodes, train {split['train']} "
              f"({len(train_w)} windows), validation {split['val']} ({len(val_w)} windows, every window), "
              f"split: {split_note}; seeds {seeds}" + (" (mean ± sample std)." if len(seeds) > 1 else "."))
    md = markdown_table(rows, header)
    (out / "results.md").write_text(md)
    (out / "results.json").write_text(json.dumps({"dataset": table.source, "split": split, "split_source": split_note,
                                                  "seeds": seeds, "hold_l1": hold_l1,
                                                  "train_windows": len(train_w), "val_windows": len(val_w),
                                                  "rows": rows}, indent=2) + "\n")  # fmt: skip
    print(md)
    print(f"wrote {out}/results.md, results.json, trajectories.png in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
