"""Train the VQ-ACE tokenizer on a LeRobot dataset of 11-DoF hand trajectories.

    python recipes/train_tokenizer.py                       # small preset on outputs/demo/dataset (made if missing)
    python recipes/train_tokenizer.py --preset paper --device cuda --dataset user/glove_faive
    python recipes/train_tokenizer.py --resume              # continue the newest checkpoint of --output-dir
    python recipes/train_tokenizer.py --lr 3e-4 --lr-step-epochs 20 --lr-gamma 0.9   # lr x0.9 every 20 epochs
    torchrun --nproc_per_node 2 recipes/train_tokenizer.py  # DDP (gloo on CPU), same outputs

Writes to ``--output-dir``: ``metrics.jsonl`` (train lines every ``--log-every`` steps, validation lines every
``--eval-every``), ``split.json`` (the held-out episodes), ``checkpoints/step_*`` (exact resume) and ``model/``
(``config.json`` + ``model.safetensors`` + model card; ``VQACETokenizer.from_pretrained`` loads it).
The lr follows a StepLR stepped once per epoch (one pass over the training windows): ``lr * gamma ** (epoch // N)``.
Defaults live in ``recipes/train_tokenizer.yaml``; ``--config FILE`` reads another YAML of TrainConfig fields,
and flags given on the command line win over both.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from tqdm import tqdm

from vqace.cli import main_wrapper, read_yaml_mapping
from vqace.demo import DEFAULT_DATASET
from vqace.errors import InputError
from vqace.policies.vqace.data import CHUNK_FROM
from vqace.policies.vqace.training import PRESETS, QUANTIZER_CHOICES, TrainConfig, train

PROG = "train_tokenizer"
DEFAULTS_FILE = Path(__file__).with_suffix(".yaml")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, default=DEFAULTS_FILE, help="YAML of TrainConfig fields")
    p.add_argument("--dataset", help=f"LeRobot dataset root or hub repo id (default {DEFAULT_DATASET})")
    p.add_argument("--output-dir", help="run folder (default outputs/tokenizer)")
    p.add_argument("--preset", choices=sorted(PRESETS), help="model/loop sizes: small (CPU), paper (GPU), tiny")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch-size", type=int, help="windows per step per process")
    p.add_argument("--lr", type=float, help="Adam learning rate (paper 1e-4; small preset 1e-3)")
    p.add_argument("--lr-step-epochs", type=int, metavar="N",
                   help="multiply the lr by --lr-gamma every N epochs (passes over the training windows; paper 100)")
    p.add_argument("--lr-gamma", type=float, metavar="G", help="StepLR factor per N epochs (paper 0.95)")
    p.add_argument("--device", help="cpu, cuda, cuda:1")
    p.add_argument("--seed", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--checkpoint-every", type=int, help="0: no intermediate checkpoints")
    p.add_argument("--log-every", type=int)
    p.add_argument("--quantizer", choices=QUANTIZER_CHOICES)
    p.add_argument("--unconditional", action="store_true", help="the paper's ablation without q_t")
    p.add_argument("--codebook-per-token", action="store_true",
                   help="ema_vq: one 4-code codebook per token position instead of one shared (beyond the paper)")
    p.add_argument("--no-slowdown", action="store_true", help="switch off the 0.5-1x slow-down augmentation")
    p.add_argument("--chunk-from", choices=CHUNK_FROM,
                   help="target chunks from the dataset's action column (default; a glove dataset's action is the next "
                        "state) or from the next states (a robot dataset whose action is a commanded target)")
    p.add_argument("--q-noise-std", type=float, help="q_t noise std in rad (0 switches it off)")
    p.add_argument("--val-fraction", type=float, help="share of episodes held out for validation")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --output-dir")
    p.add_argument("--push-to-hub", metavar="REPO", help="upload the final model to this hub repo")
    p.add_argument("--stop-after", type=int, metavar="STEP",
                   help="stop after this step as if interrupted (keeps checkpoints; continue with --resume)")
    return p.parse_args(argv)


def build_config(args: argparse.Namespace) -> TrainConfig:
    fields = {}
    if args.config:
        fields = read_yaml_mapping(args.config, "TrainConfig fields")
    flags = {"dataset": args.dataset, "output_dir": args.output_dir, "preset": args.preset, "steps": args.steps,
             "batch_size": args.batch_size, "lr": args.lr,
             "lr_step_epochs": args.lr_step_epochs, "lr_gamma": args.lr_gamma, "device": args.device, "seed": args.seed,
             "eval_every": args.eval_every, "checkpoint_every": args.checkpoint_every, "log_every": args.log_every,
             "quantizer": args.quantizer, "q_noise_std": args.q_noise_std, "val_fraction": args.val_fraction,
             "chunk_from": args.chunk_from, "push_to_hub": args.push_to_hub}  # fmt: skip
    fields.update({k: v for k, v in flags.items() if v is not None})
    if args.unconditional:
        fields["conditional"] = False
    if args.codebook_per_token:
        fields["model"] = {**(fields.get("model") or {}), "codebook_per_token": True}
    if args.no_slowdown:
        fields["slowdown"] = False
    if args.resume:
        fields["resume"] = True
    return TrainConfig.from_dict(fields, where=str(args.config))


def ensure_demo_dataset(dataset: str) -> None:
    """The default dataset is the demo's: create it with the demo's conversion stage when it is missing."""
    path = Path(dataset)
    if dataset != DEFAULT_DATASET or (path / "meta" / "info.json").is_file():
        return
    if int(os.environ.get("RANK", "0")) != 0:
        raise InputError(f"{path}: missing; run once without torchrun (or `make demo`) to create it")
    print(f"{path} not found: running the demo's conversion stage to create it", file=sys.stderr)
    from vqace.demo import convert_stage  # lazy: the demo pulls in the whole data pipeline

    convert_stage(path.parent)
    if not (path / "meta" / "info.json").is_file():
        raise InputError(f"{path}: the demo's conversion stage did not create the dataset")


@main_wrapper(PROG)
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cfg = build_config(args)
    rank0 = int(os.environ.get("RANK", "0")) == 0
    if not rank0:  # under torchrun only rank 0 reports
        logging.getLogger().setLevel(logging.WARNING)
    ensure_demo_dataset(cfg.dataset)
    bar = None

    def progress(step: int, m: dict) -> None:
        nonlocal bar
        if bar is None:  # created on the first step, so dataset loading does not count as step time
            bar = tqdm(total=cfg.steps, initial=step - 1, desc="train", unit="step", dynamic_ncols=True)
        bar.n = step
        bar.set_postfix(loss=f"{m['loss']:.4f}", refresh=False)
        bar.refresh()

    result = train(cfg, progress=progress, stop_after=args.stop_after)
    if bar is not None:
        bar.close()
    if rank0 and result.model_dir is None:
        print(f"stopped after step {result.steps} of {cfg.steps}; continue with --resume "
              f"(checkpoints in {result.output_dir}/checkpoints)")
    elif rank0:
        s = result.summary()
        print(f"trained {s['steps']} steps in {s['seconds']:.0f} s ({cfg.preset} preset); data loading "
              f"{100 * s['data_frac']:.1f}% of step time")
        print(f"validation episodes {s['split']['val']}: L1 {s['val_l1']:.4f} rad, max {s['val_max_err']:.3f} rad "
              f"(hold q_t: L1 {s['hold_l1']:.4f} rad)")
        print(f"wrote {result.output_dir}/metrics.jsonl, split.json, model/ -> {s['model_dir']}")
        if cfg.push_to_hub:
            print(f"pushed to https://huggingface.co/{cfg.push_to_hub}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
