"""Training the VQ-ACE tokenizer: one loop for a single process and for ``torchrun`` (DDP), with exact resume.

The loop, top to bottom: load the dataset columns once (:func:`~vqace.policies.vqace.data.load_frames`), split
by episode, take min/max statistics from the training episodes, build the model, Adam + StepLR, then per step:
sample window indices (a per-rank :class:`~vqace.policies.vqace.data.WindowSampler`), gather and augment them,
forward / backward / step. Every ``eval_every`` steps rank 0 evaluates the validation episodes (L1 in radians,
max error, per-joint L1, codebook perplexity and usage, and the "hold q_t" baseline) and appends a line to
``metrics.jsonl``; every ``checkpoint_every`` steps it writes a checkpoint that resumes exactly.

Exact resume: a checkpoint holds the model (``model.safetensors``: weights and every persistent buffer, the EMA
codebook included), the optimiser and scheduler state, and for **every rank** the torch / numpy / python RNG
states, the augmentation generator and the sampler position. ``resume=True`` restores all of it and truncates
``metrics.jsonl`` to the checkpoint's step, so an interrupted run writes the same loss values as a straight run.

DDP: each rank samples a disjoint share of every epoch's windows; gradients are averaged by
:class:`torch.nn.parallel.DistributedDataParallel`; the EMA quantiser all-reduces its statistics
(:mod:`.quantizers`), so the codebook stays identical on all ranks. Only rank 0 writes files and logs.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from vqace import keys as K
from vqace.errors import InputError
from vqace.hand import joints as J
from vqace.policies.vqace.configuration_vqace import VQACEConfig
from vqace.policies.vqace.data import (
    Augmentation,
    ChunkWindows,
    FrameTable,
    WindowSampler,
    dataset_stats,
    load_frames,
    split_episodes,
)
from vqace.policies.vqace.modeling_vqace import VQACETokenizer

log = logging.getLogger(__name__)

DEFAULT_DATASET = "outputs/demo/dataset"
METRICS_FILE = "metrics.jsonl"
SPLIT_FILE = "split.json"
STATE_FILE = "training_state.pt"
MODEL_DIR = "model"
CHECKPOINT_DIR = "checkpoints"

#: Presets: model config factory + loop defaults. "small" trains in minutes on 2 CPU cores (lr 1e-3, ten times
#: the paper's, so a short run converges); "paper" is the paper's model and batch (a GPU job); "tiny" is for tests.
#: The learning rate follows StepLR(lr_step_epochs, lr_gamma) stepped once per EPOCH (one pass over the training
#: windows, :func:`steps_per_epoch`), as the authors do; each preset's schedule keeps learning for its whole length:
#:   paper: the authors' StepLR(100 epochs, 0.95). 10k steps of 3072 windows over the demo's ~8.7k training windows
#:          are ~3.3k epochs, lr 1e-4 -> 1.8e-5 at the end (the authors' 400 epochs end at 0.95^3 of the start).
#:   small: StepLR(10 epochs, 0.9). 1000 steps of 256 over the demo data are ~29 epochs, lr 1e-3 -> 8.1e-4: about
#:          the authors' whole-run decay (0.81), compressed into a run 14x shorter in epochs.
#:   tiny:  StepLR(1 epoch, 0.9), so the few-epoch test runs cross schedule boundaries.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"model": {}, "steps": 10000, "batch_size": 3072, "lr": 1e-4, "lr_step_epochs": 100, "lr_gamma": 0.95,
              "eval_every": 500, "checkpoint_every": 1000},
    "small": {"model": {"n_layers": 2, "n_heads": 2, "d_model": 32, "dim_feedforward": 64, "dropout": 0.0,
                        "latent_dim": 8, "dead_code_steps": 32},
              "steps": 1000, "batch_size": 256, "lr": 1e-3, "lr_step_epochs": 10, "lr_gamma": 0.9,
              "eval_every": 250, "checkpoint_every": 500},
    "tiny": {"model": {"n_layers": 1, "n_heads": 2, "d_model": 16, "dim_feedforward": 32, "dropout": 0.0,
                       "latent_dim": 4, "dead_code_steps": 16},
             "steps": 40, "batch_size": 32, "lr": 2e-3, "lr_step_epochs": 1, "lr_gamma": 0.9,
             "eval_every": 20, "checkpoint_every": 20},
}
#: The lr schedule's floor for a warning: a run whose last lr is below this share of ``lr`` has stopped learning.
LR_FLOOR_WARN = 0.05
QUANTIZER_CHOICES = ("ema_vq", "vae", "fsq", "rvq")


@dataclass
class TrainConfig:
    """Everything a training run needs; ``None`` fields take the preset's value (see :data:`PRESETS`).

    Attributes:
        dataset: local LeRobot dataset root or hub repo id.
        output_dir: run folder (metrics.jsonl, split.json, checkpoints/, model/).
        preset: "small" (CPU minutes), "paper" (paper sizes, GPU) or "tiny" (tests).
        steps / batch_size / lr: optimisation length, windows per step per rank, Adam learning rate.
        lr_step_epochs / lr_gamma: the lr is ``lr * lr_gamma ** (epoch // lr_step_epochs)``, a StepLR stepped once
            per EPOCH, i.e. after every :func:`steps_per_epoch` optimiser steps (authors: 100 epochs, 0.95).
        eval_every / checkpoint_every / log_every: intervals in steps (checkpoint_every 0: only the final model).
        eval_windows: cap on validation windows per periodic evaluation (evenly spaced; the final one uses all).
        device: torch device ("cpu", "cuda", "cuda:1"); under torchrun a CUDA rank uses its LOCAL_RANK.
        seed: seed of model init, sampling and augmentation.
        val_fraction / split_seed: share of episodes held out, and the seed of that split.
        slowdown / q_noise_std: the paper's augmentation switches.
        quantizer / conditional: the model variant (ablations: conditional=False, quantizer="vae").
        model: extra :class:`VQACEConfig` fields over the preset's (e.g. {"codebook_size": 8}).
        resume: continue from the newest checkpoint in ``output_dir``.
        push_to_hub: hub repo id to upload the final model to.
        keep_checkpoints: how many newest checkpoints to keep.
    """

    dataset: str = DEFAULT_DATASET
    output_dir: str = "outputs/tokenizer"
    preset: str = "small"
    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    lr_step_epochs: int | None = None
    lr_gamma: float | None = None
    eval_every: int | None = None
    checkpoint_every: int | None = None
    log_every: int = 10
    eval_windows: int = 4096
    device: str = "cpu"
    seed: int = 0
    val_fraction: float = 0.25
    split_seed: int = 0
    slowdown: bool = True
    q_noise_std: float = 0.03
    quantizer: str = "ema_vq"
    conditional: bool = True
    model: dict[str, Any] = field(default_factory=dict)
    resume: bool = False
    push_to_hub: str | None = None
    keep_checkpoints: int = 2

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise InputError(f"TrainConfig.preset: must be one of {sorted(PRESETS)} (got {self.preset!r})")
        for name in ("steps", "batch_size", "lr", "lr_step_epochs", "lr_gamma", "eval_every", "checkpoint_every"):
            if getattr(self, name) is None:
                setattr(self, name, PRESETS[self.preset][name])
        for name in ("steps", "batch_size", "lr_step_epochs", "log_every", "eval_every", "eval_windows", "keep_checkpoints"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"TrainConfig.{name}: must be a positive integer (got {v!r})")
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 0:
            raise InputError(f"TrainConfig.checkpoint_every: must be >= 0 (got {self.checkpoint_every!r})")
        if not (isinstance(self.lr, (int, float)) and self.lr > 0 and math.isfinite(self.lr)):
            raise InputError(f"TrainConfig.lr: must be a positive number (got {self.lr!r})")
        if isinstance(self.lr_gamma, bool) or not isinstance(self.lr_gamma, (int, float)) \
                or not 0 < self.lr_gamma <= 1:
            raise InputError(f"TrainConfig.lr_gamma: must be in (0, 1] (got {self.lr_gamma!r})")
        if self.quantizer not in QUANTIZER_CHOICES:
            raise InputError(
                f"TrainConfig.quantizer: must be one of {list(QUANTIZER_CHOICES)} (got {self.quantizer!r})")
        if self.q_noise_std < 0:
            raise InputError(f"TrainConfig.q_noise_std: must be >= 0 (got {self.q_noise_std!r})")
        if not isinstance(self.model, dict):
            raise InputError(f"TrainConfig.model: must be a mapping of VQACEConfig fields (got {self.model!r})")
        self.lr = float(self.lr)
        self.lr_gamma = float(self.lr_gamma)
        self.model_config()  # fail now, naming the field, if an override is wrong

    def model_config(self, fps: float = 50.0) -> VQACEConfig:
        """The :class:`VQACEConfig` of this run (preset sizes + variant + overrides)."""
        fields = dict(PRESETS[self.preset]["model"])
        if self.quantizer == "vae":
            fields["latent_dim"] = 6  # the paper's continuous ablation: 5 tokens of dim 6
        fields.update(quantizer=self.quantizer, conditional=self.conditional, fps=float(fps))
        fields.update(self.model)
        return VQACEConfig.from_dict(fields, where="TrainConfig.model")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "TrainConfig") -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        if "lr_step" in data:
            raise InputError(f"{where}: field 'lr_step' (StepLR stepped every optimiser step) is gone; use "
                             "'lr_step_epochs' (StepLR stepped once per epoch)")
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{where}: unknown field {unknown[0]!r} (known: {sorted(known)})")
        return cls(**data)


# ---------------------------------------------------------------------------------------------- evaluation
def chunk_errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, Any]:
    """Reconstruction errors of chunks, radians.

    Args:
        pred: (N, T, 11) reconstructed chunks.
        target: (N, T, 11) true chunks.

    Returns:
        {"l1": mean |error|, "max_err": max |error|, "per_joint_l1": {joint name: mean |error|}}.
    """
    err = (pred.double() - target.double()).abs()
    per_joint = err.mean(dim=(0, 1))
    names = list(J.JOINT_NAMES) if err.shape[-1] == J.NUM_JOINTS else [f"j{i}" for i in range(err.shape[-1])]
    return {"l1": float(err.mean()), "max_err": float(err.max()),
            "per_joint_l1": {n: float(v) for n, v in zip(names, per_joint)}}  # fmt: skip


def eval_indices(num_windows: int, cap: int | None) -> torch.Tensor:
    """Evenly spaced window indices (at most ``cap``; all when ``cap`` is None)."""
    if cap is None or num_windows <= cap:
        return torch.arange(num_windows)
    return torch.linspace(0, num_windows - 1, cap).round().long().unique()


@torch.no_grad()
def evaluate_tokenizer(model: VQACETokenizer, windows: ChunkWindows, cap: int | None = None,
                       batch_size: int = 1024) -> dict[str, Any]:  # fmt: skip
    """Validation metrics of a tokenizer on un-augmented windows (eval mode, no EMA update).

    Returns:
        ``val_l1``, ``val_max_err``, ``per_joint_l1`` (radians), ``hold_l1`` (predict no motion), ``windows``,
        and for discrete bottlenecks ``perplexity`` (exp entropy of the code histogram over all tokens),
        ``usage`` (share of the codebook used) and ``distinct_sequences`` (different token tuples seen).
    """
    was_training = model.training
    model.eval()
    device = model.stat_min.device
    preds, targets, qs, codes = [], [], [], []
    for idx in eval_indices(len(windows), cap).split(batch_size):
        q, chunk = windows.gather(idx)
        preds.append(model.reconstruct(q.to(device), chunk.to(device)).cpu())
        if model.config.is_discrete:
            codes.append(model.encode(q.to(device), chunk.to(device)).cpu())
        targets.append(chunk)
        qs.append(q)
    model.train(was_training)
    pred, target, q = torch.cat(preds), torch.cat(targets), torch.cat(qs)
    e = chunk_errors(pred, target)
    out = {"val_l1": e["l1"], "val_max_err": e["max_err"], "per_joint_l1": e["per_joint_l1"],
           "hold_l1": chunk_errors(q[:, None].expand_as(target), target)["l1"], "windows": int(target.shape[0])}
    if codes:
        c = torch.cat(codes)  # (N, m)
        counts = torch.bincount(c.flatten(), minlength=model.config.codebook_size).double()
        p = counts / counts.sum()
        out["perplexity"] = float(torch.exp(-(p * p.clamp_min(1e-12).log()).sum()))
        out["usage"] = float((counts > 0).double().mean())
        out["distinct_sequences"] = int(torch.unique(c, dim=0).shape[0])
    return out


# ---------------------------------------------------------------------------------------------- distributed
@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device: str) -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    owns = False
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        owns = True
    return _Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), owns)


def _gather(obj: Any, d: _Dist) -> list[Any]:
    if d.world == 1:
        return [obj]
    out: list[Any] = [None] * d.world
    dist.all_gather_object(out, obj)
    return out


def _replicas_identical(model: torch.nn.Module) -> bool:
    """Whether every rank holds rank 0's exact weights and buffers (EMA codebook included). Collective."""
    mismatched = 0
    for t in model.state_dict().values():
        mine = t.detach().double().cpu()
        ref = mine.clone()
        dist.broadcast(ref, 0)
        mismatched += int(not torch.equal(ref, mine))
    flag = torch.tensor([mismatched])
    dist.all_reduce(flag)
    return int(flag) == 0


def _mean(value: float, d: _Dist) -> float:
    if d.world == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t) / d.world


# ---------------------------------------------------------------------------------------------- rng state
def _rng_state(aug_gen: torch.Generator) -> dict[str, Any]:
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *np_state[2:]],
        "python": random.getstate(),
        "augment": aug_gen.get_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def _set_rng_state(state: dict[str, Any], aug_gen: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), *rest))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    aug_gen.set_state(state["augment"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"])


# ---------------------------------------------------------------------------------------------- lr schedule
def steps_per_epoch(num_windows: int, batch_size: int, world: int = 1) -> int:
    """Optimiser steps of one epoch (one pass over ``num_windows`` training windows at ``batch_size`` per rank)."""
    return max(1, math.ceil(num_windows / (batch_size * world)))


def lr_at(cfg: TrainConfig, step: int, epoch_steps: int) -> float:
    """Learning rate of optimiser step ``step + 1`` (``step`` steps done): ``lr * gamma ** (epoch // N)``.

    Args:
        cfg: the run (``lr``, ``lr_step_epochs`` = N, ``lr_gamma``).
        step: optimiser steps already taken.
        epoch_steps: :func:`steps_per_epoch` of the run.
    """
    return cfg.lr * cfg.lr_gamma ** ((step // epoch_steps) // cfg.lr_step_epochs)


# ---------------------------------------------------------------------------------------------- checkpoints
def latest_checkpoint(output_dir: str | Path) -> Path | None:
    """The newest complete checkpoint folder of a run (``checkpoints/step_XXXXXXX`` holding the state file)."""
    root = Path(output_dir) / CHECKPOINT_DIR
    done = sorted(p for p in root.glob("step_*") if (p / STATE_FILE).is_file()) if root.is_dir() else []
    return done[-1] if done else None


def _write_checkpoint(out: Path, step: int, model: VQACETokenizer, state: dict, keep: int) -> Path:
    root = out / CHECKPOINT_DIR
    final = root / f"step_{step:07d}"
    tmp = root / f".tmp_step_{step:07d}"
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp, extra={"step": step, "split": state["split"]})
    torch.save(state, tmp / STATE_FILE)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)  # a checkpoint appears complete or not at all
    for old in sorted(p for p in root.glob("step_*") if p.is_dir())[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop metrics lines written after ``step`` (by the interrupted run) before a resume appends."""
    if not path.is_file():
        return
    kept = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
    path.write_text("".join(ln + "\n" for ln in kept))


def _append(path: Path, record: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")


# ---------------------------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    """What a run produced: final validation metrics, the split, and where things were written."""

    metrics: dict[str, Any]
    split: dict[str, list[int]]
    model_dir: Path | None
    output_dir: Path
    steps: int
    seconds: float
    data_frac: float
    model: VQACETokenizer = field(repr=False, default=None)
    replicas_identical: bool | None = None

    def summary(self) -> dict[str, Any]:
        return {"val_l1": self.metrics.get("val_l1"), "val_max_err": self.metrics.get("val_max_err"),
                "hold_l1": self.metrics.get("hold_l1"), "perplexity": self.metrics.get("perplexity"),
                "usage": self.metrics.get("usage"), "distinct_sequences": self.metrics.get("distinct_sequences"),
                "steps": self.steps, "seconds": round(self.seconds, 1),
                "data_frac": round(self.data_frac, 4), "split": self.split,
                "model_dir": str(self.model_dir) if self.model_dir else None}  # fmt: skip


def train(
    cfg: TrainConfig,
    *,
    split: dict[str, list[int]] | None = None,
    table: FrameTable | None = None,
    progress: Callable[[int, dict], None] | None = None,
    stop_after: int | None = None,
) -> TrainResult:
    """Train a tokenizer as ``cfg`` says; single process, or one rank of a ``torchrun`` job.

    Args:
        cfg: the run's configuration.
        split: ``{"train": [...], "val": [...]}`` episode indices to use instead of a fresh split (the eval recipe
            passes the main model's split so every variant is judged on the same held-out episodes).
        table: already loaded dataset columns (saves re-reading when several variants train in one process).
        progress: called on rank 0 after every step with (step, train metrics), e.g. to drive a tqdm bar.
        stop_after: end the loop after this step as if interrupted (tests of resume); no final model is written.

    Returns:
        :class:`TrainResult` (on every rank; only rank 0's ``model_dir`` exists).
    """
    try:
        device = torch.device(cfg.device)
    except RuntimeError:
        raise InputError(f"TrainConfig.device: {cfg.device!r} is not a torch device") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"TrainConfig.device: {cfg.device!r} asked for, but torch sees no CUDA device")
    d = _init_distributed(cfg.device)
    if device.type == "cuda" and d.world > 1:
        device = torch.device("cuda", d.local_rank)
        torch.cuda.set_device(device)
    out = Path(cfg.output_dir)
    metrics_path = out / METRICS_FILE
    t_start = time.perf_counter()

    # data: columns once, split by episode, stats from the training episodes only
    table = table if table is not None else load_frames(cfg.dataset)
    ckpt = latest_checkpoint(out) if cfg.resume else None
    if cfg.resume and ckpt is None:
        log.warning("%s: no checkpoint to resume from; starting from step 0", out)
    state = torch.load(ckpt / STATE_FILE, weights_only=False) if ckpt else None
    if state is not None:
        split = state["split"]
        if state["world_size"] != d.world:
            raise InputError(f"{ckpt}: saved by {state['world_size']} processes, resuming with {d.world}")
    if split is None:
        train_eps, val_eps = split_episodes(table.episodes, cfg.val_fraction, cfg.split_seed)
        split = {"train": train_eps, "val": val_eps}
    split = {"train": sorted(map(int, split["train"])), "val": sorted(map(int, split["val"]))}
    if set(split["train"]) & set(split["val"]):
        raise InputError(f"split: episodes {sorted(set(split['train']) & set(split['val']))} in train and val")
    mcfg = cfg.model_config(fps=table.fps)
    train_w = ChunkWindows(table, split["train"], mcfg.chunk_size)
    val_w = ChunkWindows(table, split["val"], mcfg.chunk_size)
    if len(val_w) == 0:
        raise InputError(f"{table.source}: validation episodes {split['val']} hold no {mcfg.chunk_size}-step window")
    stats = dataset_stats(table, split["train"])

    # model, optimiser, schedule: identical init on every rank (same seed), then DDP keeps them equal
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    model = VQACETokenizer(mcfg, stats=stats).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    # StepLR in EPOCHS: stepped once after every `epoch_steps` optimiser steps (the authors' unit)
    epoch_steps = steps_per_epoch(len(train_w), cfg.batch_size, d.world)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    sampler = WindowSampler(len(train_w), cfg.batch_size, cfg.seed, d.rank, d.world)
    aug = Augmentation(slowdown=cfg.slowdown, q_noise_std=cfg.q_noise_std)
    aug_gen = torch.Generator().manual_seed(cfg.seed * 7919 + d.rank + 1)
    torch.manual_seed(cfg.seed * 104729 + d.rank)  # dropout/VAE noise: a different stream per rank
    step = 0
    if state is not None:
        from safetensors.torch import load_file

        model.load_state_dict(load_file(str(ckpt / "model.safetensors")), strict=True)
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        sampler.load_state_dict(state["ranks"][d.rank]["sampler"])
        _set_rng_state(state["ranks"][d.rank]["rng"], aug_gen)
        step = int(state["step"])
        if int(state.get("epoch_steps", epoch_steps)) != epoch_steps:
            raise InputError(f"{ckpt}: an epoch was {state['epoch_steps']} steps, now {epoch_steps} (batch size or "
                             "training windows changed); resume with the same batch size and dataset")
        log.info("resumed from %s at step %d", ckpt, step)
    net = model
    if d.world > 1:
        # buffers: the EMA quantiser keeps its codebook identical on all ranks itself (all-reduced statistics)
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, forward_sync_buffers=False)

    if d.main:
        out.mkdir(parents=True, exist_ok=True)
        if state is not None:
            _truncate_metrics(metrics_path, step)
        elif metrics_path.exists():
            metrics_path.unlink()
        (out / SPLIT_FILE).write_text(json.dumps({**split, "dataset": table.source}, indent=2) + "\n")
        log.info("%d train windows (episodes %s), %d val windows (episodes %s), %d parameters, world %d",
                 len(train_w), split["train"], len(val_w), split["val"],
                 sum(p.numel() for p in model.parameters()), d.world)
        last_lr = lr_at(cfg, cfg.steps - 1, epoch_steps)
        log.info("lr %.3g, x%.3g every %d epochs of %d steps: %.1f epochs, last lr %.3g", cfg.lr, cfg.lr_gamma,
                 cfg.lr_step_epochs, epoch_steps, cfg.steps / epoch_steps, last_lr)
        if last_lr < LR_FLOOR_WARN * cfg.lr:
            log.warning("the lr schedule ends at %.2g (%.1f%% of lr %.2g) after %.0f epochs: raise lr_step_epochs or "
                        "lr_gamma to keep learning", last_lr, 100 * last_lr / cfg.lr, cfg.lr, cfg.steps / epoch_steps)

    data_s = step_s = 0.0
    n_since = 0
    last_eval: dict[str, Any] = {}
    model.train()
    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    while step < end:
        t0 = time.perf_counter()
        idx = sampler.next()
        q, chunk = train_w.gather(idx)
        q, chunk = aug(q, chunk, aug_gen)
        batch = {K.Q: q.to(device, non_blocking=True), K.ACTION_CHUNK: chunk.to(device, non_blocking=True)}
        t1 = time.perf_counter()
        loss, m = net(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        lr = opt.param_groups[0]["lr"]
        opt.step()
        step += 1
        if step % epoch_steps == 0:  # an epoch boundary crossed
            sched.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t2 = time.perf_counter()
        data_s += t1 - t0
        step_s += t2 - t0
        n_since += 1
        if step % cfg.log_every == 0 or step == cfg.steps:
            rec = {"step": step, "split": "train", **{k: _mean(v, d) for k, v in m.items()},
                   "lr": lr, "epoch": step / epoch_steps, "data_frac": data_s / max(step_s, 1e-12),
                   "windows_per_s": cfg.batch_size * d.world * n_since / max(step_s, 1e-12)}
            data_s = step_s = 0.0
            n_since = 0
            if d.main:
                _append(metrics_path, rec)
        if d.main and progress is not None:
            progress(step, m)
        if step % cfg.eval_every == 0 or step == cfg.steps:
            if d.main:
                last_eval = evaluate_tokenizer(model, val_w, None if step == cfg.steps else cfg.eval_windows)
                _append(metrics_path, {"step": step, "split": "val", **last_eval})
                log.info("step %d: val L1 %.4f rad (hold q_t %.4f), max %.3f", step, last_eval["val_l1"],
                         last_eval["hold_l1"], last_eval["val_max_err"])
        if cfg.checkpoint_every and step % cfg.checkpoint_every == 0 and step < cfg.steps:
            ranks = _gather({"sampler": sampler.state_dict(), "rng": _rng_state(aug_gen)}, d)
            if d.main:
                _write_checkpoint(out, step, model, {
                    "step": step, "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "ranks": ranks,
                    "epoch_steps": epoch_steps,
                    "world_size": d.world, "split": split, "train_config": cfg.to_dict()}, cfg.keep_checkpoints)
            if d.world > 1:
                dist.barrier()

    replicas_identical = _replicas_identical(model) if d.world > 1 else None
    if replicas_identical is False:
        log.error("DDP replicas diverged: rank weights/buffers differ from rank 0's")
    model_dir = None
    total_data_frac = float("nan")
    lines = [json.loads(ln) for ln in metrics_path.read_text().splitlines()] if d.main and metrics_path.exists() else []
    fracs = [r["data_frac"] for r in lines if r.get("split") == "train"]
    if fracs:
        total_data_frac = float(np.mean(fracs))
    if step >= cfg.steps and d.main:
        model_dir = out / MODEL_DIR
        extra = {"dataset": table.source, "split": split, "steps": step, "metrics": last_eval,
                 "train_config": cfg.to_dict(), "dataset_compat": table.compat, "world_size": d.world,
                 "replicas_identical": replicas_identical}
        model.save_pretrained(model_dir, extra=extra)
        if cfg.push_to_hub:
            model.push_to_hub(cfg.push_to_hub, extra=extra)
            log.info("pushed %s to the hub as %s", model_dir, cfg.push_to_hub)
    if d.world > 1:
        dist.barrier()
        if d.owns_group:
            dist.destroy_process_group()
    return TrainResult(metrics=last_eval, split=split, model_dir=model_dir, output_dir=out, steps=step,
                       seconds=time.perf_counter() - t_start, data_frac=total_data_frac, model=model,
                       replicas_identical=replicas_identical)


def train_stage(dataset_root: str | Path, out_dir: str | Path, *,
                progress: Callable[[int, dict], None] | None = None, **overrides: Any) -> dict[str, Any]:  # fmt: skip
    """The demo's training stage: the small preset on ``dataset_root``; returns the run's summary.

    Args:
        dataset_root: LeRobot dataset written by the conversion stage.
        out_dir: run folder (the model lands in ``out_dir/model``).
        progress: called after every step with (step, train metrics), e.g. to drive a tqdm bar.
        **overrides: :class:`TrainConfig` fields (e.g. ``steps=300``).

    Returns:
        {"val_l1", "hold_l1", "val_max_err", "perplexity", "usage", "distinct_sequences", "steps", "seconds",
        "data_frac", "split", "model_dir"}: validation L1 of the tokenizer next to the "hold q_t" baseline (predict
        no motion).
    """
    cfg = TrainConfig(**{"dataset": str(dataset_root), "output_dir": str(out_dir), "preset": "small", **overrides})
    return train(cfg, progress=progress).summary()
