"""save_pretrained / from_pretrained / push_to_hub of the VQ-ACE tokenizer (no network: patched hub, local cache)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from vqace import keys
from vqace.errors import CompatibilityError, InputError
from vqace.hand import joints
from vqace.policies.vqace import VQACEConfig, VQACETokenizer


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture()
def trained() -> VQACETokenizer:
    """A small tokenizer with dataset statistics and a codebook moved by a few training steps."""
    torch.manual_seed(0)
    stats = {"min": torch.linspace(-0.2, 0.1, 11), "max": torch.linspace(0.8, 1.9, 11)}
    m = VQACETokenizer(VQACEConfig.small(), stats=stats).train()
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    for _ in range(3):
        q = torch.rand(16, 11)
        loss, _ = m({keys.Q: q, keys.ACTION_CHUNK: q[:, None] + 0.1 * torch.randn(16, 50, 11)})
        opt.zero_grad()
        loss.backward()
        opt.step()
    return m.eval()


EXTRA = {"dataset": "someone/glove-hand", "split": {"train": [0, 1, 2], "val": [3]},
         "metrics": {"val_l1": 0.0512, "perplexity": 3.7}}


def _same_outputs(a: VQACETokenizer, b: VQACETokenizer) -> None:
    g = torch.Generator().manual_seed(5)
    q = torch.rand(7, 11, generator=g)
    chunk = q[:, None] + 0.1 * torch.randn(7, 50, 11, generator=g)
    idx = torch.randint(0, 4, (7, 5), generator=g)
    assert torch.equal(a.decode(q, idx), b.decode(q, idx))
    assert torch.equal(a.encode(q, chunk), b.encode(q, chunk))
    assert torch.equal(a.reconstruct(q, chunk), b.reconstruct(q, chunk))


def test_roundtrip_identical_outputs(trained, tmp_path):
    out = trained.save_pretrained(tmp_path / "ckpt", extra=EXTRA)
    assert {p.name for p in out.iterdir()} == {"config.json", "model.safetensors", "README.md", "training.json"}
    loaded = VQACETokenizer.from_pretrained(out)
    assert not loaded.training and loaded.config == trained.config
    assert torch.equal(loaded.stat_max, trained.stat_max) and torch.equal(loaded.quantizer.embed,
                                                                          trained.quantizer.embed)
    _same_outputs(trained, loaded)
    assert json.loads((out / "training.json").read_text()) == EXTRA
    card = (out / "README.md").read_text()
    assert "someone/glove-hand" in card and "val_l1" in card and "from_pretrained" in card
    assert card.startswith("---\n") and "library_name: vqace" in card


@pytest.mark.parametrize("bottleneck", [{"quantizer": "fsq"}, {"quantizer": "rvq"}, {"quantizer": "vae"},
                                        {"codebook_per_token": True}], ids=["fsq", "rvq", "vae", "per_token"])
def test_roundtrip_other_bottlenecks(bottleneck, tmp_path):
    torch.manual_seed(1)
    m = VQACETokenizer(VQACEConfig.small(**bottleneck)).train()
    q = torch.rand(3, 11)
    chunk = q[:, None] + 0.1 * torch.randn(3, 50, 11)
    m({keys.Q: q, keys.ACTION_CHUNK: chunk})  # fills an EMA codebook from data
    m.eval()
    m.save_pretrained(tmp_path)
    loaded = VQACETokenizer.from_pretrained(tmp_path)
    assert torch.equal(m.reconstruct(q, chunk), loaded.reconstruct(q, chunk))
    if bottleneck.get("codebook_per_token"):
        assert loaded.config.codebook_per_token and "one codebook per token" in (tmp_path / "README.md").read_text()


def _populate_cache(cache: Path, repo_id: str, src: Path, commit: str = "a" * 40) -> None:
    """Lay out a checkpoint folder the way huggingface_hub's cache stores a downloaded snapshot."""
    root = cache / f"models--{repo_id.replace('/', '--')}"
    (root / "refs").mkdir(parents=True)
    (root / "refs" / "main").write_text(commit)
    shutil.copytree(src, root / "snapshots" / commit)


def test_from_repo_id_uses_offline_cache(trained, tmp_path, monkeypatch):
    from huggingface_hub import constants

    trained.save_pretrained(tmp_path / "src", extra=EXTRA)
    cache = tmp_path / "hub"
    _populate_cache(cache, "someone/vqace-tok", tmp_path / "src")
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    loaded = VQACETokenizer.from_pretrained("someone/vqace-tok")
    _same_outputs(trained, loaded)
    with pytest.raises(InputError, match="someone/missing: not in the local hub cache"):
        VQACETokenizer.from_pretrained("someone/missing")


def test_push_to_hub_patched(trained, monkeypatch):
    from huggingface_hub import HfApi

    calls = {}

    def create_repo(self, repo_id, **kw):
        calls["create"] = (repo_id, kw)
        return f"https://huggingface.co/{repo_id}"

    def upload_folder(self, *, repo_id, folder_path, **kw):
        folder = Path(folder_path)
        calls["upload"] = (repo_id, kw, {p.name: p.read_bytes() for p in folder.iterdir()})
        return "commit-info"

    monkeypatch.setattr(HfApi, "create_repo", create_repo)
    monkeypatch.setattr(HfApi, "upload_folder", upload_folder)
    info = trained.push_to_hub("someone/vqace-tok", private=True, commit_message="v1", extra=EXTRA)
    assert info == "commit-info"
    assert calls["create"][0] == "someone/vqace-tok" and calls["create"][1]["private"] is True
    assert calls["create"][1]["exist_ok"] is True
    repo, kw, files = calls["upload"]
    assert repo == "someone/vqace-tok" and kw["commit_message"] == "v1"
    assert set(files) == {"config.json", "model.safetensors", "README.md", "training.json"}
    assert b'VQACETokenizer.from_pretrained("someone/vqace-tok")' in files["README.md"]
    assert json.loads(files["config.json"]) == trained.config.to_dict()


def test_missing_file(trained, tmp_path):
    trained.save_pretrained(tmp_path)
    (tmp_path / "model.safetensors").unlink()
    with pytest.raises(InputError, match=r"model\.safetensors: missing"):
        VQACETokenizer.from_pretrained(tmp_path)


def test_not_a_checkpoint_path(tmp_path):
    with pytest.raises(InputError, match="not a checkpoint folder"):
        VQACETokenizer.from_pretrained(tmp_path / "nope")


def _save_with_config(model, folder, **fields):
    """Save ``model`` to ``folder``, then overwrite ``fields`` in its config.json (a hand-edited checkpoint)."""
    model.save_pretrained(folder)
    cfg = json.loads((folder / "config.json").read_text())
    cfg.update(fields)
    (folder / "config.json").write_text(json.dumps(cfg))


def test_shape_mismatch(trained, tmp_path):
    _save_with_config(trained, tmp_path, dim_feedforward=128)
    with pytest.raises(CompatibilityError, match=r"tensor '.*linear1\.weight' has shape \(64, 32\)"):
        VQACETokenizer.from_pretrained(tmp_path)


def test_unknown_config_field(trained, tmp_path):
    _save_with_config(trained, tmp_path, n_layer=2)
    with pytest.raises(InputError, match=r"config\.json: unknown config field 'n_layer'"):
        VQACETokenizer.from_pretrained(tmp_path)


def test_invalid_config_value_names_file_and_field(trained, tmp_path):
    _save_with_config(trained, tmp_path, codebook_size=0)
    with pytest.raises(InputError, match=r"config\.json: VQACEConfig\.codebook_size"):
        VQACETokenizer.from_pretrained(tmp_path)


def test_joint_names_must_match(trained, tmp_path):
    trained.save_pretrained(tmp_path)
    VQACETokenizer.from_pretrained(tmp_path, expected_joint_names=joints.JOINT_NAMES)
    swapped = list(joints.JOINT_NAMES)
    swapped[3], swapped[4] = swapped[4], swapped[3]
    with pytest.raises(CompatibilityError, match="joint names/order"):
        VQACETokenizer.from_pretrained(tmp_path, expected_joint_names=swapped)
    with pytest.raises(CompatibilityError, match="my_env: joint names/order"):
        trained.check_compatible(swapped, where="my_env")
    with pytest.raises(CompatibilityError, match="fps 30"):
        trained.check_compatible(joints.JOINT_NAMES, fps=30, where="my_env")
