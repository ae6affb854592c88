"""Speed of the vqace envs through TorchRL and of the open-loop evaluator; prints ONE JSON line.

For each task (``ball_rolling``, ``object_picking``, ``cube_reorientation``, ``cube_stacking``; a task whose module is
not available is skipped and listed under ``skipped``):

* ``steps_per_s_n{1,16,64}_<task>``: env transitions per second (N x batched ``env.step`` calls per second) through
  TorchRL's ``EnvBase.step`` with random actions (drawn before timing), control at 50 Hz (10 physics steps per env
  step), the env's default thread count (``min(N, cpu_count)``).
* ``overhead_n64_<task>`` = t_env / t_raw - 1 at N = 64, where raw is the same ``mujoco.batch.Batch`` call the env
  makes (same N, thread count, frame skip and ``stage=mjSTAGE_VEL``, ctrl written from the same actions), with no
  TorchRL or Python env code around it. Env and raw run in interleaved slices on the same physics; the figure is
  the median over slices of the per-slice ratio, so load from other CPU users hits both alike.
* ``evaluator_ratio_<task>``: :class:`vqace.envs.evaluator.OpenLoopEvaluator` (K = 40 sequences, H = 50 control
  steps = 1 s: the paper's MPC size; ``os.cpu_count()`` threads) over ``mujoco.rollout`` called directly (a
  persistent ``Rollout`` pool with the same threads, controls already expanded to physics steps, no costs) on the same controls from the same state;
  median over interleaved repeats. ``evaluator_ms_<task>`` is the evaluator's median time per call;
  ``evaluator_ms_dt10_<task>`` the same call on the 10 ms planning model (``make_env(task, timestep=0.01)``,
  frame skip 2: the same 20 ms control period), from the same 2 ms state.

``--shooting`` prints instead, for ``ball_rolling`` and ``object_picking``, a measurement of the cost's shape (not a
planner): a closed loop of 30 iterations of MJPC-like random shooting around a zero-order shifted plan (N = 16,
sigma 0.1 of half the ctrl range, 5 knots, H = 50 control steps = 1 s, candidate 0 the nominal; the best
candidate's first control is executed), reporting ``shooting_wins_<task>`` (iterations in which a perturbed
candidate beat the nominal), ``shooting_cost_<task>`` (mean executed cost) and ``shooting_hold_cost_<task>`` (the
same 30 steps holding every actuator at its reset target).

Usage: ``.venv/bin/python bench/envs.py [--tasks ball_rolling,...] [--slices 5] [--steps 20] [--shooting]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import vqace.envs  # noqa: E402,F401  (loads triton before mujoco; see vqace/envs/__init__.py)
import mujoco  # noqa: E402
import mujoco.rollout  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from vqace import keys as K  # noqa: E402
from vqace.envs.evaluator import OpenLoopEvaluator  # noqa: E402
from vqace.envs.registry import TASKS, available_tasks, make_env  # noqa: E402

EVAL_K = 40
EVAL_H = 50


def _actions(env, steps: int, seed: int) -> list[torch.Tensor]:
    g = np.random.default_rng(seed)
    a = g.uniform(env.ctrl_low, env.ctrl_high, size=(steps, env.num_envs, env.nu)).astype(np.float32)
    return [torch.from_numpy(x) for x in a]


def time_env(env, actions: list[torch.Tensor]) -> float:
    """Seconds for len(actions) TorchRL steps."""
    td = TensorDict({K.ACTION: actions[0]}, batch_size=env.batch_size)
    t0 = time.perf_counter()
    for a in actions:
        td.set(K.ACTION, a)
        env.step(td)
    return time.perf_counter() - t0


def time_raw(env, actions: list[torch.Tensor]) -> float:
    """Seconds for the same physics calls on the env's Batch, without TorchRL or env code."""
    batch, fs, ctrl = env.batch, env.frame_skip, env.ctrl
    raw = [a.numpy().astype(np.float64) for a in actions]  # the env converts too; keep it out of the raw timing
    stage = mujoco.mjtStage.mjSTAGE_VEL
    t0 = time.perf_counter()
    for a in raw:
        ctrl[:] = a
        batch.step(None, fs, stage)
    return time.perf_counter() - t0


def steps_per_s(task: str, n: int, steps: int, slices: int) -> float:
    env = make_env(task, num_envs=n, seed=0)
    env.reset()
    acts = _actions(env, steps, seed=n)
    time_env(env, acts[:2])  # warm-up
    rates = []
    for _ in range(slices):
        env.reset()
        rates.append(n * steps / time_env(env, acts))
    env.close()
    return statistics.median(rates)


def overhead(task: str, n: int, steps: int, slices: int) -> float:
    env = make_env(task, num_envs=n, seed=0)
    acts = _actions(env, steps, seed=1)
    env.reset()
    time_env(env, acts[:2])
    ratios = []
    for _ in range(slices):
        state = env.get_state()
        t_env = time_env(env, acts)
        env.set_state(state)  # the raw call steps the very same physics
        t_raw = time_raw(env, acts)
        ratios.append(t_env / t_raw - 1.0)
        env.set_state(state)
    env.close()
    return statistics.median(ratios)


def evaluator_ms_planning(task: str, repeats: int, timestep: float = 0.01) -> float:
    """Median ms of one evaluator call (K x H) on a ``timestep`` planning model, from a 2 ms env's state."""
    env = make_env(task, num_envs=1, seed=0)
    env.reset()
    for _ in range(5):
        env.rand_step()
    st = env.get_state()
    coarse = make_env(task, num_envs=1, seed=0, timestep=timestep)
    g = np.random.default_rng(0)
    controls = g.uniform(env.ctrl_low, env.ctrl_high, size=(EVAL_K, EVAL_H, env.nu))
    times = []
    with OpenLoopEvaluator(coarse, nthread=os.cpu_count() or 1) as ev:
        ev.evaluate(st, controls)
        for _ in range(repeats):
            t0 = time.perf_counter()
            ev.evaluate(st, controls)
            times.append(time.perf_counter() - t0)
    env.close()
    coarse.close()
    return statistics.median(times) * 1e3


def shooting(task: str, iters: int = 30, n: int = 16, sigma: float = 0.1, knots: int = 5) -> dict:
    """See the module docstring (``--shooting``)."""
    env = make_env(task, num_envs=1, seed=0)
    env.reset()
    start = env.get_state()
    rng = np.random.default_rng(0)
    half = 0.5 * (env.ctrl_high - env.ctrl_low)
    nominal = np.repeat(env.ctrl[0][None], EVAL_H, axis=0)
    hold = torch.as_tensor(env.ctrl[0][None].copy(), dtype=env.dtype)
    wins, costs, hold_costs = 0, [], []
    with OpenLoopEvaluator(env) as ev:
        for _ in range(iters):
            noise = rng.normal(0.0, sigma, size=(n, knots, env.nu)) * half
            noise[0] = 0.0
            cand = np.clip(nominal[None] + np.repeat(noise, EVAL_H // knots, axis=1), env.ctrl_low, env.ctrl_high)
            best = int(np.argmin(ev.evaluate(env.get_state(), cand).costs.sum(axis=1)))
            wins += best != 0
            nominal = np.concatenate([cand[best][1:], cand[best][-1:]])
            act = torch.as_tensor(cand[best][:1], dtype=env.dtype)
            costs.append(float(env.step(TensorDict({K.ACTION: act}, batch_size=[1]))["next", K.COST][0, 0]))
    env.set_state(start)
    for _ in range(iters):
        hold_costs.append(float(env.step(TensorDict({K.ACTION: hold}, batch_size=[1]))["next", K.COST][0, 0]))
    env.close()
    return {f"shooting_wins_{task}": wins, f"shooting_iterations_{task}": iters,
            f"shooting_cost_{task}": round(float(np.mean(costs)), 4),
            f"shooting_hold_cost_{task}": round(float(np.mean(hold_costs)), 4)}


def evaluator_ratio(task: str, repeats: int) -> tuple[float, float]:
    env = make_env(task, num_envs=1, seed=0)
    env.reset()
    for _ in range(5):
        env.rand_step()
    st = env.get_state()
    state, goal = st["physics"].numpy()[0], st["goal"].numpy()[0]
    g = np.random.default_rng(0)
    controls = g.uniform(env.ctrl_low, env.ctrl_high, size=(EVAL_K, EVAL_H, env.nu))
    m = env.model
    nthread = os.cpu_count() or 1  # the evaluator's default: every core
    # the direct call: same state, same controls expanded to physics steps, same thread count
    initial = np.repeat(state[None, env.full_state_columns], EVAL_K, axis=0)
    warm = np.repeat(state[None, env.warmstart_columns], EVAL_K, axis=0)
    substep = np.repeat(controls, env.frame_skip, axis=1)
    datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
    pool = mujoco.rollout.Rollout(nthread=nthread if nthread > 1 else 0)
    ev = OpenLoopEvaluator(env, nthread=nthread)
    ev.evaluate(state, controls, goal)
    pool.rollout(m, datas, initial, substep, initial_warmstart=warm)
    ratios, times = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ev.evaluate(state, controls, goal)
        t_eval = time.perf_counter() - t0
        t0 = time.perf_counter()
        pool.rollout(m, datas, initial, substep, initial_warmstart=warm)
        t_direct = time.perf_counter() - t0
        ratios.append(t_eval / t_direct)
        times.append(t_eval)
    ev.close()
    pool.close()
    env.close()
    return statistics.median(ratios), statistics.median(times) * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=",".join(TASKS), help="comma-separated task names")
    p.add_argument("--slices", type=int, default=5, help="timed slices per figure (median)")
    p.add_argument("--steps", type=int, default=20, help="env steps per slice")
    p.add_argument("--repeats", type=int, default=5, help="evaluator repeats (median)")
    p.add_argument("--shooting", action="store_true", help="the random-shooting measurement instead of speed")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.shooting:
        out = {}
        for task in ("ball_rolling", "object_picking"):
            out.update(shooting(task))
        print(json.dumps(out))
        return
    wanted = [t for t in args.tasks.split(",") if t]
    avail = set(available_tasks())
    out: dict = {"cpu_count": os.cpu_count(), "eval_k": EVAL_K, "eval_h": EVAL_H,
                 "skipped": [t for t in wanted if t not in avail]}
    for task in wanted:
        if task not in avail:
            continue
        for n in (1, 16, 64):
            steps = args.steps * (4 if n == 1 else 1)
            out[f"steps_per_s_n{n}_{task}"] = round(steps_per_s(task, n, steps, args.slices), 1)
        out[f"overhead_n64_{task}"] = round(overhead(task, 64, args.steps, args.slices), 4)
        ratio, ms = evaluator_ratio(task, args.repeats)
        out[f"evaluator_ratio_{task}"] = round(ratio, 4)
        out[f"evaluator_ms_{task}"] = round(ms, 1)
        out[f"evaluator_ms_dt10_{task}"] = round(evaluator_ms_planning(task, args.repeats), 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
