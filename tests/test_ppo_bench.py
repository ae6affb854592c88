"""bench/ppo.py prints one JSON line with the issue's figures (tiny settings)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "ppo.py"


def test_bench_prints_the_figures(capsys):
    spec = importlib.util.spec_from_file_location("bench_ppo", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--num-envs", "2", "--steps", "2", "--rounds", "1", "--warmup", "0"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("env_steps_per_s_n2", "collect_steps_per_s_plain_n2", "collect_steps_per_s_chunked_n2",
                "chunked_vs_plain", "plain_vs_env", "train_frames_per_s"):
        assert out[key] > 0, key
    assert out["bounds"] == {"chunked_vs_plain": 0.85, "plain_vs_env": 0.7}


def test_exploration_bench_scores_the_untrained_policies(capsys):
    spec = importlib.util.spec_from_file_location("bench_ppo_exploration", BENCH.with_name("ppo_exploration.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    argv = ["--seeds", "0", "--set", "eval_envs=2", "--set", "max_episode_steps=20"]
    assert module.main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["hold_return_minus_hold"] == 0.0 and out["hold_hand_excursion_rad"] == 0.0
    for name in module.POLICIES[1:]:  # every other policy moves the fingers away from their reset targets
        assert out[f"{name}_hand_excursion_rad"] > 0.01, name
        assert 0.0 <= out[f"{name}_dropped"] <= 1.0


def test_policy_modes_replays_the_recipes_final_evaluation(tmp_path, capsys):
    """Deterministic mode of the newest checkpoint is the recipe's own last evaluation, to the float; the sampled
    chunked policy starts chunks."""
    spec = importlib.util.spec_from_file_location("bench_ppo_policy_modes", BENCH.with_name("ppo_policy_modes.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    recipe = module.load_recipe()
    run = tmp_path / "run"
    argv = ["--task", "cube_reorientation", "--num-envs", "4", "--total-frames", "64", "--seed", "3",
            "--set", "steps_per_batch=8", "--set", "max_episode_steps=20", "--set", "eval_envs=2",
            "--set", "hidden=[16]", "--set", "num_minibatches=2", "--set", "ppo_epochs=2", "--no-video",
            "--output-dir", str(run)]
    assert recipe.main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert module.main([str(run), "--samples", "2"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == 64 and out["chunks"] is True
    assert out["hold_return"] == round(summary["hold_return"], 2)
    assert out["deterministic_return_minus_hold"] == round(summary["return_minus_hold"], 2)
    assert out["random_chunk_triggers_per_step"] > 0
    assert module.main([str(tmp_path / "nothing")]) == 2
    assert "config.json: not found" in capsys.readouterr().err
