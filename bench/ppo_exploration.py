"""What each PPO arm explores before it learns: the eval return of untrained action distributions; ONE JSON line.

The recipe's eval episodes (``recipes/ppo_chunked.py``: its env, ``eval_envs`` envs at the seed ``seed + 10000``,
``max_episode_steps`` steps, its ``episode_metrics``) under policies that read no observation:

* ``hold``: every actuator at its reset target (the recipe's hold-still baseline);
* ``plain_mean``: the plain arm's action 0, what its freshly initialised actor plays deterministically (the middle
  of every joint's range);
* ``plain_init``: the plain arm with i.i.d. ``tanh(N(0, 1))`` actions each step, the distribution its actor samples
  from at initialisation (pre-tanh std ``init_std`` = 1, mean 0);
* ``chunked_init``: the chunked arm under the same draws for ``[a_hand; u_s]`` (``u_s`` scaled to ``u_max``);
* ``chunked_chunks_only``: the chunked arm with no residual and random ``u_s`` as above: the human chunks alone,
  picked at random (the chunked arm's deterministic initial action, 0, never triggers and is ``hold``).

Per policy: the mean over ``--seeds`` of the return minus that seed's hold return, the mean drop and success
figures, and ``hand_excursion_rad``, the hand targets' mean absolute distance from their reset values over the
steps (how far the arm moves the fingers). It says how far from holding still each arm's early exploration lands,
and whether the decoded chunks, played at random, keep the cube in hand.

Usage: ``.venv/bin/python bench/ppo_exploration.py [--task cube_reorientation] [--preset quick] [--seeds 0 1 2]
[--set FIELD=VALUE ...]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import vqace.envs  # noqa: E402,F401  (loads triton before mujoco; see vqace/envs/__init__.py)
import torch  # noqa: E402

from bench.ppo import load_recipe  # noqa: E402
from vqace import keys as K  # noqa: E402
from vqace.envs.transforms import scale_to_range  # noqa: E402
from vqace.hand.joints import NUM_JOINTS as H  # noqa: E402

POLICIES = ("hold", "plain_mean", "plain_init", "chunked_init", "chunked_chunks_only")


def random_policy(spec, gen: torch.Generator, hand_residual: bool = True, nu: int | None = None):
    """``[a; u_s]`` = bounds-scaled ``tanh(N(0, 1))`` draws (hand residual zeroed when ``hand_residual`` is off)."""
    low, high = spec.space.low, spec.space.high

    def policy(td):
        a = scale_to_range(torch.tanh(torch.randn(low.shape, generator=gen)).to(low.dtype), low, high)
        if not hand_residual:
            a[..., :nu] = 0.0
        td.set(K.ACTION, a)
        return td

    return policy


def episode(recipe, cfg, name: str, tokenizer, seed: int) -> dict[str, float]:
    if name == "hold":
        return {**recipe.hold_baseline(cfg), "hand_excursion": 0.0}
    chunks = name.startswith("chunked")
    arm = recipe.PPOConfig.from_dict({**cfg.to_dict(), "chunks": chunks}, where="bench")
    env = recipe.make_env(arm, cfg.eval_envs, cfg.seed + recipe.EVAL_SEED_OFFSET, tokenizer if chunks else None)
    gen = torch.Generator().manual_seed(seed)
    if name == "plain_mean":
        def policy(td):
            td.set(K.ACTION, torch.zeros(env.action_spec.shape))
            return td
    else:
        policy = random_policy(env.action_spec, gen, hand_residual=name != "chunked_chunks_only",
                               nu=env.base_env.nu)
    excursion = []

    def record(e, _td):  # the hand targets' mean distance from their reset values, this step (rad)
        excursion.append(float((torch.as_tensor(e.base_env.ctrl[:, :H]) - ctrl0).abs().mean()))

    try:
        with torch.no_grad():
            td = env.reset()
            ctrl0 = torch.as_tensor(env.base_env.ctrl[:, :H]).clone()
            td = env.rollout(cfg.max_episode_steps, policy=policy, tensordict=td, auto_reset=False,
                             break_when_any_done=False, break_when_all_done=True, callback=record)
    finally:
        env.close()
    return {**recipe.episode_metrics(td.cpu(), cfg.task), "hand_excursion": statistics.mean(excursion)}


def main(argv=None) -> int:
    recipe = load_recipe()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="cube_reorientation", choices=recipe.TASKS)
    p.add_argument("--preset", default="quick")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="a PPOConfig field over the preset (e.g. eval_envs=4), as the recipe's --set")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    tokenizer = None
    per_seed: dict[str, list[dict[str, float]]] = {name: [] for name in POLICIES}
    for seed in args.seeds:
        cfg = recipe.build_config(recipe.parse_args(["--preset", args.preset, "--task", args.task, "--seed",
                                                     str(seed), "--no-video"]
                                                    + [x for o in args.overrides for x in ("--set", o)]))
        if tokenizer is None:
            tokenizer = recipe.load_tokenizer(cfg)
        for name in POLICIES:
            per_seed[name].append(episode(recipe, cfg, name, tokenizer, seed))
    out: dict[str, object] = {"task": args.task, "preset": args.preset, "seeds": args.seeds}
    metric = recipe.TASK_METRIC[args.task]
    for name, rows in per_seed.items():
        diffs = [r["return"] - h["return"] for r, h in zip(rows, per_seed["hold"])]
        out[f"{name}_return_minus_hold"] = round(statistics.mean(diffs), 2)
        out[f"{name}_return_minus_hold_std"] = round(statistics.pstdev(diffs), 2)
        out[f"{name}_hand_excursion_rad"] = round(statistics.mean(r["hand_excursion"] for r in rows), 4)
        out[f"{name}_dropped"] = round(statistics.mean(r["dropped"] for r in rows), 3)
        out[f"{name}_{metric}"] = round(statistics.mean(r[metric] for r in rows), 3)
    out["hold_return"] = [round(h["return"], 2) for h in per_seed["hold"]]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
