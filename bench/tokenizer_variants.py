"""Tokenizer scheme comparisons (issue 9): model variants x seeds x datasets, one JSON line per run + a summary.

Each run trains the ``small`` preset with the training recipe's code (``TrainConfig`` / ``train``, split by episode,
``--steps`` steps) and evaluates on the held-out episodes (all their windows):

* ``val_l1``, ``hold_l1`` (predict q_t for the whole chunk), ``ratio_to_hold`` = val_l1 / hold_l1;
* ``distinct_sequences``: different 5-token sequences over the validation windows;
* ``short_l1``: the RL short chunk, ``decode(q, [k, 0, 0, 0, 0])`` over the first ``short_chunk_steps`` steps with
  k the window's encoded first token, against the truth's first steps; ``short_full_l1``: the first steps of the
  full reconstruction; ``short_hold_l1``: holding q_t over those steps.

The summary line (``"summary": true``) gives mean and std over seeds per dataset and variant. Usage::

    .venv/bin/python bench/tokenizer_variants.py --dataset demo=/tmp/demo/dataset --variants input every_layer \\
        --seeds 0 1 2 --steps 400
    .venv/bin/python bench/tokenizer_variants.py --dataset real=outputs/reference/dataset_m0 --seeds 0 1 2 \\
        --val-sources handiness.bvh hello-world.bvh indexical.bvh grab.json.lz gun.json.lz pinch.json.lz
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time

import torch

#: name -> VQACEConfig overrides on top of the small preset
VARIANTS: dict[str, dict] = {
    "input": {"position_scheme": "input"},
    "every_layer": {"position_scheme": "every_layer"},
    "every_layer_enc_causal": {"position_scheme": "every_layer", "encoder_causal": True},
    "input_enc_causal": {"position_scheme": "input", "encoder_causal": True},
    "every_layer_residual": {"position_scheme": "every_layer", "decode_residual": True},
    "input_residual": {"position_scheme": "input", "decode_residual": True},
    "input_residual_enc_causal": {"position_scheme": "input", "decode_residual": True, "encoder_causal": True},
}

METRICS = ("val_l1", "hold_l1", "ratio_to_hold", "distinct_sequences", "short_l1", "short_full_l1", "short_hold_l1")


@torch.no_grad()
def short_chunk_metrics(model, windows, batch_size: int = 1024) -> dict[str, float]:
    """L1 (rad) of the one-token short chunk, of the full decode's first steps and of hold, over ``windows``."""
    model.eval()
    n_s = model.config.short_chunk_steps
    tot = {"short_l1": 0.0, "short_full_l1": 0.0, "short_hold_l1": 0.0}
    count = 0
    for idx in torch.arange(len(windows)).split(batch_size):
        q, chunk = windows.gather(idx)
        truth = chunk[:, :n_s]
        codes = model.encode(q, chunk)
        tot["short_l1"] += float((model.decode_short(q, codes[:, 0]) - truth).abs().mean(dim=(1, 2)).sum())
        tot["short_full_l1"] += float((model.decode(q, codes, 0, n_s) - truth).abs().mean(dim=(1, 2)).sum())
        tot["short_hold_l1"] += float((q[:, None] - truth).abs().mean(dim=(1, 2)).sum())
        count += len(idx)
    return {k: v / count for k, v in tot.items()}


def run(dataset: str, table, variant: str, seed: int, steps: int, split: dict | None = None) -> dict:
    from vqace.policies.vqace.data import ChunkWindows
    from vqace.policies.vqace.training import TrainConfig, train

    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(dataset=dataset, output_dir=tmp, steps=steps, seed=seed, checkpoint_every=0,
                          eval_every=steps, model=dict(VARIANTS[variant]))
        res = train(cfg, table=table, split=split)
    mt = res.metrics
    out = {"val_l1": mt["val_l1"], "hold_l1": mt["hold_l1"], "ratio_to_hold": mt["val_l1"] / mt["hold_l1"],
           "distinct_sequences": int(mt["distinct_sequences"])}
    val_w = ChunkWindows(table, res.split["val"], res.model.config.chunk_size)
    out.update(short_chunk_metrics(res.model, val_w))
    out["seconds"] = round(res.seconds, 1)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", nargs="+", required=True, help="NAME=PATH of a LeRobot dataset (one or more)")
    ap.add_argument("--variants", nargs="+", default=["input", "every_layer"], choices=list(VARIANTS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--val-sources", nargs="+", metavar="FILE",
                    help="validate on the episodes of these source files (e.g. the references' HELD_OUT names) "
                         "instead of a random episode split")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from vqace.data.convert import quiet_logs
    from vqace.policies.vqace.data import load_frames

    quiet_logs(False)
    results: dict[tuple[str, str], list[dict]] = {}
    for spec in args.dataset:
        name, _, path = spec.partition("=")
        table = load_frames(path)
        split = None
        if args.val_sources:
            from vqace.policies.vqace.reference import split_by_sources

            split = split_by_sources(path, args.val_sources)
        for variant in args.variants:
            for seed in args.seeds:
                t0 = time.perf_counter()
                r = run(path, table, variant, seed, args.steps, split)
                r = {k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}
                results.setdefault((name, variant), []).append(r)
                print(json.dumps({"dataset": name, "variant": variant, "seed": seed, "steps": args.steps, **r}),
                      flush=True)
                print(f"{name} {variant} seed {seed}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    for (name, variant), rs in results.items():
        summ = {"summary": True, "dataset": name, "variant": variant, "seeds": len(rs), "steps": args.steps}
        for k in METRICS:
            vals = [r[k] for r in rs]
            summ[k] = round(statistics.mean(vals), 4)
            summ[k + "_std"] = round(statistics.stdev(vals), 4) if len(vals) > 1 else 0.0
        print(json.dumps(summ), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
