"""save_pretrained / from_pretrained / push_to_hub of the VQ-ACE tokenizer (no network: patched hub, local cache)."""

from __future__ import annotations

import json
import os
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


def _patch_hf_api(monkeypatch) -> dict:
    """Replace HfApi's network calls by recorders; returns the dict they fill (``token`` from ``HfApi(token=)``)."""
    from huggingface_hub import HfApi, RepoUrl

    calls: dict = {}

    def create_repo(self, repo_id, **kw):
        calls["create"] = (repo_id, {**kw, "token": self.token})
        return RepoUrl(f"https://huggingface.co/{repo_id if '/' in repo_id else 'me/' + repo_id}")  # as the hub

    def create_branch(self, repo_id, *, branch, **kw):
        calls["branch"] = (repo_id, branch, kw)

    def upload_folder(self, *, repo_id, folder_path, **kw):
        folder = Path(folder_path)
        calls["upload"] = (repo_id, {**kw, "token": self.token}, {p.name: p.read_bytes() for p in folder.iterdir()})
        return "commit-info"

    monkeypatch.setattr(HfApi, "create_repo", create_repo)
    monkeypatch.setattr(HfApi, "create_branch", create_branch)
    monkeypatch.setattr(HfApi, "upload_folder", upload_folder)
    return calls


def test_push_to_hub_patched(trained, monkeypatch):
    calls = _patch_hf_api(monkeypatch)
    info = trained.push_to_hub("someone/vqace-tok", private=True, commit_message="v1", extra=EXTRA, token="hf_x",
                               branch="dev", create_pr=True)
    assert info == "commit-info"
    repo, kw = calls["create"]
    assert repo == "someone/vqace-tok" and kw["private"] is True and kw["exist_ok"] is True
    assert kw["token"] == "hf_x" and kw["repo_type"] == "model"
    assert calls["branch"][:2] == ("someone/vqace-tok", "dev")  # a new branch is created before the upload
    repo, kw, files = calls["upload"]
    assert repo == "someone/vqace-tok" and kw["commit_message"] == "v1" and kw["token"] == "hf_x"
    assert kw["revision"] == "dev" and kw["create_pr"] is True and kw["repo_type"] == "model"
    assert set(files) == {"config.json", "model.safetensors", "README.md", "training.json"}
    assert b'VQACETokenizer.from_pretrained("someone/vqace-tok")' in files["README.md"]
    assert json.loads(files["config.json"]) == {"type": "vqace", **trained.config.to_dict()}
    assert json.loads(files["training.json"]) == EXTRA


def test_push_to_hub_defaults_follow_the_mixin(trained, monkeypatch, tmp_path):
    """private=None (the hub's default), no branch (main), no PR; save_pretrained(push_to_hub=True) pushes too."""
    from huggingface_hub import PyTorchModelHubMixin

    assert isinstance(trained, PyTorchModelHubMixin)
    calls = _patch_hf_api(monkeypatch)
    trained.push_to_hub("someone/vqace-tok")
    assert calls["create"][1]["private"] is None and calls["create"][1]["token"] is None
    assert "branch" not in calls
    assert calls["upload"][1]["revision"] is None and calls["upload"][1]["create_pr"] is None
    assert "training.json" not in calls["upload"][2]
    calls.clear()
    out = trained.save_pretrained(tmp_path / "tok", push_to_hub=True, repo_id="someone/other", extra=EXTRA,
                                  commit_message="from save", private=False)
    assert out == "commit-info" and (tmp_path / "tok" / "training.json").is_file()
    assert calls["create"][0] == "someone/other" and calls["create"][1]["private"] is False
    assert calls["upload"][1]["commit_message"] == "from save" and "training.json" in calls["upload"][2]
    calls.clear()
    trained.save_pretrained(tmp_path / "my-tok", push_to_hub=True)  # repo id defaults to the folder's name
    assert calls["create"][0] == "my-tok" and calls["upload"][0] == "me/my-tok"  # the hub completes the owner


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


# ---------------------------------------------------------------------------------------------- mixin conventions
def test_config_has_type_and_old_folders_still_load(trained, tmp_path):
    trained.save_pretrained(tmp_path / "new")
    cfg = json.loads((tmp_path / "new" / "config.json").read_text())
    assert cfg["type"] == "vqace" and next(iter(cfg)) == "type"
    # a folder saved before the field existed: no "type"
    old = tmp_path / "old"
    trained.save_pretrained(old)
    cfg.pop("type")
    (old / "config.json").write_text(json.dumps(cfg))
    _same_outputs(trained, VQACETokenizer.from_pretrained(old))
    # another model's config is refused in one line naming the file
    (old / "config.json").write_text(json.dumps({**cfg, "type": "act"}))
    with pytest.raises(InputError, match=r"old/config\.json: type 'act' is not a VQ-ACE tokenizer"):
        VQACETokenizer.from_pretrained(old)


def test_corrupt_files_are_one_line_errors(trained, tmp_path):
    trained.save_pretrained(tmp_path)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(InputError, match=r"config\.json: not valid JSON"):
        VQACETokenizer.from_pretrained(tmp_path)
    trained.save_pretrained(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"\x00" * 16)
    with pytest.raises(InputError, match=r"model\.safetensors: cannot read safetensors file") as exc:
        VQACETokenizer.from_pretrained(tmp_path)
    assert "\n" not in str(exc.value).strip()


def test_repo_id_through_patched_snapshot_download(trained, tmp_path, monkeypatch):
    """from_pretrained(repo id, revision, cache_dir, force_download, token, local_files_only) reaches the hub call."""
    import huggingface_hub

    src = trained.save_pretrained(tmp_path / "snapshot", extra=EXTRA)
    seen = {}

    def snapshot_download(**kw):
        seen.update(kw)
        return str(src)

    monkeypatch.setattr(huggingface_hub, "snapshot_download", snapshot_download)
    loaded = VQACETokenizer.from_pretrained("someone/vqace-tok", revision="v1", cache_dir=tmp_path / "cache",
                                            force_download=True, token="hf_x", local_files_only=True)
    _same_outputs(trained, loaded)
    assert seen["repo_id"] == "someone/vqace-tok" and seen["revision"] == "v1" and seen["repo_type"] == "model"
    assert seen["cache_dir"] == tmp_path / "cache" and seen["force_download"] is True
    assert seen["token"] == "hf_x" and seen["local_files_only"] is True
    assert set(seen["allow_patterns"]) == {"config.json", "model.safetensors", "README.md", "training.json"}


def test_local_files_only_without_cache_is_one_line(tmp_path, monkeypatch):
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    with pytest.raises(InputError, match=r"someone/absent: not in the local hub cache .*local_files_only=True"):
        VQACETokenizer.from_pretrained("someone/absent", cache_dir=tmp_path / "empty", local_files_only=True)


def test_map_location(trained, tmp_path):
    trained.save_pretrained(tmp_path)
    on_meta = VQACETokenizer.from_pretrained(tmp_path, map_location="meta")
    assert {p.device.type for p in on_meta.parameters()} == {"meta"}
    assert {b.device.type for b in on_meta.buffers()} == {"meta"}
    on_cpu = VQACETokenizer.from_pretrained(tmp_path, map_location=torch.device("cpu"))
    assert {p.device.type for p in on_cpu.parameters()} == {"cpu"}
    with pytest.raises(InputError, match="map_location: 'gpu0' is not a torch device"):
        VQACETokenizer.from_pretrained(tmp_path, map_location="gpu0")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_map_location_cuda(trained, tmp_path):
    trained.save_pretrained(tmp_path)
    tok = VQACETokenizer.from_pretrained(tmp_path, map_location="cuda")
    assert {p.device.type for p in tok.parameters()} == {"cuda"}
    q, idx = torch.rand(3, 11), torch.randint(0, 4, (3, 5))
    assert torch.allclose(tok.decode(q.cuda(), idx.cuda()).cpu(), trained.decode(q, idx), atol=1e-5)


def test_published_files_hold_no_local_paths(trained, tmp_path, monkeypatch):
    """Dataset and output paths recorded by a training run appear as their last component only."""
    home = os.path.expanduser("~")
    data = tmp_path / "data" / "glove-lerobot"
    extra = {"dataset": str(data), "split": {"train": [0, 1], "val": [2]},
             "train_config": {"dataset": str(data), "output_dir": str(tmp_path / "runs" / "tok"),
                              "config": Path(home) / "cfg" / "train.yaml", "resume": False},
             "command": f"python recipes/train_tokenizer.py --dataset {data} --output-dir={tmp_path}/runs/tok",
             "home": home, "hub_dataset": "someone/glove-hand", "source": "../shared/data/glove/x.bvh",
             "link": "https://huggingface.co/someone/glove-hand"}
    out = trained.save_pretrained(tmp_path / "ckpt", extra=extra)
    calls = _patch_hf_api(monkeypatch)
    trained.push_to_hub("someone/vqace-tok", extra=extra)
    published = {name: (out / name).read_text() for name in ("README.md", "training.json", "config.json")}
    published.update({f"hub:{k}": v.decode() for k, v in calls["upload"][2].items() if k != "model.safetensors"})
    for name, text in published.items():
        assert str(tmp_path) not in text and home not in text, name
    record = json.loads(published["training.json"])
    assert record["dataset"] == "glove-lerobot" and record["train_config"]["output_dir"] == "tok"
    assert record["train_config"]["config"] == "train.yaml" and record["home"] == "<local path>"
    assert record["command"] == "python recipes/train_tokenizer.py --dataset glove-lerobot --output-dir=tok"
    assert record["hub_dataset"] == "someone/glove-hand" and record["source"] == "../shared/data/glove/x.bvh"
    assert record["link"] == "https://huggingface.co/someone/glove-hand" and record["split"] == extra["split"]
    assert "Dataset: glove-lerobot." in published["README.md"]
