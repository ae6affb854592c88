"""Checkpoint folders and the Hugging Face hub: ``config.json`` + ``model.safetensors`` + ``README.md`` card.

The layout matches LeRobot policies (a config JSON next to a safetensors state dict), plus ``training.json`` with
whatever training metadata the recipe passes as ``extra`` (dataset repo id, split episode indices, metrics).
Download goes through ``huggingface_hub.snapshot_download``, which reads the local cache when ``HF_HUB_OFFLINE=1``;
upload through ``HfApi.create_repo`` + ``HfApi.upload_folder``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from safetensors.torch import load_file, save_file

from vqace.errors import CompatibilityError, InputError
from vqace.policies.vqace.configuration_vqace import VQACEConfig

if TYPE_CHECKING:
    from vqace.policies.vqace.modeling_vqace import VQACETokenizer

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "README.md"
TRAINING_FILE = "training.json"
FILES = (CONFIG_FILE, WEIGHTS_FILE, CARD_FILE, TRAINING_FILE)


def _json_default(obj: Any):
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"extra: value of type {type(obj).__name__} is not JSON serialisable")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def model_card(model: VQACETokenizer, extra: dict | None = None, repo_id: str | None = None) -> str:
    """The README.md model card: what the model is, data, metrics, how to load and use it."""
    cfg = model.config
    extra = extra or {}
    dataset = extra.get("dataset") or extra.get("dataset_repo_id")
    front = ["---", "library_name: vqace", "license: apache-2.0", "pipeline_tag: robotics",
             "tags:", "- robotics", "- vq-ace", "- action-tokenizer", "- dexterous-manipulation"]
    if isinstance(dataset, str) and "/" in dataset and not os.path.isabs(dataset):
        front += ["datasets:", f"- {dataset}"]
    front.append("---")
    name = repo_id or "path/to/checkpoint"
    ema = ("EMA vector quantiser, one codebook per token position" if cfg.codebook_per_token
           else "EMA vector quantiser (the paper's)")
    kind = {"ema_vq": ema, "vae": "continuous VAE (the paper's ablation)",
            "fsq": f"finite scalar quantisation, levels {cfg.fsq_levels}",
            "rvq": f"residual VQ, {cfg.rvq_depth} stages of {cfg.rvq_codebook_size} codes"}[cfg.quantizer]
    bits = "continuous latents" if not cfg.is_discrete else f"{cfg.bits_per_chunk:g} bits per chunk"
    lines = front + [
        "",
        "# VQ-ACE action-chunk tokenizer",
        "",
        f"A {'conditional' if cfg.conditional else 'unconditional'} autoencoder of hand-action chunks (VQ-ACE, "
        f"section 3.B): {cfg.chunk_size} steps ({cfg.chunk_size / cfg.fps:g} s at {cfg.fps:g} Hz) of "
        f"{cfg.action_dim} joints <-> {cfg.num_tokens} tokens of {cfg.codebook_size} codes ({bits}). "
        f"Bottleneck: {kind}. Encoder causal: {cfg.encoder_causal}; decoder causal: {cfg.decoder_causal}.",
        "",
        f"Joints (actuator order, radians): {', '.join(cfg.joint_names)}.",
        "",
        "## Training data",
        "",
        f"Dataset: {dataset if dataset else 'not recorded'}.",
    ]
    split = extra.get("split")
    if isinstance(split, dict):
        for part, eps in split.items():
            if isinstance(eps, (list, tuple)):
                lines.append(f"- {part} episodes ({len(eps)}): {list(eps)[:20]}{' ...' if len(eps) > 20 else ''}")
    metrics = extra.get("metrics")
    lines += ["", "## Metrics", ""]
    if isinstance(metrics, dict) and metrics:
        lines += ["| metric | value |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in metrics.items() if not isinstance(v, (dict, list))]
    else:
        lines.append("No metrics recorded.")
    lines += [
        "", "## Usage", "",
        "```python",
        "import torch",
        "from vqace.policies.vqace import VQACETokenizer",
        "",
        f'tok = VQACETokenizer.from_pretrained("{name}")',
        f"q = torch.zeros(1, {cfg.action_dim})  # current joint positions q_t (radians)",
    ]
    if cfg.is_discrete:
        lines += [f"tokens = torch.zeros(1, {cfg.num_tokens}, dtype=torch.long)  # codes in [0, {cfg.codebook_size})",
                  f"chunk = tok.decode(q, tokens)  # (1, {cfg.chunk_size}, {cfg.action_dim}) radians"]
    else:
        lines += [f"z = torch.zeros(1, {cfg.num_tokens}, {cfg.latent_dim})",
                  f"chunk = tok.decode_latents(q, z)  # (1, {cfg.chunk_size}, {cfg.action_dim}) radians"]
    lines += ["```", "", "Files: `config.json` (hyperparameters, joint names, ctrl ranges, fps), `model.safetensors` "
              "(weights, codebook and the dataset min/max used for normalisation)"
              + (", `training.json` (training metadata)." if extra else "."), ""]
    return "\n".join(lines)


def save_pretrained(model: VQACETokenizer, directory: str | Path, *, extra: dict | None = None,
                    repo_id: str | None = None) -> Path:
    """Write the checkpoint folder; returns its path. Files are written to temporaries and renamed into place."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    texts = {CONFIG_FILE: json.dumps(model.config.to_dict(), indent=2) + "\n",
             CARD_FILE: model_card(model, extra, repo_id)}
    if extra is not None:
        texts[TRAINING_FILE] = json.dumps(extra, indent=2, default=_json_default) + "\n"
    tmp = directory / f".{WEIGHTS_FILE}.tmp"
    save_file(state, str(tmp), metadata={"format": "pt", "vqace_format_version": str(model.config.format_version)})
    os.replace(tmp, directory / WEIGHTS_FILE)
    for name, text in texts.items():
        t = directory / f".{name}.tmp"
        t.write_text(text)
        os.replace(t, directory / name)
    logger.info("saved VQ-ACE tokenizer to %s", directory)
    return directory


def _resolve(path_or_repo_id: str | Path, revision: str | None) -> Path:
    p = Path(path_or_repo_id).expanduser()
    if p.is_dir():
        return p
    s = str(path_or_repo_id)
    if p.exists() or s.startswith((".", "/", "~")) or s.count("/") != 1:
        raise InputError(f"{s}: not a checkpoint folder (and not a hub repo id of the form 'owner/name')")
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError

    try:
        return Path(snapshot_download(repo_id=s, revision=revision, repo_type="model",
                                      allow_patterns=list(FILES)))
    except LocalEntryNotFoundError as exc:
        raise InputError(f"{s}: not in the local hub cache and the hub cannot be reached "
                         f"(HF_HUB_OFFLINE={os.environ.get('HF_HUB_OFFLINE', '0')}): {exc}") from None
    except (HfHubHTTPError, OSError) as exc:  # repo not found, gated, network down
        raise InputError(f"{s}: hub download failed: {exc}") from None


def from_pretrained(cls, path_or_repo_id: str | Path, *, revision: str | None = None,
                    expected_joint_names=None) -> VQACETokenizer:
    """Load a checkpoint folder or hub repo (see :meth:`VQACETokenizer.from_pretrained`)."""
    root = _resolve(path_or_repo_id, revision)
    cfg_path, w_path = root / CONFIG_FILE, root / WEIGHTS_FILE
    for f in (cfg_path, w_path):
        if not f.is_file():
            raise InputError(f"{f}: missing (a VQ-ACE checkpoint needs {CONFIG_FILE} and {WEIGHTS_FILE})")
    try:
        data = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{cfg_path}: not valid JSON ({exc})") from None
    config = VQACEConfig.from_dict(data, where=str(cfg_path))
    if expected_joint_names is not None and list(expected_joint_names) != config.joint_names:
        raise CompatibilityError(f"{cfg_path}: joint names/order {config.joint_names} do not match the "
                                 f"expected {list(expected_joint_names)}")
    try:
        state = load_file(str(w_path))
    except Exception as exc:  # safetensors raises its own error types for corrupt files
        raise InputError(f"{w_path}: cannot read safetensors file ({exc})") from None
    model = cls(config)
    want = model.state_dict()
    missing = sorted(set(want) - set(state))
    unexpected = sorted(set(state) - set(want))
    if missing or unexpected:
        raise CompatibilityError(f"{w_path}: tensors do not match {cfg_path.name}: missing {missing[:5]}, "
                                 f"unexpected {unexpected[:5]}")
    for k, v in want.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise CompatibilityError(f"{w_path}: tensor {k!r} has shape {tuple(state[k].shape)} but "
                                     f"{cfg_path.name} implies {tuple(v.shape)}")
    model.load_state_dict(state, strict=True)
    # The normalisation constants derive from the loaded statistics.
    model.refresh_normalization()
    model.eval()
    logger.info("loaded VQ-ACE tokenizer from %s", root)
    return model


def push_to_hub(model: VQACETokenizer, repo_id: str, *, private: bool = False,
                commit_message: str = "Upload VQ-ACE tokenizer", extra: dict | None = None):
    """Create the model repo (exist_ok) and upload the checkpoint folder; returns ``HfApi.upload_folder``'s result."""
    from huggingface_hub import HfApi

    api = HfApi()
    api.create_repo(repo_id=repo_id, repo_type="model", private=private, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="vqace_push_") as tmp:
        save_pretrained(model, tmp, extra=extra, repo_id=repo_id)
        info = api.upload_folder(repo_id=repo_id, repo_type="model", folder_path=tmp,
                                 commit_message=commit_message)
    logger.info("pushed VQ-ACE tokenizer to %s", repo_id)
    return info
