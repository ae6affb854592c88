"""recipes/train_tokenizer.py and vqace.policies.vqace.training: outputs, exact resume, hub push, DDP, errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from vqace.errors import InputError
from vqace.policies.vqace import VQACETokenizer
from vqace.demo import train_stage
from vqace.policies.vqace.training import TrainConfig, latest_checkpoint, train

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "recipes"))
import train_tokenizer  # noqa: E402  (recipes are flat scripts, imported here by path)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _lines(out: Path, split: str) -> list[dict]:
    rows = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r["split"] == split]


def test_recipe_writes_metrics_split_and_a_loadable_model(synthetic_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    rc = train_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(out), "--preset", "tiny",
                               "--steps", "20", "--eval-every", "10", "--log-every", "5", "--seed", "1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "hold q_t" in printed and "validation episodes" in printed
    train_rows, val_rows = _lines(out, "train"), _lines(out, "val")
    assert [r["step"] for r in train_rows] == [5, 10, 15, 20]
    assert [r["step"] for r in val_rows] == [10, 20]
    for key in ("val_l1", "val_max_err", "per_joint_l1", "perplexity", "usage", "hold_l1"):
        assert key in val_rows[-1]
    assert len(val_rows[-1]["per_joint_l1"]) == 11
    assert 1.0 <= val_rows[-1]["perplexity"] <= 4.0 and 0 < val_rows[-1]["usage"] <= 1.0
    split = json.loads((out / "split.json").read_text())
    assert not set(split["train"]) & set(split["val"])
    model = VQACETokenizer.from_pretrained(out / "model")
    extra = json.loads((out / "model" / "training.json").read_text())
    assert extra["split"] == {"train": split["train"], "val": split["val"]}  # the split travels with the model
    assert extra["metrics"]["val_l1"] == val_rows[-1]["val_l1"]
    assert model.config.n_layers == 1 and model.config.d_model == 16


def test_codebook_per_token_flag(synthetic_dataset, tmp_path):
    out = tmp_path / "run"
    rc = train_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(out), "--preset", "tiny",
                               "--steps", "4", "--codebook-per-token"])
    assert rc == 0
    model = VQACETokenizer.from_pretrained(out / "model")
    assert model.config.codebook_per_token and model.quantizer.embed.shape == (5, 4, model.config.latent_dim)


@pytest.mark.parametrize("quantizer", ["ema_vq", "vae", "per_token"])
def test_resume_gives_the_same_loss_curve(table, tmp_path, quantizer):
    """N steps straight == N/2 steps (then interrupted later) + --resume: identical loss values, lr and weights."""
    model = {"dropout": 0.1}  # dropout and VAE noise exercise RNG state
    if quantizer == "per_token":  # five EMA codebooks, each with its own statistics in the checkpoint
        quantizer, model = "ema_vq", {**model, "codebook_per_token": True}
    # batch 100: an epoch is a few steps, so lr decays happen before the checkpoint and after the resume
    common = dict(dataset=table.source, preset="tiny", steps=12, batch_size=100, log_every=1, eval_every=6,
                  checkpoint_every=6, lr_gamma=0.5, quantizer=quantizer, model=model, seed=3)
    straight = train(TrainConfig(output_dir=str(tmp_path / "a"), **common), table=table)
    # interrupted at step 8: the checkpoint is at 6, so steps 7-8 are redone after the resume
    part = train(TrainConfig(output_dir=str(tmp_path / "b"), **common), table=table, stop_after=8)
    assert part.model_dir is None and latest_checkpoint(tmp_path / "b").name == "step_0000006"
    resumed = train(TrainConfig(output_dir=str(tmp_path / "b"), resume=True, **common), table=table)
    a, b = _lines(tmp_path / "a", "train"), _lines(tmp_path / "b", "train")
    assert [r["step"] for r in b] == list(range(1, 13))
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    assert [r["lr"] for r in a] == [r["lr"] for r in b] and len({r["lr"] for r in a}) >= 3
    assert _lines(tmp_path / "a", "val")[-1]["val_l1"] == _lines(tmp_path / "b", "val")[-1]["val_l1"]
    wa = load_file(str(straight.model_dir / "model.safetensors"))
    wb = load_file(str(resumed.model_dir / "model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # and the resume really continued: a fresh run with another seed differs
    other = train(TrainConfig(output_dir=str(tmp_path / "c"), **{**common, "seed": 4}), table=table, stop_after=3)
    assert [r["loss"] for r in _lines(tmp_path / "c", "train")] != [r["loss"] for r in a[:3]]
    assert other.steps == 3


def test_data_loading_is_under_a_tenth_of_the_step_at_batch_1024(table, tmp_path):
    result = train(TrainConfig(dataset=table.source, output_dir=str(tmp_path), preset="small", steps=3,
                               batch_size=1024, log_every=1, eval_every=3, eval_windows=64), table=table)
    fracs = [r["data_frac"] for r in _lines(tmp_path, "train")]
    assert len(fracs) == 3 and max(fracs[1:]) < 0.10, fracs  # step 1 includes one-off warm-up


def test_train_stage_beats_hold(synthetic_dataset, tmp_path):
    steps = []
    summary = train_stage(synthetic_dataset, tmp_path / "stage", preset="tiny", steps=60, eval_every=60,
                          progress=lambda step, m: steps.append(step))
    assert steps == list(range(1, 61))
    assert summary["val_l1"] < 0.9 * summary["hold_l1"]
    assert Path(summary["model_dir"], "model.safetensors").is_file()
    assert set(summary["split"]) == {"train", "val"}


def test_push_to_hub_uploads_the_model(synthetic_dataset, tmp_path, monkeypatch):
    import huggingface_hub

    calls = {}

    def create_repo(self, repo_id, **kw):
        calls["create"] = repo_id

    def upload_folder(self, repo_id, folder_path, **kw):
        calls["upload"] = (repo_id, sorted(os.listdir(folder_path)))
        return "ok"

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    rc = train_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(tmp_path), "--preset",
                               "tiny", "--steps", "4", "--push-to-hub", "someone/vqace-test"])
    assert rc == 0
    assert calls["create"] == "someone/vqace-test"
    repo, files = calls["upload"]
    assert repo == "someone/vqace-test" and {"config.json", "model.safetensors", "README.md"} <= set(files)


def test_bad_inputs_are_one_line_errors(synthetic_dataset, tmp_path, capsys):
    with pytest.raises(InputError, match="TrainConfig.preset"):
        TrainConfig(preset="huge")
    with pytest.raises(InputError, match="unknown field 'stepz'"):
        TrainConfig.from_dict({"stepz": 3})
    with pytest.raises(InputError, match="n_layerz"):
        TrainConfig(model={"n_layerz": 2})
    with pytest.raises(InputError, match="TrainConfig.chunk_from"):
        TrainConfig(chunk_from="ctrl")
    assert train_tokenizer.build_config(train_tokenizer.parse_args(["--chunk-from", "state"])).chunk_from == "state"
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA device"):
            train(TrainConfig(dataset=str(synthetic_dataset), device="cuda", preset="tiny"))
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("preset: tiny\nbatch_sise: 3\n")
    assert train_tokenizer.main(["--config", str(cfg), "--dataset", str(synthetic_dataset)]) == 2
    assert "unknown field 'batch_sise'" in capsys.readouterr().err
    assert train_tokenizer.main(["--dataset", str(tmp_path / "missing"), "--output-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "missing") in err and "Traceback" not in err


@pytest.mark.slow
def test_torchrun_two_processes(synthetic_dataset, tmp_path):
    """DDP with gloo on CPU: same outputs format, replicas identical (EMA codebook included), resume works."""
    def run(out, *extra):
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               str(REPO / "recipes" / "train_tokenizer.py"), "--dataset", str(synthetic_dataset), "--output-dir",
               str(out), "--preset", "tiny", "--steps", "10", "--log-every", "1", "--eval-every", "5",
               "--checkpoint-every", "4", *extra]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc

    run(tmp_path / "a")
    train_rows = _lines(tmp_path / "a", "train")
    assert [r["step"] for r in train_rows] == list(range(1, 11))
    val = _lines(tmp_path / "a", "val")[-1]
    assert {"val_l1", "val_max_err", "per_joint_l1", "perplexity", "usage"} <= set(val)
    extra = json.loads((tmp_path / "a" / "model" / "training.json").read_text())
    assert extra["world_size"] == 2 and extra["replicas_identical"] is True
    # 2 ranks x batch 32 per step: throughput counts both ranks' windows
    assert train_rows[-1]["windows_per_s"] > 0
    run(tmp_path / "b", "--stop-after", "6")
    run(tmp_path / "b", "--resume")
    assert [r["loss"] for r in _lines(tmp_path / "b", "train")] == [r["loss"] for r in train_rows]


def test_no_arguments_creates_the_demo_dataset_when_missing(synthetic_dataset, tmp_path, monkeypatch):
    """Run with no dataset flag in a fresh folder: the demo's conversion stage is called to make the dataset."""
    import shutil

    import vqace.demo

    called = []

    def fake_convert_stage(out_root):
        called.append(Path(out_root))
        shutil.copytree(synthetic_dataset, Path(out_root) / "dataset")
        return Path(out_root) / "dataset"

    monkeypatch.setattr(vqace.demo, "convert_stage", fake_convert_stage)
    monkeypatch.chdir(tmp_path)
    assert train_tokenizer.main(["--preset", "tiny", "--steps", "3"]) == 0
    assert called == [Path("outputs/demo")]
    assert (tmp_path / "outputs" / "tokenizer" / "model" / "model.safetensors").is_file()
    assert train_tokenizer.main(["--preset", "tiny", "--steps", "3"]) == 0  # second time: the dataset exists
    assert len(called) == 1


def test_lr_is_stepped_once_per_epoch(table, tmp_path):
    """lr of every step = lr0 * gamma ** (epochs done // N), an epoch being ceil(train windows / batch) steps."""
    from vqace.policies.vqace.data import ChunkWindows
    from vqace.policies.vqace.training import lr_at, steps_per_epoch

    cfg = TrainConfig(dataset=table.source, output_dir=str(tmp_path), preset="tiny", steps=40, batch_size=64,
                      lr=1e-2, lr_step_epochs=2, lr_gamma=0.5, log_every=1, eval_every=40, checkpoint_every=0)
    result = train(cfg, table=table)
    n_windows = len(ChunkWindows(table, result.split["train"], cfg.model_config().chunk_size))
    epoch = steps_per_epoch(n_windows, 64)
    assert epoch == -(-n_windows // 64) and 40 // epoch >= 4, (n_windows, epoch)  # the run crosses >= 2 decays
    rows = _lines(tmp_path, "train")
    for r in rows:
        done = r["step"] - 1  # steps taken before this one
        assert r["lr"] == pytest.approx(1e-2 * 0.5 ** ((done // epoch) // 2), rel=1e-12), r
        assert r["lr"] == pytest.approx(lr_at(cfg, done, epoch), rel=1e-12)
        assert r["epoch"] == pytest.approx(r["step"] / epoch)
    assert len({r["lr"] for r in rows}) >= 3


@pytest.mark.parametrize("preset", ["paper", "small"])
def test_preset_schedules_keep_learning(preset):
    """On the demo data (6 of 8 episodes of 1451 windows) no preset's lr falls below a fifth of its start."""
    from vqace.policies.vqace.training import lr_at, steps_per_epoch

    cfg = TrainConfig(preset=preset)
    epoch = steps_per_epoch(6 * 1451, cfg.batch_size)
    last = lr_at(cfg, cfg.steps - 1, epoch)
    assert last >= 0.15 * cfg.lr, (preset, epoch, last)
    if preset == "small":
        assert last >= 0.5 * cfg.lr
    # the old per-step stepping (StepLR(100, 0.95) every step) took the paper preset's lr to 6e-7
    assert cfg.lr * 0.95 ** ((cfg.steps - 1) // 100) < 0.01 * cfg.lr or preset == "small"


def test_lr_flags_reach_the_config(synthetic_dataset, tmp_path):
    args = train_tokenizer.parse_args(["--lr", "3e-4", "--lr-step-epochs", "7", "--lr-gamma", "0.8", "--dataset",
                                       str(synthetic_dataset)])
    cfg = train_tokenizer.build_config(args)
    assert (cfg.lr, cfg.lr_step_epochs, cfg.lr_gamma) == (3e-4, 7, 0.8)
    assert (TrainConfig(preset="paper").lr_step_epochs, TrainConfig(preset="paper").lr_gamma) == (100, 0.95)
    with pytest.raises(InputError, match="lr_step_epochs"):
        TrainConfig.from_dict({"lr_step": 100})
    with pytest.raises(InputError, match="lr_gamma"):
        TrainConfig(lr_gamma=1.5)


class _RunsCode:
    """A pickled object that would create a file when unpickled."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_resume_state_is_never_unpickled(table, tmp_path):
    """The state file is read with weights_only=True: plain tensors load, a pickled object is refused unrun."""
    from vqace.policies.vqace.training import STATE_FILE, load_resume_state

    common = dict(dataset=table.source, preset="tiny", steps=8, checkpoint_every=4, eval_every=8, seed=2)
    train(TrainConfig(output_dir=str(tmp_path), **common), table=table, stop_after=5)
    ckpt = latest_checkpoint(tmp_path)
    state = load_resume_state(ckpt)  # RNG states as tensors and plain values
    assert isinstance(state["ranks"][0]["rng"]["python"]["state"], torch.Tensor)
    marker = tmp_path / "code_ran"
    torch.save({**state, "extra": _RunsCode(marker)}, ckpt / STATE_FILE)
    with pytest.raises(InputError, match="refused"):
        train(TrainConfig(output_dir=str(tmp_path), resume=True, **common), table=table)
    assert not marker.exists()
    # a checkpoint of an older vqace (no epoch length: the lr was stepped per optimiser step) is refused by name
    torch.save({k: v for k, v in state.items() if k != "epoch_steps"}, ckpt / STATE_FILE)
    with pytest.raises(InputError, match="older vqace"):
        train(TrainConfig(output_dir=str(tmp_path), resume=True, **common), table=table)


def test_resume_refuses_a_changed_model_or_epoch(table, tmp_path):
    common = dict(dataset=table.source, preset="tiny", steps=8, checkpoint_every=4, eval_every=8, seed=2)
    train(TrainConfig(output_dir=str(tmp_path), **common), table=table, stop_after=5)
    with pytest.raises(InputError, match="'codebook_size'"):
        train(TrainConfig(output_dir=str(tmp_path), resume=True, model={"codebook_size": 8}, **common), table=table)
    with pytest.raises(InputError, match="an epoch was"):
        train(TrainConfig(output_dir=str(tmp_path), resume=True, **{**common, "batch_size": 7}), table=table)
