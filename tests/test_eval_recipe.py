"""recipes/eval_tokenizer.py: every codec on the same validation episodes, equal bits, table + JSON + PNG."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

from vqace.policies.vqace.training import TrainConfig, train

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "recipes"))
import eval_tokenizer  # noqa: E402  (recipes are flat scripts, imported here by path)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One intra-op thread: the 2 shared cores are oversubscribed (see test_train_recipe.py)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_eval_trains_variants_and_compares_at_equal_bits(synthetic_dataset, tmp_path, capsys):
    out = tmp_path / "eval"
    rc = eval_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(out), "--preset", "tiny",
                              "--steps", "30", "--plot-seconds", "2"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    rows = {r["method"]: r for r in res["rows"]}
    assert set(rows) == {"VQ-ACE", "VQ-ACE unconditional", "VQ-ACE per-token codebooks", "VQ-ACE continuous (VAE)",
                         "VQ-ACE causal + residual",
                         "k-means", "PCA", "DCT (FAST-style)", "hold q_t"}
    for name in ("VQ-ACE", "VQ-ACE unconditional", "VQ-ACE per-token codebooks", "VQ-ACE causal + residual", "PCA",
                 "DCT (FAST-style)"):
        assert rows[name]["bits"] == 10.0, name
    assert rows["VQ-ACE continuous (VAE)"]["bits"] is None and rows["hold q_t"]["bits"] == 0.0
    # few training windows: k-means falls back to n_train/2 centroids and says so
    n_train = res["train_windows"]
    assert n_train < 2048 and f"n_train/2 = {n_train // 2}" in rows["k-means"]["notes"]
    assert rows["k-means"]["bits"] == pytest.approx(torch.tensor(n_train // 2).log2().item())
    # the held-out episodes are the ones every variant trained without
    for slug in ("vqace", "vqace_unconditional", "vqace_pertoken_codebooks", "vqace_continuous_vae"):
        extra = json.loads((out / "models" / slug / "model" / "training.json").read_text())
        assert extra["split"] == res["split"]
    per_token = json.loads((out / "models" / "vqace_pertoken_codebooks" / "model" / "config.json").read_text())
    assert per_token["codebook_per_token"] is True
    assert "one codebook per token" in rows["VQ-ACE per-token codebooks"]["notes"]
    assert all(r["l1"] <= r["max_err"] for r in rows.values())
    assert rows["PCA"]["l1"] < rows["hold q_t"]["l1"]
    assert 1 <= rows["VQ-ACE"]["distinct_codes"] <= min(1024, res["val_windows"])
    assert 1 <= rows["k-means"]["distinct_codes"] <= n_train // 2
    assert rows["hold q_t"]["distinct_codes"] == 1 and rows["VQ-ACE continuous (VAE)"]["distinct_codes"] is None
    md = (out / "results.md").read_text()
    assert "| VQ-ACE | 10 |" in md and "| hold q_t | 0 |" in md
    assert (out / "trajectories.png").stat().st_size > 10_000
    assert "val L1 (rad)" in capsys.readouterr().out


def test_eval_reuses_a_checkpoint_and_its_split(synthetic_dataset, tmp_path, capsys):
    """A checkpoint trained on split S makes the evaluation use S; one trained on another split is refused."""
    split = {"train": [0, 1, 2], "val": [3]}
    run = train(TrainConfig(dataset=str(synthetic_dataset), output_dir=str(tmp_path / "m"), preset="tiny", steps=5),
                split=split)
    out = tmp_path / "eval"
    rc = eval_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(out), "--checkpoint",
                              str(run.model_dir), "--skip-variants", "VQ-ACE unconditional",
                              "VQ-ACE per-token codebooks", "VQ-ACE continuous (VAE)", "VQ-ACE causal + residual",
                              "--plot-seconds", "1"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["split"] == split and res["split_source"].startswith("from ")
    other = train(TrainConfig(dataset=str(synthetic_dataset), output_dir=str(tmp_path / "o"), preset="tiny",
                              steps=5), split={"train": [1, 2, 3], "val": [0]})
    rc = eval_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(out), "--checkpoint",
                              str(run.model_dir), "--vae-checkpoint", str(other.model_dir), "--skip-variants",
                              "VQ-ACE unconditional", "VQ-ACE per-token codebooks"])
    assert rc == 2  # a variant scored on other held-out episodes would not be comparable
    # a checkpoint trained on the action column is not scored on next-state chunks (nor the other way round)
    rc = eval_tokenizer.main(["--dataset", str(synthetic_dataset), "--output-dir", str(tmp_path / "e2"),
                              "--checkpoint", str(run.model_dir), "--chunk-from", "state", "--skip-variants",
                              "VQ-ACE unconditional", "VQ-ACE per-token codebooks", "VQ-ACE continuous (VAE)",
                              "VQ-ACE causal + residual"])
    assert rc == 2 and "--chunk-from action" in capsys.readouterr().err


def test_eval_over_seeds_on_named_held_out_files(synthetic_dataset, tmp_path):
    """--seeds trains one model per seed and reports mean ± std; --val-sources holds out the named files."""
    import shutil

    from vqace import keys as K

    ds = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, ds)
    record = json.loads((ds / K.COMPAT_FILE).read_text())
    record["episodes"] = [{"source": f"/data/rec{e}.bvh", "task": "t", "frames": 1} for e in range(4)]
    (ds / K.COMPAT_FILE).write_text(json.dumps(record))
    out = tmp_path / "eval"
    rc = eval_tokenizer.main(["--dataset", str(ds), "--output-dir", str(out), "--preset", "tiny", "--steps", "8",
                              "--seeds", "0", "1", "--val-sources", "rec1.bvh", "rec3.bvh", "--skip-variants",
                              "VQ-ACE unconditional", "VQ-ACE per-token codebooks", "VQ-ACE continuous (VAE)",
                              "VQ-ACE causal + residual", "--plot-seconds", "1"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["split"] == {"train": [0, 2], "val": [1, 3]} and res["seeds"] == [0, 1]
    rows = {r["method"]: r for r in res["rows"]}
    vq = rows["VQ-ACE"]
    assert [p["seed"] for p in vq["per_seed"]] == [0, 1]
    l1s = torch.tensor([p["l1"] for p in vq["per_seed"]], dtype=torch.float64)
    assert vq["l1"] == pytest.approx(float(l1s.mean())) and vq["l1_std"] == pytest.approx(float(l1s.std()))
    assert l1s[0] != l1s[1]  # two seeds, two models
    assert (out / "models" / "vqace_s0").is_dir() and (out / "models" / "vqace_s1").is_dir()
    assert rows["hold q_t"]["ratio_to_hold"] == pytest.approx(1.0) and rows["hold q_t"]["l1_std"] == 0.0
    assert vq["ratio_to_hold"] == pytest.approx(float((l1s / res["hold_l1"]).mean()))
    assert " ± " in (out / "results.md").read_text()
    # a named file that is not in the dataset, and a checkpoint with several seeds, are refused
    assert eval_tokenizer.main(["--dataset", str(ds), "--output-dir", str(out), "--val-sources", "nope.bvh"]) == 2
    assert eval_tokenizer.main(["--dataset", str(ds), "--output-dir", str(out), "--seeds", "0", "1",
                                "--checkpoint", str(out / "models" / "vqace_s0" / "model")]) == 2
