"""Train the reference tokenizers shipped in the package (``vqace.policies.vqace.REFERENCE*``), or measure the data mix.

    python recipes/train_reference.py                       # build the data, train the three variants, write them
    python recipes/train_reference.py --install             # ... and copy them into vqace/policies/vqace/reference/
    python recipes/train_reference.py --mix-sweep 0 2 4 8 --seeds 0 1 2   # held-out ratio to hold vs synthetic minutes

Data: every real hand-tracking recording at hand, i.e. the 12 Leap Motion BVH clips of
``SHARED/data/glove/leapmotion_jaanga`` (github.com/jaanga/gestification, ``cookbook/jest-play/bvh-samples``) and the
13 Leap Motion JSON recordings of ``SHARED/data/glove/leapmotion_leapjs`` (github.com/leapmotion/leapjs-playback,
``recorder/recordings``, and leapjs-plugins ``main/transform/finger-tap-54fps.json.lz``), plus ``--synthetic-minutes``
of synthetic stand-in motion (:mod:`vqace.data.synthetic`, 30-s recordings, seeds 1000, 1001, ...). The split is by
file: the files in :data:`HELD_OUT` (3 BVH clips and 3 JSON recordings, drawn once with ``numpy.random.default_rng(0)``
from the sorted file names before any model was trained; listed in ``vqace.policies.vqace.reference``) are
the validation episodes; everything else trains.
Synthetic episodes never enter validation, so every reported ratio is on held-out *real* motion.

Writes into ``--output-dir``: ``dataset_m<M>/`` (the converted LeRobot dataset), one run folder per variant and seed,
``results.jsonl`` (one JSON line per trained model) and, with ``--install``, the three model folders into the
package with cards naming the held-out files, the ratio to hold q_t on them and the content hash.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from vqace.cli import main_wrapper
from vqace.errors import InputError
from vqace.policies.vqace.reference import HELD_OUT, NAMES, REAL_FOLDERS, split_by_sources

PROG = "train_reference"
#: Model options of the references (docs/results.md, "Tokenizer scheme comparisons"): a causal encoder, so token k
#: is the motion of steps [10k, 10k + 10) (the RL short chunk and the MPC time shift rely on it), and residual
#: decoding (q_t + decoded delta), which measured 26 % better on real motion than absolute decoding. The
#: unconditional ablation decodes absolutely: a residual on q_t would hand it the condition it is meant to lack.
PRIOR = {"encoder_causal": True, "decode_residual": True}
VARIANTS = {  # package folder name -> TrainConfig fields
    "vqace-small": {"conditional": True, "quantizer": "ema_vq", "model": PRIOR},
    "vqace-small-unconditional": {"conditional": False, "quantizer": "ema_vq", "model": {"encoder_causal": True}},
    "vqace-small-vae": {"conditional": True, "quantizer": "vae", "model": PRIOR},
}
SYNTHETIC_SECONDS = 30.0
SYNTHETIC_SEED0 = 1000


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared",
                   help="the folder holding data/glove (the real recordings)")
    p.add_argument("--output-dir", type=Path, default=Path("outputs/reference"))
    p.add_argument("--synthetic-minutes", type=float, default=0.0,
                   help="synthetic stand-in motion in the training mix (docs/results.md: the mix measurement)")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the small preset's)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="model seeds (--install takes the first)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--mix-sweep", type=float, nargs="+", metavar="MINUTES",
                   help="measure the conditional model at each synthetic amount instead of training the set")
    p.add_argument("--install", action="store_true", help="copy the trained models into the package")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    return p.parse_args(argv)


def real_files(shared: Path) -> list[Path]:
    files = []
    for folder in REAL_FOLDERS:
        d = shared / "data" / "glove" / folder
        if not d.is_dir():
            raise InputError(f"{d}: no such folder (give --shared, the folder holding data/glove)")
        found = sorted(p for p in d.iterdir() if p.suffix in (".bvh", ".lz", ".json"))
        missing = [n for n in HELD_OUT[folder] if not (d / n).is_file()]
        if missing:
            raise InputError(f"{d}: held-out files {missing} missing")
        files += found
    return files


def build_dataset(shared: Path, out: Path, synthetic_minutes: float) -> Path:
    """Convert the real recordings plus ``synthetic_minutes`` of synthetic motion into one dataset (cached)."""
    from vqace.data.convert import ConvertOptions, convert
    from vqace.data.synthetic import write_synthetic_bvh

    root = out / f"dataset_m{synthetic_minutes:g}"
    if (root / "meta" / "vqace.json").is_file():
        return root
    inputs: list[Path] = real_files(shared)
    n_synth = int(round(synthetic_minutes * 60 / SYNTHETIC_SECONDS))
    synth_dir = out / f"synthetic_m{synthetic_minutes:g}"
    for i in range(n_synth):
        path = synth_dir / f"synthetic_{SYNTHETIC_SEED0 + i}.bvh"
        if not path.is_file():
            write_synthetic_bvh(path, seconds=SYNTHETIC_SECONDS, seed=SYNTHETIC_SEED0 + i)
        inputs.append(path)
    tmp = root.with_name(root.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    convert(inputs, tmp, ConvertOptions(task="free hand motion"), progress=True)
    tmp.rename(root)
    return root


def file_split(root: Path) -> dict[str, list[int]]:
    """Episodes of the held-out files -> "val", all others (real and synthetic) -> "train"."""
    return split_by_sources(root, [name for names in HELD_OUT.values() for name in names])


def train_one(root: Path, run_dir: Path, fields: dict, seed: int, steps: int | None) -> dict:
    from vqace.policies.vqace.training import TrainConfig, train

    cfg = TrainConfig(dataset=str(root), output_dir=str(run_dir), preset="small", seed=seed, steps=steps,
                      checkpoint_every=0, **fields)
    t0 = time.perf_counter()
    result = train(cfg, split=file_split(root))
    m = result.metrics
    return {"val_l1": m.get("val_l1"), "hold_l1": m.get("hold_l1"),
            "ratio_to_hold": m["val_l1"] / m["hold_l1"], "distinct_sequences": m.get("distinct_sequences"),
            "steps": result.steps, "seconds": round(time.perf_counter() - t0, 1),
            "model_dir": str(result.model_dir)}


def install(run: dict, name: str, fields: dict, args, root: Path) -> Path:
    """Copy one trained model into the package with a card naming its data, split, ratio and content hash."""
    from vqace.policies.vqace import VQACETokenizer
    from vqace.policies.vqace.reference import REFERENCE_ROOT, content_hash

    model = VQACETokenizer.from_pretrained(run["model_dir"]).eval()
    dest = REFERENCE_ROOT / name
    tmp = REFERENCE_ROOT / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    command = (f"python recipes/train_reference.py --install --synthetic-minutes {args.synthetic_minutes:g} "
               f"--seeds {args.seeds[0]}" + (f" --steps {args.steps}" if args.steps else ""))
    held = {f: list(n) for f, n in HELD_OUT.items()}
    extra = {
        "reference": name, "command": command, "variant": fields, "seed": args.seeds[0], "steps": run["steps"],
        "dataset": f"real recordings ({', '.join(REAL_FOLDERS)}) + {args.synthetic_minutes:g} min synthetic",
        "data": {"real": [f"{f}/*" for f in REAL_FOLDERS], "synthetic_minutes": args.synthetic_minutes,
                 "held_out": held},
        "split": file_split(root),
        "metrics": {"held_out_val_l1": run["val_l1"], "held_out_hold_l1": run["hold_l1"],
                    "held_out_ratio_to_hold": run["ratio_to_hold"], "distinct_sequences": run["distinct_sequences"]},
    }
    model.save_pretrained(tmp, extra=extra)
    digest = content_hash(tmp)
    record = json.loads((tmp / "training.json").read_text())
    record["content_hash"] = f"sha256:{digest}"
    (tmp / "training.json").write_text(json.dumps(record, indent=2) + "\n")
    files = "; ".join(f"`{f}`: {', '.join(n)}" for f, n in held.items())
    card = (tmp / "README.md").read_text().rstrip("\n") + "\n\n" + "\n".join([
        "## Reference tokenizer", "",
        f"`vqace.policies.vqace.{next(k for k, v in NAMES.items() if v == name)}`, trained by `{command}` "
        "(docs/tokenizer.md, \"Reference tokenizers\").", "",
        f"Held out from training (every window scored): {files}. On them: val L1 {run['val_l1']:.4f} rad, hold "
        f"q_t {run['hold_l1']:.4f} rad, ratio to hold {run['ratio_to_hold']:.3f}"
        + (f", {run['distinct_sequences']} distinct token sequences." if run["distinct_sequences"] else "."), "",
        f"Content hash (SHA-256 of `model.safetensors`): `sha256:{digest}`.", ""])
    (tmp / "README.md").write_text(card)
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


@main_wrapper(PROG)
def main(argv=None) -> int:
    args = parse_args(argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    args.output_dir.mkdir(parents=True, exist_ok=True)
    results_path = args.output_dir / "results.jsonl"
    rows = []
    if args.mix_sweep:
        jobs = [(m, "vqace-small", s) for m in args.mix_sweep for s in args.seeds]
    else:
        jobs = [(args.synthetic_minutes, v, s) for v in args.variants for s in args.seeds]
    for minutes, name, seed in jobs:
        root = build_dataset(args.shared, args.output_dir, minutes)
        run_dir = args.output_dir / f"runs/m{minutes:g}_{name}_s{seed}"
        shutil.rmtree(run_dir, ignore_errors=True)
        row = {"synthetic_minutes": minutes, "variant": name, "seed": seed,
               **train_one(root, run_dir, VARIANTS[name], seed, args.steps)}
        rows.append(row)
        with open(results_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)
    if args.install and not args.mix_sweep:
        for name in args.variants:
            run = next(r for r in rows if r["variant"] == name and r["seed"] == args.seeds[0])
            dest = install(run, name, VARIANTS[name], args, build_dataset(args.shared, args.output_dir,
                                                                       args.synthetic_minutes))
            print(f"{PROG}: installed {name} -> {dest}", file=sys.stderr)
    summary = {}
    for r in rows:
        key = f"m{r['synthetic_minutes']:g}/{r['variant']}"
        summary.setdefault(key, []).append(r["ratio_to_hold"])
    print(json.dumps({k: {"ratio_mean": float(np.mean(v)), "ratio_std": float(np.std(v)), "n": len(v)}
                      for k, v in summary.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
