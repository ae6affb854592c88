"""Speed of PPO's data collection against the bare batched env, and of the whole training loop; prints ONE JSON line.

Cube reorientation (the CPU goal variant of ``recipes/ppo_chunked.yaml``), N = 64 envs stepped in one thread:

* ``env_steps_per_s_n64``: the bare task env (:func:`vqace.envs.make_env`, the plain collector's seed) stepped with
  ``step_and_maybe_reset`` through the very targets the plain arm sent, right after each plain batch: the same
  states and contacts, so the physics costs the same (a fixed action would step a quieter hand): what collection
  cannot beat.
* ``collect_steps_per_s_plain_n64`` / ``collect_steps_per_s_chunked_n64``: frames per second of TorchRL's
  ``Collector`` over the recipe's env (``recipes/ppo_chunked.py`` ``make_env``: the action transform, ``CatTensors``,
  ``VecNormV2``, counters) with the recipe's stochastic actor in the loop, plain and chunked (the chunked arm decodes
  the triggered envs' chunks with ``vqace.policies.vqace.REFERENCE``). The arms move the hand differently (the
  chunked arm plays the chunk plus a small residual, the untrained plain arm random targets), so their physics
  costs differ too.
* ``chunked_vs_plain`` (bound 0.85: decoding chunks must stay cheap) and ``plain_vs_env`` (bound 0.7: TorchRL's
  collection and the actor must not cost more than the physics); medians over ``--rounds`` rounds, each of which
  times the three one after the other, so that load from other CPU users hits all three alike.
* ``train_frames_per_s``: frames per second of the whole loop (collect one batch of N x ``--steps`` frames with the
  chunked arm, then the recipe's PPO update of it: GAE, 5 epochs x 4 minibatches), median over rounds.

Usage: ``.venv/bin/python bench/ppo.py [--num-envs 64] [--steps 32] [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import vqace.envs  # noqa: E402,F401  (loads triton before mujoco; see vqace/envs/__init__.py)
import torch  # noqa: E402

from vqace import keys as K  # noqa: E402


def load_recipe():
    spec = importlib.util.spec_from_file_location("ppo_chunked_recipe", REPO / "recipes" / "ppo_chunked.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


class Shadow:
    """The bare task env with the seed of the plain collector's env, stepped with the targets the plain arm sent:
    the same states, contacts and resets, so that the comparison isolates what collection adds to the physics."""

    def __init__(self, cfg) -> None:
        from vqace.envs import make_env

        self.cfg = cfg
        self.env = make_env(cfg.task, num_envs=cfg.num_envs, seed=0, nthread=cfg.nthread,
                            max_episode_steps=cfg.max_episode_steps, **cfg.env_kwargs)
        self.td = self.env.reset()
        self.low = torch.as_tensor(self.env.ctrl_low, dtype=self.env.dtype)
        self.high = torch.as_tensor(self.env.ctrl_high, dtype=self.env.dtype)

    def replay(self, data) -> float:
        """Step the plain batch's actions ``(N, T, nu)`` in [-1, 1] as absolute targets; returns steps per second."""
        from vqace.envs.transforms import scale_to_range

        targets = scale_to_range(data[K.ACTION].clamp(-1.0, 1.0), self.low, self.high)  # PlainActionTransform's map
        steps = targets.shape[1]
        t0 = time.perf_counter()
        for t in range(steps):
            self.td.set(K.ACTION, targets[:, t])
            _, self.td = self.env.step_and_maybe_reset(self.td)
        return self.cfg.num_envs * steps / (time.perf_counter() - t0)


def collector_rate(recipe, cfg, tokenizer, train: bool = False) -> callable:
    """A timer of one batch of the recipe's collector (its env, its actor); with ``train`` also the PPO update.
    Returns ``(frames per second, the batch)``."""
    torch.manual_seed(0)
    env = recipe.make_env(cfg, cfg.num_envs, 0, tokenizer)
    actor, critic = recipe.make_models(env, cfg)
    collector = recipe.make_collector(cfg, env, actor, 0, tokenizer)
    batches = iter(collector)
    adv_module, loss_module, optim = recipe.make_loss(cfg, actor, critic)

    def timed():
        t0 = time.perf_counter()
        data = next(batches)
        if train:
            recipe.ppo_update(cfg, data, adv_module, loss_module, optim, 0, 10**9)
            collector.update_policy_weights_()
        return data.numel() / (time.perf_counter() - t0), data

    return timed


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=32, help="steps per env per timed batch")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1, help="untimed rounds first")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    recipe = load_recipe()
    import torchrl  # noqa: F401  (it sets its logger's level on import: quiet it after)

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    n = args.num_envs
    rounds = args.rounds + args.warmup
    common = dict(task="cube_reorientation", num_envs=n, steps_per_batch=args.steps, nthread=1,
                  total_frames=n * args.steps * (rounds + 1), env_kwargs={"goals": "face90"}, hidden=[128, 128])
    plain_cfg = recipe.PPOConfig(chunks=False, **common)
    chunked_cfg = recipe.PPOConfig(chunks=True, **common)
    tokenizer = recipe.load_tokenizer(chunked_cfg)
    shadow = Shadow(plain_cfg)
    timers = {
        "plain": collector_rate(recipe, plain_cfg, None),
        "chunked": collector_rate(recipe, chunked_cfg, tokenizer),
        "train": collector_rate(recipe, chunked_cfg, tokenizer, train=True),
    }
    rates = {name: [] for name in (*timers, "env")}
    ratio_cp, ratio_pe = [], []
    for r in range(rounds):
        got = {}
        got["plain"], plain_batch = timers["plain"]()
        got["env"] = shadow.replay(plain_batch)
        got["chunked"], _ = timers["chunked"]()
        got["train"], _ = timers["train"]()
        if r < args.warmup:
            continue
        for name, value in got.items():
            rates[name].append(value)
        ratio_cp.append(got["chunked"] / got["plain"])
        ratio_pe.append(got["plain"] / got["env"])
    med = {name: statistics.median(values) for name, values in rates.items()}
    print(json.dumps({
        f"env_steps_per_s_n{n}": round(med["env"], 1),
        f"collect_steps_per_s_plain_n{n}": round(med["plain"], 1),
        f"collect_steps_per_s_chunked_n{n}": round(med["chunked"], 1),
        "chunked_vs_plain": round(statistics.median(ratio_cp), 3),
        "plain_vs_env": round(statistics.median(ratio_pe), 3),
        "train_frames_per_s": round(med["train"], 1),
        "bounds": {"chunked_vs_plain": 0.85, "plain_vs_env": 0.7},
        "num_envs": n, "steps": args.steps, "rounds": args.rounds, "task": "cube_reorientation",
        "tokenizer": "vqace.policies.vqace.REFERENCE",
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
