"""recipes/mpc_experiments.py on a tiny grid: the JSONL rows, resume, shards, the figures and tables, refusals."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
# a 4-step horizon keeps every planning iteration to a few ms
TINY_CONFIG = "spline:\n  horizon: 0.04\n  num_knots: 2\n  sigma: 0.1\n"
TINY = ["--task", "ball_rolling", "--planners", "spline", "--seconds", "0.1", "--nthread", "1"]


@pytest.fixture(scope="module")
def exp():
    spec = importlib.util.spec_from_file_location("mpc_experiments", RECIPES / "mpc_experiments.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


@pytest.fixture()
def tiny(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    return TINY + ["--config", str(config)]


def n4(argv: list[str]) -> list[str]:
    return argv + ["--samples", "4"]


def last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def rows(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]


def test_a_cell_is_the_mpc_recipe_episode_and_a_rerun_resumes(exp, tiny, tmp_path, capsys):
    out = tmp_path / "run"
    assert exp.main(["--experiment", "nsweep", "--seeds", "0", "--output-dir", str(out)] + n4(tiny)) == 0
    summary = last_json(capsys)
    assert summary["ran"] == 2 and summary["skipped"] == 0
    hold, spline = rows(out)
    assert hold["planner"] == "hold" and spline["planner"] == "spline" and spline["samples"] == 4
    assert spline["iterations"] == 5 and spline["planning_ms"] > 0 and spline["config"]["horizon"] == 0.04
    assert spline["planning_timestep"] == 0.01 and spline["config"]["planning_timestep"] == 0.01
    # the same episode through recipes/mpc.py itself: same planner cost, same hold cost
    config = tiny[tiny.index("--config") + 1]
    assert exp.mpc.main(["--task", "ball_rolling", "--planner", "spline", "--samples", "4", "--seconds", "0.1",
                         "--seeds", "0", "--nthread", "1", "--planning-timestep", "0.01", "--config", config]) == 0
    ref = last_json(capsys)
    assert spline["cost"] == pytest.approx(ref["mean_cost"], rel=1e-9)
    assert hold["cost"] == pytest.approx(ref["hold_cost"], rel=1e-9)
    assert spline["task_metric"] == pytest.approx(ref["task_metric"], rel=1e-9)
    (charged,) = [r for r in exp.with_hold([hold, spline]) if r["planner"] == "spline"]
    assert charged["cost_drop_charged"] == pytest.approx(ref["mean_cost_drop_charged"], rel=1e-9)
    assert "cost_steps" not in ref["per_seed"]["planner"][0]  # kept in the rows, not in the recipe's JSON line
    # resume: nothing runs again, the file is unchanged
    before = (out / "results.jsonl").read_text()
    assert exp.main(["--experiment", "nsweep", "--seeds", "0", "--output-dir", str(out)] + n4(tiny)) == 0
    summary = last_json(capsys)
    assert summary["ran"] == 0 and summary["skipped"] == 2
    assert (out / "results.jsonl").read_text() == before


def test_shards_split_the_cells(exp, tiny, tmp_path, capsys):
    base = ["--experiment", "nsweep", "--samples", "4", "5", "--seeds", "0", "1", "--output-dir", str(tmp_path)]
    full = exp.shard(exp.enumerate_cells(exp.parse_args(base + tiny)), None)
    parts = [exp.shard(exp.enumerate_cells(exp.parse_args(base + tiny)), f"{i}/3") for i in range(3)]
    keys = [c.key for part in parts for c in part]
    assert len(full) == 6 and sorted(keys) == sorted(c.key for c in full) and len(set(keys)) == len(keys)
    assert all(parts)
    # two shards run into one folder make the same rows as one run
    out = tmp_path / "sharded"
    for i in range(2):
        assert exp.main(base[:-1] + [str(out), "--shard", f"{i}/2"] + tiny) == 0
    assert sorted(r["key"] for r in rows(out)) == sorted(c.key for c in full)


def test_full_presets_enumerate_the_issue_grids(exp, tmp_path):
    def cells(*extra):
        return exp.enumerate_cells(exp.parse_args(["--output-dir", str(tmp_path), *extra]))

    nsweep = [c for c in cells("--experiment", "nsweep") if c.planner != "hold"]
    assert len(nsweep) == 2 * 2 * 5 * 7 and {c.planning_timestep for c in nsweep} == {0.01}
    assert {c.seconds for c in nsweep if c.task == "object_picking"} == {10.0}
    quick = [c for c in cells("--experiment", "nsweep", "--quick") if c.planner != "hold"]
    assert len(quick) == 2 * 2 * 3 * 3 and {c.seconds for c in quick} == {2.0}
    penalty = [c for c in cells("--experiment", "penalty") if c.planner != "hold"]
    assert len(penalty) == 2 * 4 * 10 and {c.compute_penalty for c in penalty} == {0.1}
    assert {c.samples for c in penalty} == {40}
    tune = [c for c in cells("--experiment", "tune") if c.planner != "hold"]
    assert len(tune) == 5 * (6 + 12 + 4 + 12) and {c.seed for c in tune} == set(range(100, 105))
    assert {c.samples for c in tune} == {16} and {c.seconds for c in tune} == {2.0}
    timestep = [c for c in cells("--experiment", "timestep") if c.planner != "hold"]
    assert {c.planning_timestep for c in timestep} == {0.002, 0.01} and len(timestep) == 2 * 2 * 3
    # the 10 ms cells of the timestep experiment are the nsweep's N = 40 episodes (one run serves both)
    assert {c.key for c in timestep if c.planning_timestep == 0.01} <= {c.key for c in nsweep}


def test_plot_writes_the_figures_and_the_table(exp, tiny, tmp_path, capsys):
    out, img = tmp_path / "run", tmp_path / "img"
    for experiment in ("nsweep", "penalty"):
        assert exp.main(["--experiment", experiment, "--seeds", "0", "1", "--output-dir", str(out)] + n4(tiny)) == 0
    capsys.readouterr()
    assert exp.main(["--plot", "--output-dir", str(out), "--plot-dir", str(img), "--seconds", "0.1"]) == 0
    text = capsys.readouterr().out
    summary = json.loads(text.strip().splitlines()[-1])
    assert sorted(Path(p).name for p in summary["plots"]) == ["mpc_nsweep.png", "mpc_penalty.png"]
    assert all(Path(p).stat().st_size > 1000 for p in summary["plots"])
    lines = [line for line in text.splitlines() if line.startswith("| ball_rolling | spline")]
    assert len(lines) == 2 and all("| 2 |" in line for line in lines)  # protocols (a) and (b), two seeds each
    rows = exp.with_hold(exp.read_results(out / "results.jsonl"))
    for line in lines:  # the dropped column counts the terminated episodes, the planner's and their holds'
        cells = [c.strip() for c in line.strip("|").split("|")]
        rs = [x for x in rows if x["planner"] == "spline" and x["task"] == "ball_rolling"
              and str(x["compute_penalty"]) == cells[4]]
        assert len(rs) == 2
        assert cells[13] == f"{sum(x['terminated'] for x in rs)} ({sum(x['hold_terminated'] for x in rs)})"
        # the drop-charged column scores the same rows from their kept per-step costs
        charged = [x["ratio_drop_charged"] for x in rs]
        assert cells[10] == f"{np.mean(charged):.3f} ± {np.std(charged, ddof=1):.3f}"
        assert all(x["cost_drop_charged"] == pytest.approx(x["cost"]) for x in rs if not x["terminated"])
    assert not list(img.glob("*.partial.png"))


def test_torn_line_is_skipped_and_bad_shard_is_one_line(exp, tiny, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.jsonl").write_text('{"key": "x", "planner": "hold"')
    assert exp.read_results(out / "results.jsonl") == []
    exp.append_row(out / "results.jsonl", {"key": "y"})  # the next row starts a line of its own
    assert exp.read_results(out / "results.jsonl") == [{"key": "y"}]
    assert exp.main(["--experiment", "nsweep", "--output-dir", str(out), "--shard", "3/2"] + n4(tiny)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--shard" in err[0]


def test_table_counts_dropped_episodes(exp):
    def row(planner, seed, cost, terminated):
        return {"key": f"{planner}{seed}", "task": "ball_rolling", "planner": planner, "seed": seed, "seconds": 5.0,
                "samples": None if planner == "hold" else 40, "planning_timestep": 0.01, "compute_penalty": None,
                "setting": {}, "cost": cost, "task_metric": 1.0, "success": False, "terminated": terminated,
                "planning_ms": 10.0}
    rows = [row("hold", 0, 4.0, False), row("hold", 1, 4.0, True),
            row("spline", 0, 2.0, True), row("spline", 1, 1.0, True)]
    line = [x for x in exp.table(rows).splitlines() if x.startswith("| ball_rolling | spline")][0]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[9] == "0.375 ± 0.177" and cells[13] == "2 (1)"
    assert cells[10] == "-"  # rows without per-step costs (from before they were kept) have no drop-charged score


def test_drop_charged_charges_missed_steps_at_least_the_hold_cost(exp):
    mpc = exp.mpc
    hold = [1.0, 2.0, 3.0, 4.0]
    # no early end: the plain mean, whatever the hold did
    assert mpc.drop_charged([0.5, 0.5, 0.5, 0.5], hold, 4) == pytest.approx(0.5)
    # ended after 2 steps at cost 0.5: the missed steps cost max(0.5, hold) = 3, 4; the padding would say 0.5
    assert mpc.drop_charged([0.5, 0.5], hold, 4) == pytest.approx((0.5 + 0.5 + 3.0 + 4.0) / 4)
    assert mpc.padded([0.5, 0.5], 4).mean() == pytest.approx(0.5)
    # a last cost above the hold's stands, as in the padding
    assert mpc.drop_charged([0.5, 9.0], hold, 4) == pytest.approx((0.5 + 9.0 + 9.0 + 9.0) / 4)


def test_jobs_run_the_shards_in_processes_and_give_the_single_process_rows(exp, tiny, tmp_path, capsys):
    one, two = tmp_path / "one", tmp_path / "two"
    argv = ["--experiment", "nsweep", "--seeds", "0", "1"] + n4(tiny)
    assert exp.main(argv + ["--output-dir", str(one)]) == 0
    capsys.readouterr()
    assert exp.main(argv + ["--output-dir", str(two), "--jobs", "2", "--plot", "--plot-dir", str(tmp_path)]) == 0
    summary = last_json(capsys)
    assert summary["jobs"] == 2 and summary["ran"] == 4 and summary["skipped"] == 0 and summary["rows"] == 4
    a = {r["key"]: r for r in rows(one)}
    b = {r["key"]: r for r in rows(two)}
    assert a.keys() == b.keys()
    assert all(a[k]["cost"] == b[k]["cost"] and a[k]["cost_steps"] == b[k]["cost_steps"] for k in a)
    # a rerun resumes: nothing left to run
    assert exp.main(argv + ["--output-dir", str(two), "--jobs", "2"]) == 0
    assert last_json(capsys)["ran"] == 0


def test_jobs_child_command_line(exp):
    argv = ["--experiment", "nsweep", "--jobs", "2", "--plot", "--quick", "--jobs=3", "--output-dir", "d"]
    assert exp.child_argv(argv, 1, 2) == ["--experiment", "nsweep", "--quick", "--output-dir", "d", "--shard", "1/2"]
    with pytest.raises(SystemExit):
        exp.parse_args(["--experiment", "nsweep", "--output-dir", "d", "--jobs", "2", "--shard", "0/2"])
