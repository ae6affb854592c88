"""recipes/ppo_chunked.py: short runs of both arms leave their logs and a final JSON line; --resume logs the same
losses as an uninterrupted run; bad input fails with one line; --plot draws the curves."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "ppo_chunked.py"
#: a run of 4 batches of 4 envs x 8 steps, 20-step episodes, tiny networks: a few seconds
TINY = ["--task", "cube_reorientation", "--num-envs", "4", "--total-frames", "128", "--seed", "3",
        "--set", "steps_per_batch=8", "--set", "max_episode_steps=20", "--set", "eval_envs=2", "--set", "hidden=[16]",
        "--set", "num_minibatches=2", "--set", "ppo_epochs=2", "--eval-every", "64", "--no-video",
        "--set", "checkpoint_every=1"]
LOSSES = ("train/loss_objective", "train/loss_critic", "train/return", "eval/return")


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("ppo_chunked_recipe", RECIPE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass resolves its annotations through sys.modules
    spec.loader.exec_module(module)
    return module


def run(recipe, argv, capsys) -> tuple[int, dict | None, str]:
    code = recipe.main(argv)
    captured = capsys.readouterr()
    lines = [line for line in captured.out.splitlines() if line.startswith("{")]
    return code, (json.loads(lines[-1]) if lines else None), captured.err


def scalars(run_dir: Path, name: str) -> list[str]:
    return (run_dir / "logs" / "scalars" / f"{name}.csv").read_text().splitlines()


@pytest.mark.parametrize("arm", ["chunked", "plain"])
def test_short_run_leaves_its_log_and_summary(recipe, tmp_path, capsys, arm):
    out = tmp_path / arm
    argv = TINY + ["--output-dir", str(out)] + (["--no-chunks"] if arm == "plain" else [])
    code, summary, _ = run(recipe, argv, capsys)
    assert code == 0
    assert summary["task"] == "cube_reorientation" and summary["chunks"] is (arm == "chunked")
    assert summary["frames"] == 128 and summary["batches"] == 4 and not summary["stopped"]
    for key in ("eval_return", "consecutive_successes", "hold_return", "hold_consecutive_successes", "seconds"):
        assert isinstance(summary[key], float), key
    assert json.loads((out / "config.json").read_text())["chunks"] is (arm == "chunked")
    rows = scalars(out, "train/loss_objective")
    assert [int(r.split(",")[0]) for r in rows] == [32, 64, 96, 128]  # one row per batch, at its frame count
    assert [int(r.split(",")[0]) for r in scalars(out, "eval/return")] == [64, 128]
    assert scalars(out, "eval/hold_return")[0].startswith("0,")
    if arm == "chunked":
        assert (out / "logs" / "scalars" / "train" / "chunk_triggers_per_step.csv").is_file()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["batch_0000003.pt", "batch_0000004.pt"]


def test_resume_logs_the_losses_of_an_uninterrupted_run(recipe, tmp_path, capsys):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert run(recipe, TINY + ["--output-dir", str(whole)], capsys)[0] == 0
    code, summary, err = run(recipe, TINY + ["--output-dir", str(parts), "--stop-after", "2"], capsys)
    assert code == 0 and summary["stopped"] and summary["frames"] == 64 and "--resume" in err
    code, summary, _ = run(recipe, ["--resume", "--output-dir", str(parts)], capsys)
    assert code == 0 and summary["frames"] == 128 and not summary["stopped"]
    for name in LOSSES:
        assert scalars(parts, name) == scalars(whole, name), name
    # the check can fail: a run with another seed logs other losses
    other = tmp_path / "other"
    argv = [a if a != "3" else "4" for a in TINY] + ["--output-dir", str(other)]
    assert run(recipe, argv, capsys)[0] == 0
    assert scalars(other, "train/loss_critic") != scalars(whole, "train/loss_critic")


@pytest.mark.slow  # two tiny runs: about 20 s here
def test_resume_drops_rows_logged_after_the_checkpoint(recipe, tmp_path, capsys):
    out = tmp_path / "run"
    argv = TINY + ["--output-dir", str(out), "--set", "checkpoint_every=2"]
    assert run(recipe, argv + ["--stop-after", "3"], capsys)[0] == 0  # batch 3 logged, checkpointed (the stop)
    ckpt = out / "checkpoints" / "batch_0000003.pt"
    ckpt.unlink()  # as if killed after batch 3's logs, before its checkpoint
    assert run(recipe, ["--resume", "--output-dir", str(out)], capsys)[0] == 0
    steps = [int(r.split(",")[0]) for r in scalars(out, "train/loss_objective")]
    assert steps == [32, 64, 96, 128]


@pytest.mark.slow  # two tiny runs: about 20 s here
def test_resume_can_extend_but_not_reshape_a_run(recipe, tmp_path, capsys):
    out = tmp_path / "run"
    assert run(recipe, TINY + ["--output-dir", str(out)], capsys)[0] == 0
    code, summary, _ = run(recipe, ["--resume", "--output-dir", str(out), "--total-frames", "192"], capsys)
    assert code == 0 and summary["frames"] == 192
    code, _, err = run(recipe, ["--resume", "--output-dir", str(out), "--set", "lr=0.1"], capsys)
    assert code == 2 and "lr" in err and "config.json" in err


@pytest.mark.parametrize("argv, words", [
    (["--set", "lrr=1"], ["unknown field 'lrr'"]),
    (["--set", "num_envs=0"], ["num_envs", "the command line"]),
    (["--set", "chunk_anchor=ctrl"], ["chunk_anchor", "'qpos', 'target'", "the command line"]),
    (["--set", "num_minibatches=3"], ["num_minibatches"]),
    (["--preset", "huge"], ["--preset", "huge"]),
    (["--set", "nonsense"], ["FIELD=VALUE"]),
    (["--collector-workers", "3"], ["collector_workers"]),
    (["--set", "min_chunk_steps=50"], ["min_chunk_steps", "10 steps"]),
    (["--set", "min_chunk_steps=-1"], ["min_chunk_steps", ">= 0"]),
    (["--logger", "tensorboard"], ["tensorboard is not installed"]),
])
def test_bad_input_is_one_line(recipe, tmp_path, capsys, argv, words):
    if "tensorboard" in argv and importlib.util.find_spec("tensorboard") is not None:
        pytest.skip("tensorboard is installed here")
    code, summary, err = run(recipe, ["--output-dir", str(tmp_path / "x")] + argv, capsys)
    assert code == 2 and summary is None
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ppo_chunked: error:"), err
    for word in words:
        assert word in lines[0]


def test_a_bad_config_file_is_named(recipe, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("u_max: 0\n")
    code, _, err = run(recipe, ["--config", str(bad), "--output-dir", str(tmp_path / "x")], capsys)
    assert code == 2 and f"{bad}: PPOConfig.u_max" in err and "command line" not in err


def test_resume_without_a_run_and_a_used_folder_fail_clearly(recipe, tmp_path, capsys):
    code, _, err = run(recipe, ["--resume", "--output-dir", str(tmp_path / "none")], capsys)
    assert code == 2 and "config.json" in err
    out = tmp_path / "run"
    assert run(recipe, TINY + ["--output-dir", str(out)], capsys)[0] == 0
    code, _, err = run(recipe, TINY + ["--output-dir", str(out)], capsys)
    assert code == 2 and "--resume" in err


def test_plot_groups_chunked_runs_by_tokenizer(recipe):
    configs = {"ref": {"chunks": True, "tokenizer": None}, "plain": {"chunks": False, "tokenizer": None},
               "mine0": {"chunks": True, "tokenizer": "outputs/demos/tok_state/model"},
               "mine1": {"chunks": True, "tokenizer": "elsewhere/tok_state/model"},
               "unc": {"chunks": True, "tokenizer": "vqace/policies/vqace/reference/vqace-small-unconditional"}}
    groups = recipe.plot_groups(configs)
    assert [(label, runs) for label, runs, _ in groups] == [
        ("VQ-ACE chunked PPO", ["ref"]), ("VQ-ACE chunked PPO over tok_state", ["mine0", "mine1"]),
        ("VQ-ACE chunked PPO over vqace-small-unconditional", ["unc"]), ("plain PPO", ["plain"])]
    assert len({colour for _, _, colour in groups}) == 4


@pytest.mark.slow  # four tiny runs: about 40 s here
def test_plot_draws_mean_and_std_over_seeds(recipe, tmp_path, capsys):
    runs = []
    for arm in ("chunked", "plain"):
        for seed in ("3", "4"):
            out = tmp_path / f"{arm}_{seed}"
            argv = [a if a != "3" else seed for a in TINY] + ["--output-dir", str(out)]
            assert run(recipe, argv + (["--no-chunks"] if arm == "plain" else []), capsys)[0] == 0
            runs.append(str(out))
    png = tmp_path / "img" / "ppo.png"
    code, summary, _ = run(recipe, ["--plot", *runs, "--plot-out", str(png)], capsys)
    assert code == 0 and png.stat().st_size > 1000
    assert summary["VQ-ACE chunked PPO"]["seeds"] == [3, 4] and summary["plain PPO"]["runs"] == 2
    assert summary["plain PPO"]["frames"] == 128


@pytest.mark.slow  # the issue's command, both arms: about a minute each here
@pytest.mark.parametrize("arm", ["chunked", "plain"])
def test_the_issue_command_finishes_and_leaves_its_log(tmp_path, arm):
    out = tmp_path / arm
    cmd = [sys.executable, str(RECIPE), "--task", "cube_reorientation", "--num-envs", "16", "--total-frames", "8192",
           "--seed", "0", "--output-dir", str(out)] + (["--no-chunks"] if arm == "plain" else [])
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 8192 and summary["chunks"] is (arm == "chunked")
    assert (out / "logs" / "scalars" / "train" / "loss_objective.csv").is_file()
    assert list((out / "videos").glob("eval_*.mp4"))


@pytest.mark.slow  # two worker processes, each loading torch and the tokenizer: about a minute
def test_multi_process_collection_runs(tmp_path):
    out = tmp_path / "multi"
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, str(RECIPE), *TINY, "--output-dir", str(out), "--collector-workers", "2", "--stop-after", "2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["frames"] == 64
    cmd = [sys.executable, str(RECIPE), "--resume", "--output-dir", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["frames"] == 128


@pytest.mark.parametrize("chunks", [True, False])
def test_the_learners_env_passes_check_env_specs(recipe, chunks):
    from torchrl.envs import check_env_specs

    cfg = recipe.PPOConfig(num_envs=2, steps_per_batch=4, total_frames=8, max_episode_steps=10, chunks=chunks,
                           env_kwargs={"goals": "face90"})
    env = recipe.make_env(cfg, 2, 0)
    check_env_specs(env, seed=None)
    obs = env.reset()[recipe.K.POLICY_OBSERVATION]
    assert obs.shape == (2, env.base_env.obs_dim + (11 + 4 if chunks else 0))
    env.close()


def test_episode_metrics_score_each_envs_first_episode(recipe):
    import torch
    from tensordict import TensorDict

    K = recipe.K
    n, t = 3, 5
    done = torch.zeros(n, t, 1, dtype=torch.bool)
    done[0, 1] = True  # env 0 ends at step 1 (then a second episode starts: not scored)
    done[1, 4] = True  # env 1 at the last step; env 2 never ends
    terminated = done.clone()
    terminated[1] = False
    reward = torch.arange(n * t, dtype=torch.float32).reshape(n, t, 1)
    count = torch.tensor([[0, 2, 0, 5, 5], [0, 0, 1, 1, 1], [0, 0, 0, 0, 3]]).reshape(n, t, 1)
    nxt = TensorDict({K.DONE: done, K.TERMINATED: terminated, K.REWARD: reward, K.SUCCESS_COUNT: count,
                      K.EPISODE_SUCCESS: count > 0, K.SUCCESS: count > 0}, batch_size=[n, t])
    td = TensorDict({"next": nxt}, batch_size=[n, t])
    m = recipe.episode_metrics(td, "cube_reorientation")
    assert m["return"] == pytest.approx(((0 + 1) + (5 + 6 + 7 + 8 + 9) + (10 + 11 + 12 + 13 + 14)) / 3)
    assert m["episode_length"] == pytest.approx((2 + 5 + 5) / 3)
    assert m["consecutive_successes"] == pytest.approx((2 + 1 + 3) / 3)
    assert m["dropped"] == pytest.approx(1 / 3)
    assert recipe.episode_metrics(td, "cube_stacking")["success_rate"] == pytest.approx(1.0)
    assert "chunk_triggers_per_step" not in m  # the plain arm's envs have no trigger
    trigger = torch.zeros(n, t, 1, dtype=torch.bool)
    trigger[0, 0] = trigger[0, 3] = trigger[2, 2] = True  # env 0's step 3 is in its second episode: not counted
    nxt[K.CHUNK_TRIGGER] = trigger
    m = recipe.episode_metrics(td, "cube_reorientation")
    assert m["chunk_triggers_per_step"] == pytest.approx(2 / (2 + 5 + 5))


def test_a_run_prints_no_warnings(tmp_path):
    """TorchRL warns at every VecNorm call on batched envs; the recipe silences that one warning (its message
    names our subclass, StableVecNorm): a run's stderr holds the progress bar and nothing else."""
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, str(RECIPE), *TINY, "--output-dir", str(tmp_path / "run")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Warning" not in proc.stderr and "warn" not in proc.stderr, proc.stderr[-2000:]


def test_the_gpu_preset_runs_a_batch_on_the_cpu(recipe, tmp_path, capsys):
    """The paper-scale command was never run here (no GPU lent): its preset, shrunk through flags, still builds the
    uniform-goal env, the three-layer networks and one PPO batch on the CPU."""
    out = tmp_path / "gpu"
    argv = ["--preset", "gpu", "--task", "cube_reorientation", "--device", "cpu", "--num-envs", "8",
            "--total-frames", "256", "--set", "steps_per_batch=16", "--set", "max_episode_steps=20",
            "--set", "eval_envs=2", "--set", "nthread=1", "--no-video", "--stop-after", "1",
            "--output-dir", str(out)]
    code, summary, _ = run(recipe, argv, capsys)
    assert code == 0 and summary["frames"] == 128 and summary["stopped"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["hidden"] == [512, 256, 128] and cfg["num_minibatches"] == 8
    assert cfg["env_kwargs"] == {"goals": "uniform"} and cfg["total_frames"] == 256
