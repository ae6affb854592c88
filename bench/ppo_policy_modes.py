"""A trained PPO run's final policy, played deterministically and sampled; ONE JSON line per run.

The recipe evaluates the deterministic actor (``ExplorationType.DETERMINISTIC``, as TorchRL's PPO examples do).
For the chunked arm that may be a different policy from the one PPO trained: a chunk starts only when
``max(x_s + u_s) > 1``, and the deterministic ``u_s`` might never push ``x_s`` (drawn from U(0, 1)) over the
threshold, while sampled actions do (a uniformly random ``u_s`` about once per 10 steps). This plays the newest checkpoint of each run
directory given (``recipes/ppo_chunked.py --output-dir DIR``) in the recipe's eval envs (its ``evaluate``: the
training envs' normalisation statistics, frozen) two ways:

* ``deterministic``: the recipe's evaluation;
* ``random``: actions sampled from the policy, as during training (``--samples`` draws, torch seeds 0, 1, ...).

Per run and mode: the return minus the hold-still return of the same eval envs, the task metric (reorientation:
consecutive successes; stacking: success rate), the share of dropped episodes, and for the chunked arm the chunks
started per step (``chunk_triggers_per_step``).

Usage: ``.venv/bin/python bench/ppo_policy_modes.py RUN_DIR [RUN_DIR ...] [--envs 16] [--samples 3]``.
"""

from __future__ import annotations

import argparse
import dataclasses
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


def vecnorm_state(recipe, cfg, ckpt: dict) -> dict:
    """The training envs' normalisation statistics saved in a checkpoint (worker 0's with several workers)."""
    state = ckpt["env"]["transform"] if "env" in ckpt else ckpt["collector"]["worker0"]["env_state_dict"]
    return recipe.vecnorm_entries(cfg, state)


def modes(recipe, run: Path, envs: int | None, samples: int) -> dict:
    saved = run / "config.json"
    if not saved.is_file():
        raise recipe.InputError(f"{saved}: not found; give a run directory of recipes/ppo_chunked.py")
    cfg = recipe.PPOConfig.from_dict(json.loads(saved.read_text()), where=str(saved))
    cfg = dataclasses.replace(cfg, video=False, eval_envs=envs or cfg.eval_envs)
    ckpt_path = recipe.newest_checkpoint(run)
    ckpt = torch.load(ckpt_path, weights_only=False)
    tokenizer = recipe.load_tokenizer(cfg) if cfg.chunks else None
    proof = recipe.make_env(cfg, 1, cfg.seed, tokenizer)
    actor, _ = recipe.make_models(proof, cfg)
    proof.close()
    actor.load_state_dict(ckpt["actor"])
    norm = vecnorm_state(recipe, cfg, ckpt)
    hold = recipe.hold_baseline(cfg)
    metric = recipe.TASK_METRIC[cfg.task]
    out = {"run": str(run), "task": cfg.task, "chunks": cfg.chunks, "seed": cfg.seed, "frames": ckpt["frames"],
           "eval_envs": cfg.eval_envs, "hold_return": round(hold["return"], 2)}
    for mode, draws in (("deterministic", 1), ("random", samples)):
        rows = []
        for i in range(draws):
            torch.manual_seed(i)
            rows.append(recipe.evaluate(cfg, actor, norm, tokenizer, None, exploration=mode))
        diffs = [r["return"] - hold["return"] for r in rows]
        out[f"{mode}_return_minus_hold"] = round(statistics.mean(diffs), 2)
        if draws > 1:
            out[f"{mode}_return_minus_hold_std"] = round(statistics.pstdev(diffs), 2)
        for name in (metric, "dropped", "chunk_triggers_per_step"):
            if name in rows[0]:
                out[f"{mode}_{name}"] = round(statistics.mean(r[name] for r in rows), 4)
    return out


def main(argv=None) -> int:
    recipe = load_recipe()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="run directories of recipes/ppo_chunked.py")
    p.add_argument("--envs", type=int, default=None, help="eval envs (episodes per draw; default: the run's)")
    p.add_argument("--samples", type=int, default=3, help="draws of the sampled policy (torch seeds 0..S-1)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(1)
    try:
        for run in args.runs:
            print(json.dumps(modes(recipe, run, args.envs, args.samples)), flush=True)
    except recipe.InputError as exc:
        print(f"ppo_policy_modes: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
