"""Training the VQ-ACE tokenizer: one loop for a single process and for ``torchrun`` (DDP), with exact resume.

Stages of :func:`train`: (1) setup and split: load the dataset columns once
(:func:`~vqace.policies.vqace.data.load_frames`), split by episode, cut the windows; (2) build or resume: the model
(min/max statistics from the training episodes), Adam + a StepLR stepped once per epoch, the sampler and RNGs;
(3) the step loop: sample window indices (a per-rank :class:`~vqace.policies.vqace.data.WindowSampler`), gather
and augment them, forward / backward / step; every ``eval_every`` steps rank 0 evaluates the validation episodes
(L1 in radians, max error, per-joint L1, codebook perplexity and usage, and the "hold q_t" baseline) and appends a
line to ``metrics.jsonl``; every ``checkpoint_every`` steps it writes a checkpoint that resumes exactly; (4) save
the published model ``model/``.

Exact resume: a checkpoint holds the model (``model.safetensors``: weights and every persistent buffer, the EMA
codebook included), the optimiser and scheduler state, the epoch length, and for **every rank** the torch / numpy /
python RNG states, the augmentation generator and the sampler position, all as tensors and plain values.
``resume=True`` reads that state with ``torch.load(weights_only=True)`` (nothing is unpickled: a file holding any
other object is refused), loads the model through the hub loader (:meth:`VQACETokenizer.from_pretrained` of the
checkpoint folder), restores the rest and truncates ``metrics.jsonl`` to the checkpoint's step, so an interrupted
run writes the same loss values as a straight run.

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
import pickle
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
from vqace.demo import DEFAULT_DATASET
from vqace.errors import InputError, reject_unknown_fields
from vqace.hand import joints as J
from vqace.policies.vqace.configuration_vqace import VQACEConfig
from vqace.policies.vqace.data import (
    CHUNK_FROM,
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

METRICS_FILE = "metrics.jsonl"
SPLIT_FILE = "split.json"
STATE_FILE = "training_state.pt"
MODEL_DIR = "model"
CHECKPOINT_DIR = "checkpoints"

#: Model sizes of each preset: the :class:`VQACEConfig` factory (the one place they are defined).
MODEL_PRESETS: dict[str, Callable[..., VQACEConfig]] = {
    "paper": VQACEConfig.paper, "small": VQACEConfig.small, "tiny": VQACEConfig.tiny}
#: Loop defaults of each preset (model sizes: :data:`MODEL_PRESETS`). "small" trains in minutes on 2 CPU cores
#: (lr 1e-3, ten times the paper's, so a short run converges); "paper" is the paper's model and batch (a GPU job);
#: "tiny" is for tests.
#: The learning rate follows StepLR(lr_step_epochs, lr_gamma) stepped once per EPOCH (one pass over the training
#: windows, :func:`steps_per_epoch`), as the authors do; each preset's schedule keeps learning for its whole length:
#:   paper: the authors' StepLR(100 epochs, 0.95). 10k steps of 3072 windows over the demo's ~8.7k training windows
#:          are ~3.3k epochs, lr 1e-4 -> 1.8e-5 at the end (the authors' 400 epochs end at 0.95^3 of the start).
#:   small: StepLR(10 epochs, 0.9). 1000 steps of 256 over the demo data are ~29 epochs, lr 1e-3 -> 8.1e-4: about
#:          the authors' whole-run decay (0.81), compressed into a run 14x shorter in epochs.
#:   tiny:  StepLR(1 epoch, 0.9), so the few-epoch test runs cross schedule boundaries.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"steps": 10000, "batch_size": 3072, "lr": 1e-4, "lr_step_epochs": 100, "lr_gamma": 0.95,
              "eval_every": 500, "checkpoint_every": 1000},
    "small": {"steps": 1000, "batch_size": 256, "lr": 1e-3, "lr_step_epochs": 10, "lr_gamma": 0.9,
              "eval_every": 250, "checkpoint_every": 500},
    "tiny": {"steps": 40, "batch_size": 32, "lr": 2e-3, "lr_step_epochs": 1, "lr_gamma": 0.9,
             "eval_every": 20, "checkpoint_every": 20},
}
#: The lr schedule's floor for a warning: a run whose last lr is below this share of ``lr`` has stopped learning.
LR_FLOOR_WARN = 0.05
QUANTIZER_CHOICES = ("ema_vq", "vae", "fsq", "rvq")


@dataclass
class TrainConfig:
    """Everything a training run needs; ``None`` fields take the preset's value (see :data:`PRESETS`; model sizes
    from :data:`MODEL_PRESETS`).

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
        chunk_from: "action" (the dataset's action column; a glove dataset's is the next state) or "state" (the
            next states, for a robot dataset whose action is a commanded target, e.g. a planner's executed runs).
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
    chunk_from: str = "action"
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
        for name in ("steps", "batch_size", "lr_step_epochs", "log_every", "eval_every", "eval_windows",
                     "keep_checkpoints"):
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
        if self.chunk_from not in CHUNK_FROM:
            raise InputError(f"TrainConfig.chunk_from: must be one of {list(CHUNK_FROM)} (got {self.chunk_from!r})")
        if not isinstance(self.model, dict):
            raise InputError(f"TrainConfig.model: must be a mapping of VQACEConfig fields (got {self.model!r})")
        self.lr = float(self.lr)
        self.lr_gamma = float(self.lr_gamma)
        self.model_config()  # fail now, naming the field, if an override is wrong

    def model_config(self, fps: float = 50.0) -> VQACEConfig:
        """The :class:`VQACEConfig` of this run (preset sizes from :data:`MODEL_PRESETS` + variant + overrides)."""
        fields = MODEL_PRESETS[self.preset]().to_dict()
        if self.quantizer == "vae":
            fields["latent_dim"] = 6  # the paper's continuous ablation: 5 tokens of dim 6
        fields.update(quantizer=self.quantizer, conditional=self.conditional, fps=float(fps))
        fields.update(self.model)
        return VQACEConfig.from_dict(fields, where="TrainConfig.model")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "TrainConfig") -> TrainConfig:
        if "lr_step" in data:
            raise InputError(f"{where}: field 'lr_step' (StepLR stepped every optimiser step) is gone; use "
                             "'lr_step_epochs' (StepLR stepped once per epoch)")
        reject_unknown_fields(cls, data, where)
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
    """Every RNG a step draws from, as tensors and plain numbers only (``torch.load(weights_only=True)`` reads it)."""
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"name": str(np_name), "keys": torch.from_numpy(np_keys.astype(np.int64)), "pos": int(np_pos),
                  "has_gauss": int(np_has_gauss), "cached_gaussian": float(np_gauss)},
        "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64),
                   "gauss": None if py_gauss is None else float(py_gauss)},
        "augment": aug_gen.get_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def _set_rng_state(state: dict[str, Any], aug_gen: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    py = state["python"]
    random.setstate((py["version"], tuple(int(v) for v in py["state"].tolist()), py["gauss"]))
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


@dataclass
class _Data:
    """Stage 1's result: the columns, the episode split, the window sets and the model config of the run."""

    table: FrameTable
    split: dict[str, list[int]]
    train_w: ChunkWindows
    val_w: ChunkWindows
    mcfg: VQACEConfig


@dataclass
class _Run:
    """Stage 2's result, advanced by the step loop: what a checkpoint saves."""

    model: VQACETokenizer
    net: torch.nn.Module  # the model, or its DDP wrapper
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.StepLR
    sampler: WindowSampler
    aug: Augmentation
    aug_gen: torch.Generator
    epoch_steps: int
    step: int = 0


def _device(cfg: TrainConfig, d: _Dist | None = None) -> torch.device:
    try:
        device = torch.device(cfg.device)
    except RuntimeError:
        raise InputError(f"TrainConfig.device: {cfg.device!r} is not a torch device") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"TrainConfig.device: {cfg.device!r} asked for, but torch sees no CUDA device")
    if d is not None and device.type == "cuda" and d.world > 1:
        device = torch.device("cuda", d.local_rank)
        torch.cuda.set_device(device)
    return device


def load_resume_state(ckpt: Path) -> dict[str, Any]:
    """The training state of a checkpoint folder, read with ``torch.load(weights_only=True)``: tensors and plain
    containers only, so a checkpoint from elsewhere cannot run code.

    Raises:
        InputError: the file is missing, unreadable, or holds anything but tensors and plain values.
    """
    path = ckpt / STATE_FILE
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: refused: holds more than tensors and plain values, and resume state is never "
                         f"unpickled ({first})") from None
    except (OSError, RuntimeError, EOFError) as exc:
        raise InputError(f"{path}: cannot read the resume state ({exc})") from None


def _setup_data(cfg: TrainConfig, table: FrameTable | None, split: dict[str, list[int]] | None,
                state: dict[str, Any] | None) -> _Data:  # fmt: skip
    """Stage 1, setup and split: the columns once, the split by episode (a resumed run keeps its own), windows."""
    table = table if table is not None else load_frames(cfg.dataset, chunk_from=cfg.chunk_from)
    if state is not None:
        split = state["split"]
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
    return _Data(table, split, train_w, val_w, mcfg)


def _build_or_resume(cfg: TrainConfig, data: _Data, device: torch.device, d: _Dist,
                     ckpt: Path | None, state: dict[str, Any] | None) -> _Run:  # fmt: skip
    """Stage 2: a fresh model (identical init on every rank, same seed; statistics from the training episodes
    only), or the checkpoint's model through the hub loader, with optimiser, schedule, sampler and RNGs."""
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    if state is None:
        model = VQACETokenizer(data.mcfg, stats=dataset_stats(data.table, data.split["train"]))
    else:
        model = VQACETokenizer.from_pretrained(ckpt)
        if model.config.to_dict() != data.mcfg.to_dict():
            theirs, ours = model.config.to_dict(), data.mcfg.to_dict()
            name = next(k for k in ours if theirs.get(k) != ours[k])
            raise InputError(f"{ckpt}: model field {name!r} is {theirs.get(name)!r} in the checkpoint but "
                             f"{ours[name]!r} in this run's config; resume with the checkpoint's settings")
    model = model.to(device)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    # StepLR in EPOCHS: stepped once after every `epoch_steps` optimiser steps (the authors' unit)
    epoch_steps = steps_per_epoch(len(data.train_w), cfg.batch_size, d.world)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    sampler = WindowSampler(len(data.train_w), cfg.batch_size, cfg.seed, d.rank, d.world)
    aug = Augmentation(slowdown=cfg.slowdown, q_noise_std=cfg.q_noise_std)
    aug_gen = torch.Generator().manual_seed(cfg.seed * 7919 + d.rank + 1)
    torch.manual_seed(cfg.seed * 104729 + d.rank)  # dropout/VAE noise: a different stream per rank
    run = _Run(model, model, opt, sched, sampler, aug, aug_gen, epoch_steps)
    if state is not None:
        if int(state["epoch_steps"]) != epoch_steps:
            raise InputError(f"{ckpt}: an epoch was {state['epoch_steps']} steps, now {epoch_steps} (batch size or "
                             "training windows changed); resume with the same batch size and dataset")
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        sampler.load_state_dict(state["ranks"][d.rank]["sampler"])
        _set_rng_state(state["ranks"][d.rank]["rng"], aug_gen)
        run.step = int(state["step"])
        log.info("resumed from %s at step %d", ckpt, run.step)
    if d.world > 1:
        # buffers: the EMA quantiser keeps its codebook identical on all ranks itself (all-reduced statistics)
        run.net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, forward_sync_buffers=False)
    return run


def _start_outputs(cfg: TrainConfig, out: Path, data: _Data, run: _Run, d: _Dist, resumed: bool) -> None:
    """Rank 0: the run folder, ``metrics.jsonl`` cut back to the resumed step (or removed), ``split.json``."""
    if not d.main:
        return
    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / METRICS_FILE
    if resumed:
        _truncate_metrics(metrics_path, run.step)
    elif metrics_path.exists():
        metrics_path.unlink()
    (out / SPLIT_FILE).write_text(json.dumps({**data.split, "dataset": data.table.source}, indent=2) + "\n")
    log.info("%d train windows (episodes %s), %d val windows (episodes %s), %d parameters, world %d",
             len(data.train_w), data.split["train"], len(data.val_w), data.split["val"],
             sum(p.numel() for p in run.model.parameters()), d.world)
    last_lr = lr_at(cfg, cfg.steps - 1, run.epoch_steps)
    log.info("lr %.3g, x%.3g every %d epochs of %d steps: %.1f epochs, last lr %.3g", cfg.lr, cfg.lr_gamma,
             cfg.lr_step_epochs, run.epoch_steps, cfg.steps / run.epoch_steps, last_lr)
    if last_lr < LR_FLOOR_WARN * cfg.lr:
        log.warning("the lr schedule ends at %.2g (%.1f%% of lr %.2g) after %.0f epochs: raise lr_step_epochs or "
                    "lr_gamma to keep learning", last_lr, 100 * last_lr / cfg.lr, cfg.lr, cfg.steps / run.epoch_steps)


def _save_checkpoint(cfg: TrainConfig, out: Path, data: _Data, run: _Run, d: _Dist) -> None:
    """Every rank's sampler and RNG states, gathered; rank 0 writes the checkpoint (collective under DDP)."""
    ranks = _gather({"sampler": run.sampler.state_dict(), "rng": _rng_state(run.aug_gen)}, d)
    if d.main:
        _write_checkpoint(out, run.step, run.model, {
            "step": run.step, "optimizer": run.opt.state_dict(), "scheduler": run.sched.state_dict(),
            "epoch_steps": run.epoch_steps, "ranks": ranks, "world_size": d.world, "split": data.split,
            "train_config": cfg.to_dict()}, cfg.keep_checkpoints)  # fmt: skip
    if d.world > 1:
        dist.barrier()


def _step_loop(cfg: TrainConfig, out: Path, data: _Data, run: _Run, d: _Dist, device: torch.device, end: int,
               progress: Callable[[int, dict], None] | None) -> dict[str, Any]:  # fmt: skip
    """Stage 3: optimiser steps up to ``end``, with train/val lines in ``metrics.jsonl`` and checkpoints.

    Returns:
        The last validation metrics (empty when no evaluation fell in the steps run).
    """
    metrics_path = out / METRICS_FILE
    data_s = step_s = 0.0
    n_since = 0
    last_eval: dict[str, Any] = {}
    while run.step < end:
        t0 = time.perf_counter()
        q, chunk = data.train_w.gather(run.sampler.next())
        q, chunk = run.aug(q, chunk, run.aug_gen)
        batch = {K.Q: q.to(device, non_blocking=True), K.ACTION_CHUNK: chunk.to(device, non_blocking=True)}
        t1 = time.perf_counter()
        loss, m = run.net(batch)
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        lr = run.opt.param_groups[0]["lr"]
        run.opt.step()
        run.step += 1
        step = run.step
        if step % run.epoch_steps == 0:  # an epoch boundary crossed
            run.sched.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t2 = time.perf_counter()
        data_s += t1 - t0
        step_s += t2 - t0
        n_since += 1
        if step % cfg.log_every == 0 or step == cfg.steps:
            rec = {"step": step, "split": "train", **{k: _mean(v, d) for k, v in m.items()},
                   "lr": lr, "epoch": step / run.epoch_steps, "data_frac": data_s / max(step_s, 1e-12),
                   "windows_per_s": cfg.batch_size * d.world * n_since / max(step_s, 1e-12)}
            data_s = step_s = 0.0
            n_since = 0
            if d.main:
                _append(metrics_path, rec)
        if d.main and progress is not None:
            progress(step, m)
        if (step % cfg.eval_every == 0 or step == cfg.steps) and d.main:
            last_eval = evaluate_tokenizer(run.model, data.val_w, None if step == cfg.steps else cfg.eval_windows)
            _append(metrics_path, {"step": step, "split": "val", **last_eval})
            log.info("step %d: val L1 %.4f rad (hold q_t %.4f), max %.3f", step, last_eval["val_l1"],
                     last_eval["hold_l1"], last_eval["val_max_err"])
        if cfg.checkpoint_every and step % cfg.checkpoint_every == 0 and step < cfg.steps:
            _save_checkpoint(cfg, out, data, run, d)
    return last_eval


def _save(cfg: TrainConfig, out: Path, data: _Data, run: _Run, d: _Dist, last_eval: dict[str, Any],
          replicas_identical: bool | None) -> Path | None:  # fmt: skip
    """Stage 4, rank 0 of a finished run: the published model ``out/model`` (and the hub upload)."""
    if run.step < cfg.steps or not d.main:
        return None
    model_dir = out / MODEL_DIR
    extra = {"dataset": data.table.source, "split": data.split, "steps": run.step, "metrics": last_eval,
             "train_config": cfg.to_dict(), "dataset_compat": data.table.compat, "world_size": d.world,
             "replicas_identical": replicas_identical}
    run.model.save_pretrained(model_dir, extra=extra)
    if cfg.push_to_hub:
        run.model.push_to_hub(cfg.push_to_hub, extra=extra)
        log.info("pushed %s to the hub as %s", model_dir, cfg.push_to_hub)
    return model_dir


def _mean_data_frac(metrics_path: Path) -> float:
    rows = [json.loads(ln) for ln in metrics_path.read_text().splitlines()] if metrics_path.exists() else []
    fracs = [r["data_frac"] for r in rows if r.get("split") == "train"]
    return float(np.mean(fracs)) if fracs else float("nan")


def train(
    cfg: TrainConfig,
    *,
    split: dict[str, list[int]] | None = None,
    table: FrameTable | None = None,
    progress: Callable[[int, dict], None] | None = None,
    stop_after: int | None = None,
) -> TrainResult:
    """Train a tokenizer as ``cfg`` says; single process, or one rank of a ``torchrun`` job.

    Stages: setup and split (:func:`_setup_data`), build or resume (:func:`_build_or_resume`), the step loop
    (:func:`_step_loop`), save (:func:`_save`).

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
    _device(cfg)  # a bad device fails before the process group starts
    d = _init_distributed(cfg.device)
    device = _device(cfg, d)
    out = Path(cfg.output_dir)
    t_start = time.perf_counter()

    ckpt = latest_checkpoint(out) if cfg.resume else None
    if cfg.resume and ckpt is None:
        log.warning("%s: no checkpoint to resume from; starting from step 0", out)
    state = load_resume_state(ckpt) if ckpt else None
    if state is not None and "epoch_steps" not in state:
        raise InputError(f"{ckpt}: written by an older vqace (lr stepped every optimiser step, RNG states pickled); "
                         "it cannot resume exactly: start a new run")
    if state is not None and state["world_size"] != d.world:
        raise InputError(f"{ckpt}: saved by {state['world_size']} processes, resuming with {d.world}")
    data = _setup_data(cfg, table, split, state)
    run = _build_or_resume(cfg, data, device, d, ckpt, state)
    _start_outputs(cfg, out, data, run, d, resumed=state is not None)

    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    last_eval = _step_loop(cfg, out, data, run, d, device, end, progress)

    replicas_identical = _replicas_identical(run.model) if d.world > 1 else None
    if replicas_identical is False:
        log.error("DDP replicas diverged: rank weights/buffers differ from rank 0's")
    model_dir = _save(cfg, out, data, run, d, last_eval, replicas_identical)
    data_frac = _mean_data_frac(out / METRICS_FILE) if d.main else float("nan")
    if d.world > 1:
        dist.barrier()
        if d.owns_group:
            dist.destroy_process_group()
    return TrainResult(metrics=last_eval, split=data.split, model_dir=model_dir, output_dir=out, steps=run.step,
                       seconds=time.perf_counter() - t_start, data_frac=data_frac, model=run.model,
                       replicas_identical=replicas_identical)
