"""The paper's sampling-MPC experiments (issue 10, part 4) as cells that resume, shard and plot.

    python recipes/mpc_experiments.py --experiment nsweep --quick --jobs 2 --output-dir outputs/mpc/quick --plot
    python recipes/mpc_experiments.py --experiment nsweep --shard 0/4 --output-dir outputs/mpc/full   # 4 processes
    python recipes/mpc_experiments.py --experiment penalty --output-dir outputs/mpc/full
    python recipes/mpc_experiments.py --experiment tune --task ball_rolling --planners spline --output-dir outputs/mpc/tune
    python recipes/mpc_experiments.py --experiment timestep --output-dir outputs/mpc/timestep
    python recipes/mpc_experiments.py --plot --output-dir outputs/mpc/full      # figures and tables only

Experiments (a cell is one episode of one planner on one seed; every seed also has a ``hold`` cell, the same
episode with every actuator held at its initial target, run once and shared by all planners):

- ``nsweep`` (paper Fig. 6): task x {spline, latent} x N in {10, 20, 40, 100, 200} x seeds 0-6, protocol (a).
- ``penalty`` (paper Fig. 5): task x {latent, spline, latent-unconditional, vae} x N = 40 x seeds 0-9, protocol (b)
  with the same ``--compute-penalty R`` for all (default 0.1, see :data:`PENALTY_R`).
- ``tune``: the planners' grids of :data:`TUNE_GRID` on the tuning seeds 100-104, N = 16, 2-s episodes.
- ``timestep``: ball rolling, {spline, latent}, N = 40, seeds 0-2 with the 2 ms and the 10 ms planning model.

Episodes: 5 s ball rolling, 10 s object picking; the planning model steps at 10 ms
(``--planning-timestep``, MJPC's range; the driven env keeps its 2 ms physics). ``--quick``: N in {10, 40, 200},
3 seeds, 2-s episodes. Each cell runs through ``recipes/mpc.py``'s machinery (its planner settings from
``recipes/mpc.yaml``, planners, hold baseline and metrics) and appends one JSON line to ``DIR/results.jsonl`` when
it finishes; cells already there are skipped (resume). ``--shard i/n`` runs every n-th cell from the i-th (0-based),
so n processes (or cluster jobs) on the same folder split the work; ``--jobs J`` starts J such processes itself and
waits for them. ``--plot`` reads ``DIR/results.jsonl`` and writes
``mpc_nsweep.png`` (cost / hold cost vs N, mean and std over seeds, one panel per task) and ``mpc_penalty.png``
(cost and success rate per planner) under ``--plot-dir`` (default docs/img), and prints markdown tables. The last
line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import logging
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vqace import keys as K
from vqace.cli import main_wrapper
from vqace.errors import InputError

PROG = "mpc_experiments"
RESULTS_FILE = "results.jsonl"
HOLD = "hold"
TASKS = ("ball_rolling", "object_picking")
SECONDS = {"ball_rolling": 5.0, "object_picking": 10.0}
TUNE_SECONDS = 2.0
QUICK_SECONDS = 2.0
PLANNING_TIMESTEP = 0.01  # MJPC plans at 5-10 ms; the 2 ms physics step would do 5x the work
NSWEEP_SAMPLES, QUICK_SAMPLES = (10, 20, 40, 100, 200), (10, 40, 200)
PENALTY_SAMPLES = 40
TUNE_SAMPLES = 16
#: R of the penalty experiment: planning time is paid at a tenth in simulated time. One shared thread here plans
#: N = 40 in about 0.2-0.4 s, 10-20 control periods: at R = 1 every planner would replan at 2-5 Hz, where the paper's
#: planners (multi-threaded on an i9) ran at 30-50 Hz; R = 0.1 keeps the fastest near that rate and still charges a
#: slower planner in proportion.
PENALTY_R = 0.1
TUNE_SEEDS = tuple(range(100, 105))
#: The latent planner's p and sigma grid, the same on both tasks.
LATENT_GRID = {"flip_prob": [0.05, 0.1, 0.2], "sigma": [0.02, 0.05, 0.1, 0.2]}
#: (task, planner) -> the settings tried on the tuning seeds (``--set`` fields on top of recipes/mpc.yaml). The latent
#: planners' wrist / arm splines (other_sigma, other_knots) follow the task's spline choice, set in mpc.yaml.
TUNE_GRID = {
    ("ball_rolling", "spline"): {"sigma": [0.05, 0.1, 0.2], "num_knots": [4, 10]},
    ("ball_rolling", "latent"): LATENT_GRID,
    ("object_picking", "spline"): {"sigma": [0.03, 0.1], "num_knots": [4, 10]},
    ("object_picking", "latent"): LATENT_GRID,
}
EXPERIMENTS = ("nsweep", "penalty", "tune", "timestep")

log = logging.getLogger(PROG)


def load_mpc_recipe():
    """``recipes/mpc.py`` as a module (recipes are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("mpc_recipe", Path(__file__).with_name("mpc.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


mpc = load_mpc_recipe()


@dataclass(frozen=True)
class Cell:
    """One episode: a planner (or ``hold``) on one seed of one task."""

    experiment: str
    task: str
    planner: str
    seed: int
    seconds: float
    samples: int | None = None
    planning_timestep: float | None = None
    compute_penalty: float | None = None
    setting: tuple = field(default=())  # ((field, value), ...) on top of recipes/mpc.yaml

    @property
    def key(self) -> str:
        """The cell's identity in results.jsonl: the episode, not the experiment, so experiments that need the same
        episode share it (every planner shares its seed's hold episode; ``timestep`` shares the 10 ms cells of
        ``nsweep`` at N = 40)."""
        if self.planner == HOLD:
            return f"hold/{self.task}/seed{self.seed}/{self.seconds:g}s"
        setting = ",".join(f"{k}={v}" for k, v in self.setting) or "-"
        return (f"{self.task}/{self.planner}/N{self.samples}/seed{self.seed}/{self.seconds:g}s/"
                f"dt{self.planning_timestep}/R{self.compute_penalty}/{setting}")


def grid(fields: dict[str, list]) -> list[tuple]:
    """Every combination of ``fields``' values, as ``((field, value), ...)`` tuples."""
    names = list(fields)
    return [tuple(zip(names, values)) for values in itertools.product(*(fields[n] for n in names))]


def enumerate_cells(args) -> list[Cell]:
    """The experiment's cells in run order: seed-major (a partial run covers every N and planner of its seeds),
    each seed's hold episode first."""
    exp, quick = args.experiment, args.quick
    tasks = args.task or (["ball_rolling"] if exp == "timestep" else list(TASKS))
    default_planners = {"nsweep": ["spline", "latent"], "penalty": ["latent", "spline", "latent-unconditional", "vae"],
                        "tune": None, "timestep": ["spline", "latent"]}[exp]
    if exp == "nsweep":
        samples = QUICK_SAMPLES if quick else NSWEEP_SAMPLES
        seeds = range(3 if quick else 7)
    elif exp == "penalty":
        samples, seeds = (PENALTY_SAMPLES,), range(3 if quick else 10)
    elif exp == "tune":
        samples, seeds = (TUNE_SAMPLES,), TUNE_SEEDS
    else:
        samples, seeds = (PENALTY_SAMPLES,), range(3)
    samples = args.samples or samples
    seeds = args.seeds if args.seeds is not None else list(seeds)
    timesteps = [0.002, PLANNING_TIMESTEP] if exp == "timestep" else [args.planning_timestep]
    penalty = args.compute_penalty if exp == "penalty" else None
    cells = []
    for seed in seeds:
        for task in tasks:
            seconds = args.seconds or (QUICK_SECONDS if quick else TUNE_SECONDS if exp == "tune" else SECONDS[task])
            cells.append(Cell(exp, task, HOLD, seed, seconds))
            planners = default_planners or [p for (t, p) in TUNE_GRID if t == task]
            if args.planners:
                planners = [p for p in planners if p in args.planners] if default_planners is None else args.planners
            for n in samples:
                for dt in timesteps:
                    for planner in planners:
                        settings = grid(TUNE_GRID[(task, planner)]) if exp == "tune" else [()]
                        for setting in settings:
                            cells.append(Cell(exp, task, planner, seed, seconds, n, dt, penalty, setting))
    return cells


def shard(cells: list[Cell], spec: str | None) -> list[Cell]:
    """Every n-th cell from the i-th for ``spec`` = ``"i/n"`` (0 <= i < n)."""
    if spec is None:
        return cells
    i, sep, n = spec.partition("/")
    try:
        i, n = int(i), int(n)
    except ValueError:
        i = n = -1
    if not sep or not (0 <= i < n):
        raise InputError(f"--shard: expected i/n with 0 <= i < n, got {spec!r}")
    return cells[i::n]


def read_results(path: Path) -> list[dict]:
    """The rows of a results.jsonl; a torn last line (a run killed while writing) is skipped with a warning."""
    if not path.exists():
        return []
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("%s:%d: not a JSON line (an interrupted write?), skipped", path, number)
    return rows


def append_row(path: Path, row: dict) -> None:
    """One JSON line, flushed to disk, so another shard or a later resume sees the whole line or none."""
    torn = path.exists() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
    with open(path, "a") as f:
        f.write(("\n" if torn else "") + json.dumps(row) + "\n")  # a torn last line stays a line of its own
        f.flush()
        os.fsync(f.fileno())


# ---------------------------------------------------------------------------------------------- running one cell
def recipe_args(cell: Cell, args) -> argparse.Namespace:
    """The ``recipes/mpc.py`` command line of a cell."""
    argv = ["--task", cell.task, "--planner", cell.planner, "--samples", str(cell.samples),
            "--seconds", str(cell.seconds), "--seeds", str(cell.seed), "--config", str(args.config)]
    if cell.planning_timestep is not None:
        argv += ["--planning-timestep", str(cell.planning_timestep)]
    if cell.compute_penalty is not None:
        argv += ["--compute-penalty", str(cell.compute_penalty)]
    if args.nthread is not None:
        argv += ["--nthread", str(args.nthread)]
    for name, value in cell.setting:
        argv += ["--set", f"{name}={value}"]
    return mpc.parse_args(argv)


def run_cell(cell: Cell, args, bar) -> dict:
    """Run one cell's episode as ``recipes/mpc.py`` does and return its JSON row."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    steps = int(round(cell.seconds * 50.0))
    metric_name, metric = mpc.METRICS.get(cell.task, ("none", None))
    rule = mpc.SUCCESS_RULES.get(cell.task, "final")
    row = {"key": cell.key, **asdict(cell), "setting": dict(cell.setting)}
    if cell.planner == HOLD:
        env = mpc.episode_env(cell.task, cell.seed, steps, 50.0)
        env.set_seed(cell.seed)  # as recipes/mpc.py's hold run: the same reset draw as the planner's episode
        td, values = mpc.run_episode(env, mpc.HoldPolicy(env.base_env.ctrl_columns), steps, bar, metric)
        env.close()
        row.update(mpc.summarise(td, steps, values, rule))
    else:
        rargs = recipe_args(cell, args)
        config = mpc.planner_config(rargs)
        planner = mpc.build_planner(rargs, config)
        steps = int(round(cell.seconds * config.control_hz))
        env = mpc.episode_env(cell.task, cell.seed, steps, config.control_hz)
        planner.reset_plans()
        planner.rng = np.random.default_rng(cell.seed)
        td, values = mpc.run_episode(env, planner, steps, bar, metric)
        env.close()
        planner.close()
        replanned = td[K.MPC_REPLANNED].reshape(-1).numpy()
        ms = td[K.MPC_PLANNING_MS].reshape(-1).numpy()[replanned]
        row.update(mpc.summarise(td, steps, values, rule))
        row.update(planning_ms=float(ms.mean()), iterations=int(replanned.sum()), config=config.to_dict())
    # cpu_s next to wall_s: on a shared machine the planning times carry the other jobs' load
    row.update(task_metric_name=metric_name, wall_s=round(time.perf_counter() - t0, 2),
               cpu_s=round(time.process_time() - cpu0, 2),
               load_avg=round(os.getloadavg()[0], 2), finished=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    return row


def run_cells(cells: list[Cell], args, out: Path) -> dict:
    done = {row["key"] for row in read_results(out)}
    todo = [c for c in cells if c.key not in done]
    steps = sum(int(round(c.seconds * 50)) for c in todo)
    with tqdm(total=steps, desc=f"{args.experiment} {len(todo)} cells", unit="step") as bar:
        for cell in todo:
            bar.set_postfix_str(cell.key, refresh=False)
            if cell.key in {row["key"] for row in read_results(out)}:  # another shard did it meanwhile
                continue
            append_row(out, run_cell(cell, args, bar))
    return {"cells": len(cells), "ran": len(todo), "skipped": len(cells) - len(todo)}


# ---------------------------------------------------------------------------------------------- tables and plots
def with_hold(rows: list[dict]) -> list[dict]:
    """Planner rows that have their hold episode, each with ``hold_cost`` and ``ratio`` (cost / hold cost)."""
    holds = {(r["task"], r["seed"], r["seconds"]): r for r in rows if r["planner"] == HOLD}
    out = []
    for r in rows:
        h = holds.get((r["task"], r["seed"], r["seconds"]))
        if r["planner"] != HOLD and h is not None:
            row = dict(r, hold_cost=h["cost"], hold_task_metric=h.get("task_metric"),
                       hold_success=h["success"], hold_terminated=h.get("terminated", False),
                       ratio=r["cost"] / h["cost"])
            if "cost_steps" in r and "cost_steps" in h:  # rows from before the per-step costs were kept lack them
                steps = int(round(r["seconds"] * r.get("config", {}).get("control_hz", 50.0)))
                row["cost_drop_charged"] = mpc.drop_charged(r["cost_steps"], h["cost_steps"], steps)
                row["ratio_drop_charged"] = row["cost_drop_charged"] / h["cost"]
            out.append(row)
    return out


def group(rows: list[dict], *fields) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(_hashable(r[f]) for f in fields), []).append(r)
    def order(key):  # numbers in numeric order (N = 10, 40, 200), anything else (None, names) by its text after them
        return tuple((0, x, "") if isinstance(x, (int, float)) else (1, 0, str(x)) for x in key)

    return dict(sorted(groups.items(), key=lambda kv: order(kv[0])))


def _hashable(value):
    return tuple(sorted(value.items())) if isinstance(value, dict) else value


def _ms(values) -> str:
    values = np.asarray(values, dtype=float)
    return f"{values.mean():.3f} ± {values.std(ddof=1) if len(values) > 1 else 0.0:.3f}"


FIELDS = ("task", "planner", "samples", "planning_timestep", "compute_penalty", "seconds", "setting")


def table(rows: list[dict]) -> str:
    """Markdown: one line per (task, planner, N, planning model, protocol, episode length, setting), mean ± std over
    seeds; ``dropped`` counts the episodes that ended early, the planner's and (in brackets) their hold episodes'."""
    lines = ["| task | planner | N | dt (s) | R | s | setting | seeds | cost | cost / hold | cost / hold, drop "
             "charged | task_metric (hold) | success (hold) | dropped (hold) | planning_ms |", "|" + "---|" * 15]
    for key, rs in group(with_hold(rows), *FIELDS).items():
        task, planner, n, dt, r, seconds, setting = key
        setting = ",".join(f"{k}={v}" for k, v in setting) or "-"
        tm = [x["task_metric"] for x in rs if x.get("task_metric") is not None]
        htm = [x["hold_task_metric"] for x in rs if x.get("hold_task_metric") is not None]
        metric = f"{np.mean(tm):.3f} ({np.mean(htm):.3f})" if tm and htm else "-"
        success = f"{np.mean([x['success'] for x in rs]):.2f} ({np.mean([x['hold_success'] for x in rs]):.2f})"
        # the same with every missed step charged at least the hold's cost at that step (mpc.drop_charged)
        charged = _ms([x["ratio_drop_charged"] for x in rs]) if all("ratio_drop_charged" in x for x in rs) else "-"
        # episodes that ended early (the ball dropped): their last step's cost stands for the rest (docs/mpc.md)
        dropped = f"{sum(bool(x.get('terminated')) for x in rs)} ({sum(bool(x['hold_terminated']) for x in rs)})"
        lines.append(f"| {task} | {planner} | {n} | {dt} | {r} | {seconds:g} | {setting} | {len(rs)} | "
                     f"{_ms([x['cost'] for x in rs])} | {_ms([x['ratio'] for x in rs])} | {charged} | {metric} | "
                     f"{success} | {dropped} | {np.mean([x['planning_ms'] for x in rs]):.0f} |")
    return "\n".join(lines)


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    tmp.replace(path)


def plot_nsweep(rows: list[dict], path: Path, planning_timestep: float, seconds: dict[str, float]) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in with_hold(rows) if r["compute_penalty"] is None and not r["setting"]
            and r["planning_timestep"] == planning_timestep and r["planner"] in ("spline", "latent")
            and r["seconds"] == seconds[r["task"]]]  # the preset's episodes (not the timestep experiment's 1-s ones)
    if not rows:
        return False
    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for planner, rs in group([r for r in rows if r["task"] == task], "planner").items():
            by_n = group(rs, "samples")
            n = np.array([k[0] for k in by_n], dtype=float)
            order = np.argsort(n)
            ratios = [np.array([x["ratio"] for x in by_n[k]]) for k in by_n]
            mean = np.array([v.mean() for v in ratios])[order]
            std = np.array([v.std(ddof=1) if len(v) > 1 else 0.0 for v in ratios])[order]
            seeds = [len(v) for v in ratios]
            count = f"{min(seeds)}" if min(seeds) == max(seeds) else f"{min(seeds)}-{max(seeds)}"
            line, = ax.plot(n[order], mean, "o-", label=f"{planner[0]} ({count} seeds)")
            ax.fill_between(n[order], mean - std, mean + std, color=line.get_color(), alpha=0.2)
            if any(x.get("terminated") for x in rs) and all("ratio_drop_charged" in x for x in rs):
                charged = [np.mean([x["ratio_drop_charged"] for x in by_n[k]]) for k in by_n]
                ax.plot(n[order], np.array(charged)[order], "x--", color=line.get_color(),
                        label=f"{planner[0]}, drops charged the hold cost")
        seconds = sorted({r["seconds"] for r in rows if r["task"] == task})
        ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
        ax.set(xscale="log", xlabel="samples per iteration N", ylabel="cost / hold cost",
               title=f"{task} ({'/'.join(f'{s:g}' for s in seconds)} s episodes)")
        ax.legend(fontsize=8)
    fig.suptitle(f"sampling MPC: cost vs N (mean ± std over seeds; protocol (a), {planning_timestep * 1e3:g} ms "
                 "planning model)", fontsize=10)
    _save(fig, path)
    plt.close(fig)
    return True


def plot_penalty(rows: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in with_hold(rows) if r["compute_penalty"] is not None and not r["setting"]]
    if not rows:
        return False
    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(2, len(tasks), figsize=(5 * len(tasks), 6), squeeze=False)
    for j, task in enumerate(tasks):
        rs = [r for r in rows if r["task"] == task]
        names = [p for p in ("latent", "spline", "latent-unconditional", "vae") if any(r["planner"] == p for r in rs)]
        cost = [np.array([r["cost"] for r in rs if r["planner"] == p]) for p in names]
        success = [np.mean([r["success"] for r in rs if r["planner"] == p]) for p in names]
        hold = np.mean(list({r["seed"]: r["hold_cost"] for r in rs}.values()))
        x = np.arange(len(names))
        axes[0, j].bar(x, [c.mean() for c in cost], yerr=[c.std(ddof=1) if len(c) > 1 else 0 for c in cost],
                       capsize=3, color="C0")
        axes[0, j].axhline(hold, color="0.4", ls="--", lw=0.8, label="hold")
        axes[0, j].set(title=f"{task}, N = 40, R = {rs[0]['compute_penalty']}", ylabel="cost (mean ± std)")
        axes[0, j].legend(fontsize=8)
        axes[1, j].bar(x, success, color="C2")
        axes[1, j].set(ylabel="success rate", ylim=(0, 1))
        for ax in axes[:, j]:
            ax.set_xticks(x, [f"{p.replace('latent-', '')}\n({len(c)} seeds)" for p, c in zip(names, cost)], fontsize=8)
    fig.suptitle("sampling MPC with the compute penalty (protocol (b))", fontsize=10)
    _save(fig, path)
    plt.close(fig)
    return True


# ---------------------------------------------------------------------------------------------- command line
def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--experiment", choices=EXPERIMENTS, help="cells to run (none: only --plot)")
    p.add_argument("--output-dir", type=Path, required=True, help="folder of results.jsonl")
    p.add_argument("--task", nargs="+", choices=TASKS, help="only these tasks")
    p.add_argument("--planners", nargs="+", choices=sorted(mpc.PLANNERS), help="only / instead these planners")
    p.add_argument("--quick", action="store_true", help="N in {10, 40, 200}, 3 seeds, 2-s episodes")
    p.add_argument("--samples", type=int, nargs="+", help="instead of the experiment's N values")
    p.add_argument("--seeds", type=int, nargs="+", help="instead of the experiment's seeds")
    p.add_argument("--seconds", type=float, help="episode length (s) instead of the task's")
    p.add_argument("--planning-timestep", type=float, default=PLANNING_TIMESTEP,
                   help=f"planning model's physics step (s), default {PLANNING_TIMESTEP}")
    p.add_argument("--compute-penalty", type=float, default=PENALTY_R, help="R of the penalty experiment")
    p.add_argument("--shard", help="i/n: run every n-th cell from the i-th")
    p.add_argument("--jobs", type=int, default=1,
                   help="run the cells as this many --shard processes at once (default 1; e.g. the number of cores)")
    p.add_argument("--config", type=Path, default=mpc.DEFAULTS_FILE, help="planner settings (recipes/mpc.yaml)")
    p.add_argument("--nthread", type=int, default=1, help="rollout threads per planner (default 1)")
    p.add_argument("--plot", action="store_true", help="write the figures and print the tables")
    p.add_argument("--plot-dir", type=Path, default=Path("docs/img"), help="folder of the figures")
    p.add_argument("--dry-run", action="store_true", help="list the cells (of this shard) and stop")
    args = p.parse_args(argv)
    if args.experiment is None and not args.plot:
        p.error("give --experiment, --plot or both")
    if args.jobs < 1 or (args.jobs > 1 and args.shard):
        p.error("--jobs: expected a whole number >= 1, and not together with --shard")
    return args


def child_argv(argv: list[str], i: int, n: int) -> list[str]:
    """The command line of job ``i`` of ``n``: ``argv`` without ``--jobs`` and ``--plot``, plus ``--shard i/n``."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--jobs":
            skip = True
        elif not (a.startswith("--jobs=") or a == "--plot"):
            out.append(a)
    return out + ["--shard", f"{i}/{n}"]


def run_jobs(argv: list[str], n: int) -> dict:
    """Run the experiment as ``n`` shard processes of this script on one folder; their rows land in the same file
    (each append is one flushed line). Returns the summed counts; raises if a job failed (its error is above)."""
    import subprocess

    procs = [subprocess.Popen([sys.executable, str(Path(__file__).resolve()), *child_argv(argv, i, n)],
                              stdout=subprocess.PIPE, text=True) for i in range(n)]
    totals, failed = {"cells": 0, "ran": 0, "skipped": 0}, []
    for i, proc in enumerate(procs):
        stdout, _ = proc.communicate()
        if proc.returncode != 0:
            failed.append((i, proc.returncode))
            continue
        last = json.loads(stdout.strip().splitlines()[-1])
        for k in totals:
            totals[k] += last[k]
    if failed:
        raise InputError(f"--jobs: job(s) {', '.join(f'{i}/{n} (exit {rc})' for i, rc in failed)} failed")
    return totals


@main_wrapper(PROG)
def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    out = args.output_dir / RESULTS_FILE
    summary = {"output": str(out)}
    if args.experiment:
        cells = shard(enumerate_cells(args), args.shard)
        summary.update(experiment=args.experiment, shard=args.shard)
        if args.dry_run:
            for cell in cells:
                print(cell.key)
            summary.update(cells=len(cells))
        elif args.jobs > 1:
            args.output_dir.mkdir(parents=True, exist_ok=True)
            summary.update(run_jobs(argv, args.jobs), jobs=args.jobs)
        else:
            args.output_dir.mkdir(parents=True, exist_ok=True)
            summary.update(run_cells(cells, args, out))
    if args.plot:
        rows = read_results(out)
        suffix = "_quick" if args.quick else ""
        plots = []
        seconds = {t: args.seconds or (QUICK_SECONDS if args.quick else SECONDS[t]) for t in TASKS}
        for name, fn in (("nsweep", lambda r, p: plot_nsweep(r, p, args.planning_timestep, seconds)),
                         ("penalty", plot_penalty)):
            path = args.plot_dir / f"mpc_{name}{suffix}.png"
            if fn(rows, path):
                plots.append(str(path))
        print(table(rows))
        summary.update(plots=plots, rows=len(rows))
    summary["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
