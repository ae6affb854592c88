"""Speed of one planning iteration against the bare batched rollout it cannot avoid; prints ONE JSON line.

Ball rolling, N = 40 candidates, a 1-s horizon (H = 50 control steps), the task's own physics timestep unless
``--planning-timestep``; both planners run closed loop on one env for ``--iterations`` steps after ``--warmup``:

* ``iteration_ms_spline_n40`` / ``iteration_ms_latent_n40``: median wall time of a planning iteration (shift,
  sample, decode, roll out, score, keep the best: what ``("mpc", "planning_ms")`` reports).
* ``rollout_ms_n40``: median time of :meth:`vqace.envs.evaluator.OpenLoopEvaluator.evaluate` (``mujoco.rollout``
  on every core plus the task's vectorised cost) of the same 40 control sequences from the same state, run right
  after each iteration, so that load from other CPU users hits both alike.
* ``iteration_ratio_spline`` / ``iteration_ratio_latent``: median over iterations of iteration / rollout (bound
  1.15, goal 1.05: the sampling and the decode must hide behind the physics); ``latent_vs_spline``: the ratio of
  the two planners' median iterations (bound 1.1). Both planners plan from the same states, interleaved (the
  spline planner's plan drives the env), so that both see the same contacts and the same machine load.

The latent planner uses ``vqace.policies.vqace.REFERENCE`` when it is shipped, else ``--tokenizer``, else a randomly
initialised tokenizer of the small preset (speed does not depend on the weights; the JSON names which).

Usage: ``.venv/bin/python bench/mpc.py [--iterations 15] [--warmup 2] [--samples 40] [--tokenizer PATH]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import vqace.envs  # noqa: E402,F401  (loads triton before mujoco; see vqace/envs/__init__.py)
import numpy as np  # noqa: E402
import torch  # noqa: E402

from vqace import keys as K  # noqa: E402
from vqace.envs import make_env  # noqa: E402
from vqace.errors import InputError  # noqa: E402
from vqace.policies.mpc import (  # noqa: E402
    LatentSampling, LatentSamplingConfig, PredictiveSampling, PredictiveSamplingConfig,
)


def tokenizer_for_bench(path: str | None):
    from vqace.policies.mpc.latent_sampling import resolve_tokenizer
    from vqace.policies.vqace import VQACEConfig, VQACETokenizer

    if path:
        return resolve_tokenizer(path), path
    try:
        return resolve_tokenizer(None), "vqace.policies.vqace.REFERENCE"
    except InputError:
        torch.manual_seed(0)
        return VQACETokenizer(VQACEConfig.small()).eval(), "random init, small preset"


def bare_rollout_ms(planner, state: np.ndarray, goal: np.ndarray) -> float:
    """Time of evaluating the planner's latest candidates again from ``state``, with nothing around it."""
    controls = planner.last_controls[0]  # (N, H, nu)
    n = controls.shape[0]
    start = time.perf_counter()
    planner.evaluator.evaluate(np.repeat(state, n, 0), controls, np.repeat(goal, n, 0))
    return (time.perf_counter() - start) * 1e3


def measure(planners: dict, env, warmup: int, iterations: int) -> dict[str, tuple[list[float], list[float]]]:
    """Every planner plans from the same closed-loop states (the first one's plan drives the env), interleaved, and
    after each iteration its candidates are evaluated again bare from the same state."""
    res = {name: ([], []) for name in planners}
    td = env.reset()
    for i in range(warmup + iterations):
        state = td[K.SIM_STATE].numpy().copy()
        goal = td[K.GOAL].numpy().astype(np.float64)
        outs = {}
        for name, planner in planners.items():
            outs[name] = planner(td.clone())
            rollout = bare_rollout_ms(planner, state, goal)
            if i >= warmup:
                res[name][0].append(float(outs[name][K.MPC_PLANNING_MS].item()))
                res[name][1].append(rollout)
        td = env.step(outs[next(iter(planners))])["next"]
        if bool(td[K.DONE].any()):
            td = env.reset()
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=15)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--samples", type=int, default=40)
    p.add_argument("--planning-timestep", type=float)
    p.add_argument("--tokenizer")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    task = "ball_rolling"
    common = dict(task=task, num_samples=args.samples, horizon=1.0, planning_timestep=args.planning_timestep)
    tok, tok_name = tokenizer_for_bench(args.tokenizer)
    env = make_env(task, num_envs=1, seed=0, emit_state=True)
    spline = PredictiveSampling(PredictiveSamplingConfig(**common))
    latent = LatentSampling(LatentSamplingConfig(**common), tokenizer=tok)
    res = measure({"spline": spline, "latent": latent}, env, args.warmup, args.iterations)
    n = args.samples
    out = {
        "task": task, "samples": n, "horizon_s": 1.0, "iterations": args.iterations,
        "planning_timestep": args.planning_timestep or float(env.model.opt.timestep), "tokenizer": tok_name,
        f"iteration_ms_spline_n{n}": round(statistics.median(res["spline"][0]), 2),
        f"iteration_ms_latent_n{n}": round(statistics.median(res["latent"][0]), 2),
        f"rollout_ms_n{n}": round(statistics.median(res["spline"][1] + res["latent"][1]), 2),
        "iteration_ratio_spline": round(statistics.median(a / b for a, b in zip(*res["spline"])), 4),
        "iteration_ratio_latent": round(statistics.median(a / b for a, b in zip(*res["latent"])), 4),
        "latent_vs_spline": round(statistics.median(res["latent"][0]) / statistics.median(res["spline"][0]), 4),
        "latent_decoded_rows_per_iteration": round(latent.decoded_rows / max(1, latent.iterations), 2),
        "latent_decode_ms_per_iteration": round(latent.decode_ms / max(1, latent.iterations), 2),
    }
    spline.close()
    latent.close()
    env.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
