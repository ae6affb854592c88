"""Action-chunked PPO (the paper's section III-D) against plain PPO on cube reorientation and cube stacking.

    python recipes/ppo_chunked.py --task cube_reorientation --num-envs 16 --total-frames 8192 --seed 0 --output-dir DIR
    python recipes/ppo_chunked.py --task cube_reorientation --no-chunks ...       # the plain-PPO baseline
    python recipes/ppo_chunked.py --preset quick --seed 1 --output-dir outputs/ppo/quick_chunked_s1
    python recipes/ppo_chunked.py --resume --output-dir outputs/ppo/quick_chunked_s1 --total-frames 400000
    python recipes/ppo_chunked.py --preset gpu --device cuda --output-dir outputs/ppo/gpu   # the paper's 4096 envs
    python recipes/ppo_chunked.py --plot outputs/ppo/quick_* --plot-out docs/img/ppo_cube_reorientation.png

The recipe reads top to bottom as TorchRL's PPO examples (``sota-implementations/ppo``): the env (the task from
:func:`vqace.envs.make_env`, then :class:`~vqace.envs.transforms.ChunkedActionTransform` over a VQ-ACE tokenizer, or
:class:`~vqace.envs.transforms.PlainActionTransform` with ``--no-chunks``, then ``CatTensors`` of the actor's
inputs, ``StableVecNorm`` (TorchRL's ``VecNormV2``, its variance kept >= 0) + ``ClipTransform`` on them,
``RewardSum`` and ``StepCounter``), the models (a
``ProbabilisticActor`` with a ``TanhNormal`` over the action spec's bounds and a ``ValueOperator``), the collector
(``torchrl.collectors.Collector``; ``MultiSyncCollector`` with ``--collector-workers W > 1``), the loss
(``ClipPPOLoss`` on ``GAE`` advantages), the optimiser (Adam, lr annealed to 0), the logger (TorchRL's
``CSVLogger`` under ``<output-dir>/logs``; ``--logger tensorboard|wandb`` when installed) and the loop (a replay
buffer with ``SamplerWithoutReplacement``, epochs x minibatches per batch). The two arms share everything but the
action transform (and the actor's extra inputs ``chunk_action``, ``chunk_select``).

Evaluation (every ``eval_every`` frames and at the end): ``eval_envs`` fresh envs with a fixed seed, the actor's
deterministic action, one episode each (``max_episode_steps`` or until terminated); logged as ``eval/return``,
``eval/consecutive_successes`` (reorientation: successes in the episode) or ``eval/success_rate`` (stacking), and an
MP4 of env 0 under ``<output-dir>/videos``. The hold-still baseline (every actuator held at its reset target, the
same eval seed) is scored once with the same metrics (``eval/hold_return``, ...).

Checkpoints (``<output-dir>/checkpoints``, every ``checkpoint_every`` batches and at the end) hold the models, the
optimiser, the env physics and goal (``HandEnv.get_state``), the env's reset RNG, the transforms' state
(``VecNormV2`` statistics, the chunk transform's chunk / ``x_s`` / RNG), the collector's carried tensordict and the
torch RNG: ``--resume`` continues at that batch boundary and logs the same losses as an uninterrupted run (with
``--collector-workers 1``; with more workers the envs live in other processes: their normalisation and transform
state resume, their physics restart from fresh episodes). ``--resume`` reads the run's ``config.json``; flags and
``--set`` given with it change the run (``total_frames`` to extend it; the fields that shape the experiment must
stay). The last line printed is one JSON object: task, chunks, frames, seconds, the final evaluation and the hold
baseline.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import json
import logging
import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from vqace import keys as K
from vqace.cli import main_wrapper, parse_overrides, read_yaml_mapping
from vqace.envs.transforms import ANCHORS
from vqace.errors import InputError, MissingDependencyError, reject_unknown_fields

# VecNormV2 over a batched env works (tests/test_ppo_recipe.py checks the statistics and the resume); TorchRL 0.15
# warns at every call that batched containers are "experimental", which would bury the progress bar. The warning
# names the class (ours is StableVecNorm, a VecNormV2).
warnings.filterwarnings("ignore", message=r"Support of \w*VecNorm\w* for containers with non-empty batch-size")

log = logging.getLogger("ppo_chunked")

PROG = "ppo_chunked"
DEFAULTS_FILE = Path(__file__).with_suffix(".yaml")
TASKS = ("cube_reorientation", "cube_stacking")
# each task's eval metric, as episode_metrics names it
TASK_METRIC = {"cube_reorientation": "consecutive_successes", "cube_stacking": "success_rate"}
LOGGERS = ("csv", "tensorboard", "wandb")
EVAL_SEED_OFFSET = 10_000  # eval envs draw from a seed no training env uses
#: config fields a resumed run may change (the rest shape the experiment and must stay)
RESUMABLE = ("total_frames", "eval_every", "eval_envs", "checkpoint_every", "video", "logger", "device",
             "output_dir", "collector_workers", "nthread")


# ====================================================================================================== config
@dataclass
class PPOConfig:
    """Every setting of a run (see ``recipes/ppo_chunked.yaml`` for the values in use and why).

    Attributes:
        task: ``cube_reorientation`` or ``cube_stacking``.
        chunks: the paper's chunk selection (True) or the plain baseline (False).
        tokenizer: folder or hub id of a discrete VQ-ACE tokenizer (``None``: ``vqace.policies.vqace.REFERENCE``).
        num_envs: N, simulations stepped together (split over ``collector_workers``).
        steps_per_batch: T, steps per env per batch; a batch is N * T frames.
        total_frames: env steps over all envs to train for.
        seed: seeds the models, the envs' reset draws, the chunk transform's draws and the sampling.
        device: where the networks run (the physics runs on the CPU).
        output_dir: the run's folder (config.json, logs/, checkpoints/, videos/).
        max_episode_steps: episode length (steps at 50 Hz) in training and evaluation.
        env_kwargs: more keyword arguments of :func:`vqace.envs.make_env` (e.g. the task's goal variant).
        nthread: C threads stepping each batch of envs.
        delta_max: the chunked arm's hand residual range (rad).
        u_max: the chunked arm's chunk-selection action range.
        chunk_anchor: what the chunked arm's decodes are conditioned on: ``qpos`` (the paper's ``q_t``, the observed
            hand pose) or ``target`` (the hand target being played); see :class:`ChunkedActionTransform`.
        min_chunk_steps: the steps a chunk plays before a trigger may replace it (0: the paper, at any step).
        moving_average: the plain mapping's moving average (1.0: the targets directly).
        hidden: hidden layer sizes of the actor and of the critic (two separate MLPs, ELU).
        init_std: the actor's state-independent pre-tanh std at initialisation.
        lr, anneal_lr, gamma, gae_lambda, clip_epsilon, entropy_coef, critic_coef, max_grad_norm, ppo_epochs,
            num_minibatches: PPO (``ClipPPOLoss``, ``GAE``, one Adam over actor and critic).
        eval_every: frames between evaluations (0: only at the end).
        eval_envs: envs (episodes) per evaluation.
        checkpoint_every: batches between checkpoints (0: only at the end).
        video: write an MP4 of eval env 0 at each evaluation.
        collector_workers: 1: ``Collector`` in this process; W > 1: ``MultiSyncCollector`` over W processes.
        logger: ``csv`` (default), ``tensorboard`` or ``wandb``.
    """

    task: str = "cube_reorientation"
    chunks: bool = True
    tokenizer: str | None = None
    num_envs: int = 64
    steps_per_batch: int = 32
    total_frames: int = 2_000_000
    seed: int = 0
    device: str = "cpu"
    output_dir: str = "outputs/ppo"
    max_episode_steps: int = 300
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    nthread: int = 1
    delta_max: float = 0.1
    u_max: float = 0.25
    chunk_anchor: str = "qpos"
    min_chunk_steps: int = 0
    moving_average: float = 1.0
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    init_std: float = 1.0
    lr: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.0
    critic_coef: float = 0.5
    max_grad_norm: float = 1.0
    ppo_epochs: int = 5
    num_minibatches: int = 4
    eval_every: int = 200_000
    eval_envs: int = 8
    checkpoint_every: int = 20
    video: bool = True
    collector_workers: int = 1
    logger: str = "csv"

    def __post_init__(self) -> None:
        def fail(name, what):
            raise InputError(f"PPOConfig.{name}: {what}")

        if self.task not in TASKS:
            fail("task", f"expected one of {list(TASKS)}, got {self.task!r}")
        if self.chunk_anchor not in ANCHORS:
            fail("chunk_anchor", f"expected one of {list(ANCHORS)}, got {self.chunk_anchor!r}")
        if self.logger not in LOGGERS:
            fail("logger", f"expected one of {list(LOGGERS)}, got {self.logger!r}")
        for name in ("chunks", "anneal_lr", "video"):
            if not isinstance(getattr(self, name), bool):
                fail(name, f"expected true or false, got {getattr(self, name)!r}")
        positive = ("num_envs", "steps_per_batch", "total_frames", "max_episode_steps", "nthread", "ppo_epochs",
                    "num_minibatches", "eval_envs", "collector_workers")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                fail(name, f"expected an integer >= 1, got {value!r}")
        for name in ("eval_every", "checkpoint_every", "seed", "min_chunk_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                fail(name, f"expected an integer >= 0, got {value!r}")
        for name in ("lr", "init_std", "u_max", "max_grad_norm"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not (value > 0 and math.isfinite(value)):
                fail(name, f"expected a finite number > 0, got {value!r}")
        for name in ("gamma", "gae_lambda", "clip_epsilon", "moving_average"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0 < value <= 1:
                fail(name, f"expected a number in (0, 1], got {value!r}")
        for name in ("entropy_coef", "critic_coef", "delta_max"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not (value >= 0 and math.isfinite(value)):
                fail(name, f"expected a finite number >= 0, got {value!r}")
        if not isinstance(self.hidden, list) or not self.hidden or not all(
                isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in self.hidden):
            fail("hidden", f"expected a list of positive layer sizes, got {self.hidden!r}")
        if not isinstance(self.env_kwargs, dict):
            fail("env_kwargs", f"expected a mapping, got {type(self.env_kwargs).__name__}")
        for reserved in ("num_envs", "seed", "device", "nthread", "max_episode_steps"):
            if reserved in self.env_kwargs:
                fail("env_kwargs", f"{reserved!r} is set by the recipe (use the config field instead)")
        if self.num_envs % self.collector_workers:
            fail("collector_workers", f"{self.collector_workers} workers do not split num_envs={self.num_envs} evenly")
        if self.frames_per_batch % self.num_minibatches:
            fail("num_minibatches", f"{self.num_minibatches} minibatches do not split a batch of "
                                    f"{self.frames_per_batch} frames evenly")
        if self.total_frames < self.frames_per_batch:
            fail("total_frames", f"{self.total_frames} is less than one batch ({self.frames_per_batch} frames)")

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * self.steps_per_batch

    @property
    def num_batches(self) -> int:
        return self.total_frames // self.frames_per_batch

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> "PPOConfig":
        reject_unknown_fields(cls, data, where)
        try:
            return cls(**data)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        except TypeError as exc:  # a wrong kind of value the checks above did not reach
            raise InputError(f"{where}: {exc}") from None


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--task", choices=TASKS)
    p.add_argument("--no-chunks", action="store_true", help="the plain-PPO baseline (absolute joint targets)")
    p.add_argument("--tokenizer", help="tokenizer folder or hub id (default vqace.policies.vqace.REFERENCE)")
    p.add_argument("--num-envs", type=int)
    p.add_argument("--total-frames", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--device", help="cpu, cuda, cuda:1 (the networks; physics stays on the CPU)")
    p.add_argument("--output-dir", type=Path)
    p.add_argument("--preset", help="a section of the YAML's presets: quick, default, gpu")
    p.add_argument("--config", type=Path, default=DEFAULTS_FILE, help="YAML of PPOConfig fields and presets")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one PPOConfig field (value parsed as YAML)")
    p.add_argument("--resume", action="store_true", help="continue the newest checkpoint of --output-dir")
    p.add_argument("--eval-every", type=int, help="frames between evaluations (0: only at the end)")
    p.add_argument("--collector-workers", type=int, help="W > 1: TorchRL's MultiSyncCollector over W processes")
    p.add_argument("--logger", choices=LOGGERS)
    p.add_argument("--no-video", action="store_true", help="no MP4 of the evaluations")
    p.add_argument("--stop-after", type=int, metavar="BATCH",
                   help="stop after this batch as if interrupted (checkpoint kept; continue with --resume)")
    p.add_argument("--plot", nargs="+", type=Path, metavar="RUN_DIR",
                   help="plot the eval curves of these runs (mean and std over seeds per arm) instead of training")
    p.add_argument("--plot-out", type=Path, help="PNG path of --plot (default docs/img/ppo_<task>.png)")
    return p.parse_args(argv)


def build_config(args) -> PPOConfig:
    """Defaults < YAML top level < its preset < flags < ``--set``; with ``--resume`` the run's config.json first."""
    if args.resume:
        if args.output_dir is None:
            raise InputError("--resume: give the run's --output-dir")
        saved_path = args.output_dir / "config.json"
        if not saved_path.is_file():
            raise InputError(f"{saved_path}: not found; --resume continues a run this recipe started there")
        saved = json.loads(saved_path.read_text())
        fields, where = dict(saved), str(saved_path)
        if args.preset:
            raise InputError("--preset: a resumed run keeps its config.json; change single fields with --set")
    else:
        data = read_yaml_mapping(args.config, "PPOConfig fields")
        presets = data.pop("presets", None) or {}
        if not isinstance(presets, dict):
            raise InputError(f"{args.config}: presets: expected a mapping of preset names to fields")
        sections = {name: data.pop(name) for name in list(data) if name in TASKS or "/" in name}
        fields, where = dict(data), str(args.config)
        task = args.task or fields.get("task", PPOConfig.task)
        layers = [(task, sections.get(task))]  # a task's own fields, then the preset's, then the preset's for it
        if args.preset:
            if args.preset not in presets:
                raise InputError(f"--preset: unknown preset {args.preset!r}; {args.config} has {sorted(presets)}")
            layers += [(f"presets.{args.preset}", presets[args.preset]),
                       (f"{args.preset}/{task}", sections.get(f"{args.preset}/{task}"))]
            where = f"{args.config} [presets.{args.preset}]"
        for name, layer in layers:
            if layer is not None and not isinstance(layer, dict):
                raise InputError(f"{args.config}: {name}: expected a mapping of PPOConfig fields")
            fields.update(layer or {})
    from_file = dict(fields)
    flags = {"task": args.task, "tokenizer": args.tokenizer, "num_envs": args.num_envs,
             "total_frames": args.total_frames, "seed": args.seed, "device": args.device,
             "output_dir": None if args.output_dir is None else str(args.output_dir), "eval_every": args.eval_every,
             "collector_workers": args.collector_workers, "logger": args.logger}
    fields.update({k: v for k, v in flags.items() if v is not None})
    if args.no_chunks:
        fields["chunks"] = False
    if args.no_video:
        fields["video"] = False
    fields.update(parse_overrides(args.overrides))
    try:
        cfg = PPOConfig.from_dict(fields, where=where)
    except InputError:
        # name where the bad value came from: the file (it fails alone too) or the command line
        PPOConfig.from_dict(from_file, where=where)
        cfg = PPOConfig.from_dict(fields, where=f"the command line (flags and --set, over {where})")
    if args.resume:
        for name, value in saved.items():
            if name not in RESUMABLE and getattr(cfg, name) != value:
                raise InputError(f"{saved_path}: {name} is {value!r} in the run being resumed, not "
                                 f"{getattr(cfg, name)!r}; a resumed run keeps the fields that shape the experiment")
    return cfg


# ====================================================================================================== env
def actor_input_keys(chunks: bool) -> list[str]:
    """What the actor and the critic read: the task's observation, and for the chunked arm ``a_t`` and ``x_s``."""
    return [K.OBSERVATION, K.CHUNK_ACTION, K.CHUNK_SELECT] if chunks else [K.OBSERVATION]


def make_env(cfg: PPOConfig, num_envs: int, seed: int, tokenizer=None):
    """The task as the learner sees it: the arm's action transform, the actor's inputs normalised, counters."""
    from torchrl.envs import CatTensors, ClipTransform, RewardSum, StepCounter, TransformedEnv

    from vqace.envs import make_env as make_task
    from vqace.envs.transforms import ChunkedActionTransform, PlainActionTransform, StableVecNorm

    base = make_task(cfg.task, num_envs=num_envs, seed=seed, nthread=cfg.nthread,
                     max_episode_steps=cfg.max_episode_steps, **cfg.env_kwargs)
    env = TransformedEnv(base)
    if cfg.chunks:
        if tokenizer is None:
            tokenizer = load_tokenizer(cfg)
        env.append_transform(ChunkedActionTransform(tokenizer, delta_max=cfg.delta_max, u_max=cfg.u_max,
                                                    moving_average=cfg.moving_average, seed=seed,
                                                    anchor=cfg.chunk_anchor, min_chunk_steps=cfg.min_chunk_steps))
    else:
        env.append_transform(PlainActionTransform(moving_average=cfg.moving_average))
    env.append_transform(CatTensors(in_keys=actor_input_keys(cfg.chunks), out_key=K.POLICY_OBSERVATION,
                                    del_keys=False))
    # VecNormV2 whose variance cannot round below 0 (TorchRL's can, after ~1M frames: a NaN in every env)
    env.append_transform(StableVecNorm(in_keys=[K.POLICY_OBSERVATION], decay=0.99999, eps=1e-2,
                                       reduce_batch_dims=True))
    env.append_transform(ClipTransform(in_keys=[K.POLICY_OBSERVATION], low=-10.0, high=10.0))
    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    return env


def load_tokenizer(cfg: PPOConfig):
    from vqace.policies.mpc.latent_sampling import resolve_tokenizer

    return resolve_tokenizer(cfg.tokenizer)


def vecnorm_of(env):
    from torchrl.envs import VecNormV2

    for t in env.transform:
        if isinstance(t, VecNormV2):
            return t
    raise RuntimeError("the env has no VecNormV2")


def vecnorm_entries(cfg: PPOConfig, transforms_state: dict) -> dict:
    """The ``StableVecNorm`` statistics out of a state_dict of :func:`make_env`'s transform stack (the env's
    ``transform.state_dict()``, or a collector worker's ``env_state_dict``), as ``vecnorm_of(env).state_dict()``."""
    prefix = f"transforms.{_transform_names(cfg).index('StableVecNorm')}."
    return {k[len(prefix):]: v for k, v in transforms_state.items() if k.startswith(prefix)}


# ====================================================================================================== models
def make_models(env, cfg: PPOConfig):
    """A ``ProbabilisticActor`` (TanhNormal over the action spec's bounds, state-independent std) and a
    ``ValueOperator``, two MLPs over the normalised actor inputs (TorchRL's ``make_ppo_models_state``)."""
    from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
    from torchrl.envs import ExplorationType
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

    obs_dim = env.observation_spec[K.POLICY_OBSERVATION].shape[-1]
    action_spec = env.action_spec_unbatched
    num_actions = action_spec.shape[-1]
    policy_mlp = MLP(in_features=obs_dim, out_features=num_actions, num_cells=cfg.hidden,
                     activation_class=torch.nn.ELU)
    value_mlp = MLP(in_features=obs_dim, out_features=1, num_cells=cfg.hidden, activation_class=torch.nn.ELU)
    for mlp, last_gain in ((policy_mlp, 0.01), (value_mlp, 1.0)):
        linears = [m for m in mlp.modules() if isinstance(m, torch.nn.Linear)]
        for i, layer in enumerate(linears):
            torch.nn.init.orthogonal_(layer.weight, last_gain if i == len(linears) - 1 else math.sqrt(2))
            layer.bias.data.zero_()
    # a small last layer: the first policy plays the middle of its action range (the chunk itself when chunked)
    policy_net = torch.nn.Sequential(policy_mlp, AddStateIndependentNormalScale(
        num_actions, scale_lb=1e-4, init_value=math.log(cfg.init_std)))
    actor = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=[K.POLICY_OBSERVATION], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )
    critic = ValueOperator(value_mlp, in_keys=[K.POLICY_OBSERVATION])
    return actor.to(cfg.device), critic.to(cfg.device)


# ====================================================================================================== loss
def make_loss(cfg: PPOConfig, actor, critic):
    """``GAE`` advantages, ``ClipPPOLoss`` (normalised advantages, an L2 critic loss) and one Adam over both nets."""
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    adv_module = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=critic, average_gae=False)
    loss_module = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=cfg.clip_epsilon,
                              entropy_coeff=cfg.entropy_coef, critic_coeff=cfg.critic_coef,
                              loss_critic_type="l2", normalize_advantage=True)
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.lr, eps=1e-5)
    return adv_module, loss_module, optim


def ppo_update(cfg: PPOConfig, data, adv_module, loss_module, optim, updates: int, total_updates: int):
    """``ppo_epochs`` passes over one batch ``(N, T)`` in ``num_minibatches`` minibatches drawn without replacement
    (advantages recomputed before each pass, as TorchRL's example does), the lr annealed linearly to 0 over
    ``total_updates``. Returns the mean losses (``train/...``) and the new update count."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

    # a buffer per batch: the sampler keeps a drawn permutation between passes, which a checkpoint does not hold
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.frames_per_batch, device=cfg.device),
                                    sampler=SamplerWithoutReplacement(),
                                    batch_size=cfg.frames_per_batch // cfg.num_minibatches)
    losses = TensorDict(batch_size=[cfg.ppo_epochs, cfg.num_minibatches])
    alpha, grad_norm = 1.0, torch.zeros(())
    for epoch in range(cfg.ppo_epochs):
        with torch.no_grad():
            data = adv_module(data)
        buffer.extend(data.reshape(-1))
        for j, batch in enumerate(buffer):
            alpha = 1.0 - updates / total_updates if cfg.anneal_lr else 1.0
            for group in optim.param_groups:
                group["lr"] = cfg.lr * alpha
            updates += 1
            loss = loss_module(batch)
            losses[epoch, j] = loss.select("loss_critic", "loss_entropy", "loss_objective", "entropy",
                                           "clip_fraction", "kl_approx", strict=False).detach()
            total = loss["loss_objective"] + loss["loss_critic"] + loss.get("loss_entropy", 0.0)
            total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), cfg.max_grad_norm)
            optim.step()
            optim.zero_grad()
    info = {f"train/{name}": float(value.float().mean()) for name, value in losses.items()}
    info.update({"train/grad_norm": float(grad_norm), "train/lr": cfg.lr * alpha})
    return info, updates


# ====================================================================================================== collector
def make_collector(cfg: PPOConfig, env, actor, frames: int, tokenizer):
    """``Collector`` over ``env`` in this process, or ``MultiSyncCollector`` over W worker processes (each with
    ``num_envs / W`` envs and its own seeds)."""
    from torchrl.collectors import Collector, MultiSyncCollector
    from torchrl.envs import EnvCreator

    remaining = cfg.num_batches * cfg.frames_per_batch - frames
    common = dict(frames_per_batch=cfg.frames_per_batch, total_frames=remaining, max_frames_per_traj=-1,
                  device=cfg.device, storing_device=cfg.device)
    if cfg.collector_workers == 1:
        return Collector(env, policy=actor, auto_register_policy_transforms=False, **common)
    per = cfg.num_envs // cfg.collector_workers
    makers = [EnvCreator(functools.partial(make_env, cfg, per, worker_seed(cfg.seed, w), tokenizer))
              for w in range(cfg.collector_workers)]
    return MultiSyncCollector(makers, policy=actor, cat_results=0, auto_register_policy_transforms=False, **common)


def worker_seed(seed: int, worker: int) -> int:
    return seed + 1000 * worker


# ====================================================================================================== evaluation
def episode_metrics(td, task: str) -> dict[str, float]:
    """Metrics of the first episode of every env in a rollout ``(N, T)``: return, length, and the task's metric
    (reorientation: consecutive successes, the episode's ``success_count`` at its end; stacking: success rate, the
    share of episodes that stacked at least once, ``episode_success`` at its end)."""
    nxt = td["next"]
    done = nxt[K.DONE][..., 0]  # (N, T)
    n, t = done.shape
    first = torch.where(done.any(1), done.float().argmax(1), torch.full((n,), t - 1))  # (N,) last step of episode 1
    mask = torch.arange(t)[None] <= first[:, None]
    rows = torch.arange(n)
    out = {
        "return": float((nxt[K.REWARD][..., 0] * mask).sum(1).mean()),
        "episode_length": float((first + 1).float().mean()),
        "dropped": float(nxt[K.TERMINATED][rows, first, 0].float().mean()),
    }
    if task == "cube_reorientation":
        value = nxt[K.SUCCESS_COUNT][rows, first, 0].float().mean()
    else:  # the episode stacked at least once (the env's latched flag)
        value = nxt[K.EPISODE_SUCCESS][rows, first, 0].float().mean()
    out[TASK_METRIC[task]] = float(value)
    if K.CHUNK_TRIGGER in nxt.keys():
        # the chunked arm: how often its policy starts a chunk, over the steps of the first episodes
        out["chunk_triggers_per_step"] = float((nxt[K.CHUNK_TRIGGER][..., 0] & mask).sum() / mask.sum())
    return out


def hold_baseline(cfg: PPOConfig) -> dict[str, float]:
    """The eval metrics of holding every actuator at its reset target (the task's env, the eval seed)."""
    from vqace.envs import make_env as make_task
    from vqace.envs.render import hold_policy

    base = make_task(cfg.task, num_envs=cfg.eval_envs, seed=cfg.seed + EVAL_SEED_OFFSET, nthread=cfg.nthread,
                     max_episode_steps=cfg.max_episode_steps, **cfg.env_kwargs)
    try:
        with torch.no_grad():
            td = base.reset()
            td = base.rollout(cfg.max_episode_steps, policy=hold_policy(base), tensordict=td, auto_reset=False,
                              break_when_any_done=False, break_when_all_done=True)
    finally:
        base.close()
    return episode_metrics(td, cfg.task)


_NO_VIDEO: list[str] = []  # set once rendering failed in this process (a second GL attempt can abort it)


def evaluate(cfg: PPOConfig, actor, train_vecnorm_state: dict, tokenizer, video: Path | None,
             exploration: str = "deterministic") -> dict[str, float]:
    """One episode in each of ``eval_envs`` fresh envs (fixed seed) with the deterministic actor (``exploration=
    "random"``: actions sampled from the policy, as in training); the training envs' normalisation statistics,
    frozen."""
    import mujoco
    from torchrl.envs import ExplorationType, set_exploration_type

    env = make_env(cfg, cfg.eval_envs, cfg.seed + EVAL_SEED_OFFSET, tokenizer)
    frames = [] if video is not None and not _NO_VIDEO else None
    try:
        norm = vecnorm_of(env)
        # a copy: VecNormV2's state_dict holds its live statistics, which the eval env must never share
        norm.load_state_dict(copy.deepcopy(train_vecnorm_state))
        norm.freeze()

        def render(e, _td):
            if frames is not None:
                frames.append(e.base_env.render(0))

        with torch.no_grad(), set_exploration_type(ExplorationType[exploration.upper()]):
            td = env.reset()
            if frames is not None:
                try:
                    frames.append(env.base_env.render(0))
                except mujoco.FatalError as exc:  # no GL context: train on, without videos
                    _NO_VIDEO.append(str(exc))
                    log.warning("no video: rendering failed (%s); on a machine without a display set "
                                "MUJOCO_GL=osmesa (CPU) or egl (GPU)", " ".join(str(exc).split()))
                    frames = None
            # no auto-reset: an env that ended repeats its last step (masked out of the metrics) until all have
            td = env.rollout(cfg.max_episode_steps, policy=actor, tensordict=td, auto_reset=False,
                             break_when_any_done=False, break_when_all_done=True, callback=render)
        if frames:
            from vqace.envs.render import write_video

            video.parent.mkdir(parents=True, exist_ok=True)
            write_video(frames, video, fps=env.base_env.control_hz)
    finally:
        env.close()
    return episode_metrics(td.cpu(), cfg.task)


# ====================================================================================================== logger
def make_logger(cfg: PPOConfig, out: Path):
    from torchrl.record.loggers import get_logger

    check_logger(cfg)
    kwargs = {"wandb_kwargs": {"config": cfg.to_dict(), "project": "vqace-ppo"}} if cfg.logger == "wandb" else {}
    return get_logger(cfg.logger, logger_name=str(out), experiment_name="logs", **kwargs)


def check_logger(cfg: PPOConfig) -> None:
    """A TensorBoard / W&B logger that is not installed fails before any env is built."""
    if cfg.logger == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise MissingDependencyError("logger: tensorboard is not installed (pip install tensorboard)") from None
    if cfg.logger == "wandb":
        try:
            import wandb  # noqa: F401
        except ImportError:
            raise MissingDependencyError("logger: wandb is not installed (pip install wandb)") from None


def truncate_csv_logs(out: Path, frames: int) -> None:
    """Drop CSV rows logged after ``frames`` (a run that went on past its last checkpoint before it stopped)."""
    for path in (out / "logs" / "scalars").rglob("*.csv"):
        lines = path.read_text().splitlines()
        keep = [line for line in lines if line and int(float(line.split(",")[0])) <= frames]
        if len(keep) != len(lines):
            path.write_text("".join(line + "\n" for line in keep))


# ====================================================================================================== checkpoints
def save_checkpoint(out: Path, state: dict, keep: int = 2) -> Path:
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    path = ckpt_dir / f"batch_{state['batches']:07d}.pt"
    tmp = path.with_suffix(".partial")
    torch.save(state, tmp)
    tmp.replace(path)
    for old in sorted(ckpt_dir.glob("batch_*.pt"))[:-keep]:
        old.unlink()
    return path


def newest_checkpoint(out: Path) -> Path:
    found = sorted((out / "checkpoints").glob("batch_*.pt"))
    if not found:
        raise InputError(f"{out / 'checkpoints'}: no checkpoint to resume from")
    return found[-1]


def env_state(env, collector) -> dict:
    """What the next batch depends on besides the models: physics, reset RNG, transform state, the carried td."""
    base = env.base_env
    return {"physics": base.get_state(), "np_random": base.np_random.bit_generator.state,
            "transform": env.transform.state_dict(), "carrier": collector._carrier.clone()}


def restore_env_state(env, collector, state: dict) -> None:
    base = env.base_env
    base.set_state(state["physics"])
    base.np_random.bit_generator.state = state["np_random"]
    env.transform.load_state_dict(state["transform"])
    # the collector reset the env when it was built: continue from the saved step instead
    collector._carrier = state["carrier"].clone()


# ====================================================================================================== loop
@main_wrapper(PROG)
def main(argv=None) -> int:
    args = parse_args(argv)
    if args.plot:
        return plot_runs(args.plot, args.plot_out)
    cfg = build_config(args)
    check_logger(cfg)
    torch.set_num_threads(1)
    import torchrl  # noqa: F401  (it sets its logger's level on import: quiet it after)

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its storage logs a line per batch otherwise
    out = Path(cfg.output_dir)
    if not args.resume and (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir()):
        raise InputError(f"{out}: holds a run already; continue it with --resume or pick another --output-dir")
    ckpt = torch.load(newest_checkpoint(out), weights_only=False) if args.resume else None
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "config.json.partial"
    tmp.write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    tmp.replace(out / "config.json")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # env
    tokenizer = load_tokenizer(cfg) if cfg.chunks else None
    env = make_env(cfg, cfg.num_envs, cfg.seed, tokenizer) if cfg.collector_workers == 1 else None
    proof = env if env is not None else make_env(cfg, 1, cfg.seed, tokenizer)

    # models
    actor, critic = make_models(proof, cfg)
    if proof is not env:
        proof.close()

    # loss, optimiser
    adv_module, loss_module, optim = make_loss(cfg, actor, critic)

    frames, batches, updates, wall_before, hold, last_eval = 0, 0, 0, 0.0, None, {}
    if ckpt is not None:
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
        optim.load_state_dict(ckpt["optim"])
        frames, batches, updates = ckpt["frames"], ckpt["batches"], ckpt["updates"]
        wall_before, hold, last_eval = ckpt["wall_s"], ckpt["hold"], ckpt["last_eval"]
        truncate_csv_logs(out, frames)

    # collector
    # a multi-process collector's state_dict carries its own frame count: build it for the whole run then
    collector = make_collector(cfg, env, actor, frames if cfg.collector_workers == 1 else 0, tokenizer)
    if ckpt is not None:
        if cfg.collector_workers == 1 and "env" in ckpt:
            restore_env_state(env, collector, ckpt["env"])
        elif "collector" in ckpt:
            collector.load_state_dict(ckpt["collector"])
        torch.set_rng_state(ckpt["torch_rng"])

    # logger
    logger = make_logger(cfg, out)
    if hold is None:
        hold = hold_baseline(cfg)
        for name, value in hold.items():
            logger.log_scalar(f"eval/hold_{name}", value, 0)

    def train_vecnorm_state() -> dict:
        if env is not None:
            return vecnorm_of(env).state_dict()
        # worker 0's statistics (each worker normalises its own envs), from its TransformedEnv's transform stack
        return vecnorm_entries(cfg, collector.state_dict()["worker0"]["env_state_dict"])

    def run_eval() -> dict:
        video = out / "videos" / f"eval_{frames:010d}.mp4" if cfg.video else None
        t0 = time.perf_counter()
        metrics = evaluate(cfg, actor, train_vecnorm_state(), tokenizer, video)
        for name, value in metrics.items():
            logger.log_scalar(f"eval/{name}", value, frames)
        logger.log_scalar("eval/seconds", time.perf_counter() - t0, frames)
        return metrics

    total_updates = cfg.num_batches * cfg.ppo_epochs * cfg.num_minibatches
    metric_name = TASK_METRIC[cfg.task]
    t_start = time.perf_counter()
    bar = tqdm(total=cfg.num_batches * cfg.frames_per_batch, initial=frames, unit="frame", dynamic_ncols=True,
               desc=f"{cfg.task} {'chunked' if cfg.chunks else 'plain'} s{cfg.seed}")
    stopped = False
    try:  # a failing step must not leave collector workers waiting
        t_collect = time.perf_counter()
        for data in collector:
            log_info = {"train/collect_seconds": time.perf_counter() - t_collect}
            frames += data.numel()
            batches += 1
            bar.update(data.numel())
            ended = data["next", K.DONE][..., 0]
            if ended.any():
                log_info["train/return"] = float(data["next", K.EPISODE_REWARD][..., 0][ended].mean())
                log_info["train/episode_length"] = float(data["next", K.STEP_COUNT][..., 0][ended].float().mean())
            log_info["train/reward"] = float(data["next", K.REWARD].mean())
            if cfg.chunks:
                log_info["train/chunk_triggers_per_step"] = float(data["next", K.CHUNK_TRIGGER].float().mean())

            t_train = time.perf_counter()
            log_info["train/std"] = float(data["scale"].mean())
            info, updates = ppo_update(cfg, data, adv_module, loss_module, optim, updates, total_updates)
            log_info.update(info)
            log_info["train/train_seconds"] = time.perf_counter() - t_train
            collector.update_policy_weights_()

            last = batches == cfg.num_batches or (args.stop_after is not None and batches >= args.stop_after)
            eval_due = cfg.eval_every and (frames // cfg.eval_every) > ((frames - data.numel()) // cfg.eval_every)
            if eval_due or batches == cfg.num_batches:
                last_eval = run_eval()
                bar.set_postfix({"eval_return": f"{last_eval['return']:.1f}",
                                 metric_name: f"{last_eval[metric_name]:.2f}"}, refresh=False)
            for name, value in log_info.items():
                if math.isfinite(value):
                    logger.log_scalar(name, value, frames)
            if (cfg.checkpoint_every and batches % cfg.checkpoint_every == 0) or last:
                state = {"frames": frames, "batches": batches, "updates": updates, "actor": actor.state_dict(),
                         "critic": critic.state_dict(), "optim": optim.state_dict(), "torch_rng": torch.get_rng_state(),
                         "hold": hold, "last_eval": last_eval, "config": cfg.to_dict(),
                         "wall_s": wall_before + time.perf_counter() - t_start}
                if env is not None:
                    state["env"] = env_state(env, collector)
                else:
                    state["collector"] = collector.state_dict()
                save_checkpoint(out, state)
            if args.stop_after is not None and batches >= args.stop_after and batches < cfg.num_batches:
                stopped = True
                break
            if batches >= cfg.num_batches:
                break
            t_collect = time.perf_counter()
    finally:
        bar.close()
        collector.shutdown()
    if env is not None and not env.is_closed:
        env.close()
    seconds = wall_before + time.perf_counter() - t_start
    if stopped:
        print(f"stopped after batch {batches} of {cfg.num_batches}; continue with --resume --output-dir {out}",
              file=sys.stderr)
    result = {
        "task": cfg.task, "chunks": cfg.chunks, "seed": cfg.seed, "num_envs": cfg.num_envs, "frames": frames,
        "batches": batches, "seconds": round(seconds, 1), "stopped": stopped,
        "eval_return": last_eval.get("return"), metric_name: last_eval.get(metric_name),
        "eval_episode_length": last_eval.get("episode_length"), "eval_dropped": last_eval.get("dropped"),
        "hold_return": hold["return"], f"hold_{metric_name}": hold[metric_name],
        "return_minus_hold": None if "return" not in last_eval else last_eval["return"] - hold["return"],
        "tokenizer": (cfg.tokenizer or "vqace.policies.vqace.REFERENCE") if cfg.chunks else None,
        "output_dir": str(out), "logs": str(out / "logs"),
    }
    print(json.dumps(result))
    return 0


def _transform_names(cfg: PPOConfig) -> list[str]:
    """The class names of :func:`make_env`'s transforms, in order (to find one in a worker's state_dict)."""
    first = "ChunkedActionTransform" if cfg.chunks else "PlainActionTransform"
    return [first, "CatTensors", "StableVecNorm", "ClipTransform", "RewardSum", "StepCounter"]


# ====================================================================================================== plot
def read_scalar(run: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, values)`` of one logged scalar of a run (the last value logged at each step)."""
    path = run / "logs" / "scalars" / f"{name}.csv"
    if not path.is_file():
        return np.zeros(0), np.zeros(0)
    rows = {}
    for line in path.read_text().splitlines():
        if line.strip():
            step, value = line.split(",")
            rows[int(float(step))] = float(value)
    steps = np.array(sorted(rows), dtype=np.int64)
    return steps, np.array([rows[s] for s in steps])


def tokenizer_label(tokenizer: str | None) -> str:
    """A short name for a run's tokenizer: ``None`` (the default REFERENCE) -> "", a folder -> its name (the folder
    above a ``model/`` folder)."""
    if not tokenizer:
        return ""
    path = Path(tokenizer)
    return path.parent.name if path.name == "model" and path.parent.name else path.name


def plot_groups(configs: dict) -> list[tuple[str, list, str]]:
    """The runs' curve groups as (label, runs, colour): chunked over the default tokenizer, chunked over each other
    tokenizer (in the order first seen), then plain."""
    extra = ["tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive"]
    by_tokenizer: dict[str, list] = {}
    for run, c in configs.items():
        if c["chunks"]:
            by_tokenizer.setdefault(tokenizer_label(c.get("tokenizer")), []).append(run)
    groups = []
    if "" in by_tokenizer:
        groups.append(("VQ-ACE chunked PPO", by_tokenizer.pop(""), "tab:blue"))
    for i, (name, runs) in enumerate(by_tokenizer.items()):
        groups.append((f"VQ-ACE chunked PPO over {name}", runs, extra[i % len(extra)]))
    plain = [r for r, c in configs.items() if not c["chunks"]]
    if plain:
        groups.append(("plain PPO", plain, "tab:orange"))
    return groups


def plot_runs(runs: list[Path], out: Path | None) -> int:
    """Mean and std over seeds of the eval curves, chunked vs plain, against frames; one PNG per call. The return
    is drawn against each run's own hold-still return (the same eval envs), which takes out how hard its goals are."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = {}
    for run in runs:
        path = run / "config.json"
        if not path.is_file():
            raise InputError(f"{path}: not found; --plot takes run folders of this recipe")
        configs[run] = json.loads(path.read_text())
    tasks = {c["task"] for c in configs.values()}
    if len(tasks) != 1:
        raise InputError(f"--plot: runs of one task at a time, got {sorted(tasks)}")
    task = tasks.pop()
    metric = TASK_METRIC[task]
    out = out or Path("docs/img") / f"ppo_{task}.png"
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    summary = {}
    for label, group, colour in plot_groups(configs):
        summary[label] = {"runs": len(group), "seeds": sorted(configs[r]["seed"] for r in group)}
        for ax, name in zip(axes, ("return", metric)):
            curves = [read_scalar(r, f"eval/{name}") for r in group]
            if name == "return":  # against each run's own hold-still return (its eval envs): goal luck cancels
                holds = [read_scalar(r, "eval/hold_return")[1] for r in group]
                curves = [(s, v - h[0]) for (s, v), h in zip(curves, holds) if len(h)]
            curves = [c for c in curves if len(c[0])]
            if not curves:
                continue
            grid = np.unique(np.concatenate([c[0] for c in curves]))
            grid = grid[grid <= min(c[0].max() for c in curves)]  # where every seed has a value
            ys = np.stack([np.interp(grid, s, v) for s, v in curves])
            mean, std = ys.mean(0), ys.std(0)
            ax.plot(grid, mean, color=colour, label=f"{label} ({len(curves)} seeds)")
            ax.fill_between(grid, mean - std, mean + std, color=colour, alpha=0.25)
            key = "return_minus_hold" if name == "return" else name
            summary[label][f"final_{key}_mean"] = float(mean[-1])
            summary[label][f"final_{key}_std"] = float(std[-1])
            summary[label]["frames"] = int(grid[-1])
    hold = [read_scalar(r, "eval/hold_return")[1] for r in configs]
    hold = [h[0] for h in hold if len(h)]
    axes[0].axhline(0.0, color="grey", linestyle="--", label="hold still")
    if hold:
        summary["hold_return_mean"] = float(np.mean(hold))
    hold_metric = [read_scalar(r, f"eval/hold_{metric}")[1] for r in configs]
    hold_metric = [h[0] for h in hold_metric if len(h)]
    if hold_metric:
        axes[1].axhline(float(np.mean(hold_metric)), color="grey", linestyle="--", label="hold still")
        summary[f"hold_{metric}_mean"] = float(np.mean(hold_metric))
    for ax, name in zip(axes, ("eval return - hold-still return", metric.replace("_", " "))):
        ax.set_xlabel("env frames")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(task.replace("_", " "))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".partial.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(out)
    print(json.dumps({"plot": str(out), "task": task, **summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
