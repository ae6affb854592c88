"""How much of the 10-bit code space trained tokenizers use; prints ONE JSON line.

For each variant it trains the ``small`` preset on the demo dataset (``make demo`` stage 1, written if missing)
with the training recipe's code and reports the validation L1 (rad), the "hold q_t" L1 and
``distinct_sequences``, the number of different 5-token sequences on the held-out episodes (of 1024). Variants:

* ``init002_shared``: latent position inits at std 0.02 (before the fix), one shared codebook (the paper's).
* ``init1_shared``: the shipped inits (encoder queries and decoder latent PE ~ N(0, 1)), one shared codebook.
* ``init1_per_token``: the shipped inits, ``codebook_per_token=True``.

About 2 minutes per variant and seed on one core. Usage::

    .venv/bin/python bench/token_usage.py [--steps 1000] [--seeds 0 1] [--variants init1_shared ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

VARIANTS = {
    "init002_shared": (0.02, False),
    "init1_shared": (1.0, False),
    "init1_per_token": (1.0, True),
}


def run_variant(dataset: str, name: str, steps: int, seed: int) -> dict:
    from vqace.policies.vqace import modeling_vqace as mv
    from vqace.policies.vqace.training import TrainConfig, train

    std, per_token = VARIANTS[name]
    init = mv.VQACETokenizer.__init__

    def scaled_init(self, config, stats=None):  # the shipped init, latent position embeddings rescaled
        init(self, config, stats)
        with torch.no_grad():
            self.enc_queries.mul_(std)
            self.dec_latent_pe.mul_(std)

    mv.VQACETokenizer.__init__ = scaled_init
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = TrainConfig(dataset=dataset, output_dir=tmp, steps=steps, seed=seed, checkpoint_every=0,
                              eval_every=steps, model={"codebook_per_token": per_token})
            mt = train(cfg).metrics
    finally:
        mv.VQACETokenizer.__init__ = init
    return {"val_l1": round(mt["val_l1"], 4), "hold_l1": round(mt["hold_l1"], 4),
            "distinct_sequences": int(mt["distinct_sequences"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="outputs/demo/dataset")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from vqace.data.convert import quiet_logs

    quiet_logs(False)
    if not (Path(args.dataset) / "meta" / "info.json").is_file():
        from vqace.demo import convert_stage

        convert_stage(Path(args.dataset).parent)
    res: dict = {"steps": args.steps, "dataset": args.dataset}
    t0 = time.perf_counter()
    for name in args.variants:
        for seed in args.seeds:
            res[f"{name}_seed{seed}"] = run_variant(args.dataset, name, args.steps, seed)
            print(f"{name} seed {seed}: {res[f'{name}_seed{seed}']}", file=sys.stderr, flush=True)
    res["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
