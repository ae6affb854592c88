"""recipes/mpc.py end to end on tiny settings: the JSON line, the hold baseline, refusals without tracebacks."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from vqace.policies.vqace import VQACEConfig, VQACETokenizer

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "mpc.py"
TINY = ["--task", "ball_rolling", "--samples", "3", "--seconds", "0.1", "--horizon", "0.04", "--nthread", "1"]


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("mpc_recipe", RECIPE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_spline_run_reports_the_json_line(recipe, capsys):
    assert recipe.main(TINY + ["--planner", "spline", "--seeds", "0", "1"]) == 0
    out = last_json(capsys)
    for key in ("task", "planner", "samples", "seconds", "seeds", "mean_cost", "hold_cost", "task_metric",
                "hold_task_metric", "success_rate", "planning_ms"):
        assert key in out, key
    assert out["seeds"] == [0, 1] and len(out["per_seed"]["hold"]) == 2
    assert out["mean_cost"] > 0 and out["planning_ms"] > 0


def test_latent_run_with_a_tokenizer_folder(recipe, capsys, tmp_path):
    torch.manual_seed(0)
    VQACETokenizer(VQACEConfig.small()).save_pretrained(tmp_path / "tok")
    assert recipe.main(TINY + ["--planner", "latent", "--seeds", "0", "--tokenizer", str(tmp_path / "tok"),
                               "--no-hold", "--compute-penalty", "1"]) == 0
    out = last_json(capsys)
    assert out["planner"] == "latent" and out["hold_cost"] is None and out["compute_penalty"] == 1.0


def test_mismatched_tokenizer_is_one_line_and_exit_2(recipe, capsys, tmp_path):
    VQACETokenizer(VQACEConfig.small(fps=30.0)).save_pretrained(tmp_path / "tok30")
    assert recipe.main(TINY + ["--planner", "latent", "--tokenizer", str(tmp_path / "tok30")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fps" in err[0] and "Traceback" not in err[0]


def test_wrong_kind_of_tokenizer_and_bad_field_are_refused(recipe, capsys, tmp_path):
    VQACETokenizer(VQACEConfig.small()).save_pretrained(tmp_path / "vq")
    assert recipe.main(TINY + ["--planner", "vae", "--tokenizer", str(tmp_path / "vq")]) == 2
    assert "VAE tokenizer" in capsys.readouterr().err
    assert recipe.main(TINY + ["--planner", "spline", "--set", "sigmaa=0.2"]) == 2
    assert "unknown field 'sigmaa'" in capsys.readouterr().err


@pytest.mark.slow  # lerobot's import and writer: about 8 s here
def test_dataset_of_the_executed_episodes(recipe, capsys, tmp_path):
    from vqace.data._lerobot import lerobot_dataset_cls

    torch.manual_seed(0)
    VQACETokenizer(VQACEConfig.small()).save_pretrained(tmp_path / "tok")
    root = tmp_path / "runs"
    assert recipe.main(TINY + ["--planner", "latent", "--seeds", "0", "1", "--tokenizer", str(tmp_path / "tok"),
                               "--no-hold", "--dataset", str(root)]) == 0
    capsys.readouterr()
    ds = lerobot_dataset_cls()("local/mpc_ball_rolling", root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 10
    frame = ds[0]
    assert frame["observation.state"].shape == (14,) and frame["mpc.tokens"].shape == (5,)
    assert json.loads((root / "meta" / "vqace.json").read_text())["planner"] == "latent"
    assert not (tmp_path / "runs.partial").exists()


def test_video_of_the_first_seed(recipe, capsys, tmp_path):
    video = tmp_path / "run.mp4"
    assert recipe.main(TINY + ["--planner", "spline", "--seeds", "0", "1", "--no-hold", "--video", str(video)]) == 0
    assert last_json(capsys)["video"] == str(video)
    assert video.stat().st_size > 1000 and not list(tmp_path.glob("*.partial*"))


def test_task_sections_of_the_config_file_override_the_planner_section(recipe, tmp_path):
    cfg = tmp_path / "mpc.yaml"
    cfg.write_text("spline:\n  sigma: 0.2\n  num_knots: 6\nobject_picking/spline:\n  sigma: 0.05\n")
    args = recipe.parse_args(["--task", "object_picking", "--planner", "spline", "--config", str(cfg)])
    config = recipe.planner_config(args)
    assert (config.sigma, config.num_knots) == (0.05, 6)
    args = recipe.parse_args(["--task", "ball_rolling", "--planner", "spline", "--config", str(cfg),
                              "--set", "num_knots=3"])
    config = recipe.planner_config(args)
    assert (config.sigma, config.num_knots) == (0.2, 3)
