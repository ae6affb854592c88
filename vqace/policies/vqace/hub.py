"""Checkpoint folders and the Hugging Face hub: ``config.json`` + ``model.safetensors`` + ``README.md`` card.

The layout matches LeRobot policies (a config JSON with a ``type`` field next to a safetensors state dict), plus
``training.json`` with whatever training metadata the recipe passes as ``extra`` (dataset, split episode indices,
metrics). :class:`~vqace.policies.vqace.modeling_vqace.VQACETokenizer` subclasses ``huggingface_hub``'s
``PyTorchModelHubMixin`` and its ``save_pretrained`` / ``from_pretrained`` / ``push_to_hub`` take the mixin's
arguments; they call the functions here, which keep this project's file layout and one-line errors.

Download goes through ``huggingface_hub.snapshot_download`` (one call for the four files; it reads the local cache
when ``HF_HUB_OFFLINE=1`` or ``local_files_only=True``); upload through ``HfApi.create_repo`` +
``HfApi.upload_folder``, as the mixin does. Published files (card, training record) hold no absolute local path:
:func:`public_record` replaces each one by its last component before anything is written.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import tempfile
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import TYPE_CHECKING, Any

import torch
from safetensors.torch import load_file, save_file

from vqace.errors import CompatibilityError, InputError
from vqace.hand.compat import check_compatible
from vqace.policies.vqace.configuration_vqace import VQACEConfig

if TYPE_CHECKING:
    from vqace.policies.vqace.modeling_vqace import VQACETokenizer

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "README.md"
TRAINING_FILE = "training.json"
FILES = (CONFIG_FILE, WEIGHTS_FILE, CARD_FILE, TRAINING_FILE)
#: The ``type`` field of ``config.json`` (as LeRobot's policy configs name their kind). Folders saved before the
#: field existed have none and load as this type.
MODEL_TYPE = "vqace"

# An absolute path inside a longer string (POSIX, home-relative or Windows drive): not preceded by a word
# character, '.', ':' or a slash (so "owner/name", "1/2" and URLs are left alone) and followed by a name.
_ABS_PATH = re.compile(r"(?<![\w.:/\\~-])(?:~[/\\]?|[A-Za-z]:[/\\]|[/\\])(?=[\w.~-])[^\s\"'`,;|()<>\[\]{}]*")


def _json_default(obj: Any):
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"extra: value of type {type(obj).__name__} is not JSON serialisable")


def _last_component(path: str) -> str:
    name = (PureWindowsPath(path) if "\\" in path else PurePosixPath(path)).name
    home = Path(os.path.expanduser("~")).name
    return "<local path>" if not name or name == "~" or name == home else name


def _scrub(text: str) -> str:
    if os.path.isabs(text) or text.startswith("~"):
        return _last_component(text)
    return _ABS_PATH.sub(lambda m: _last_component(m.group(0)), text)


def public_record(extra: dict | None) -> dict | None:
    """``extra`` as plain JSON with every absolute local path replaced by its last component.

    ``"/home/alice/data/glove-lerobot"`` becomes ``"glove-lerobot"`` (a home folder itself becomes
    ``"<local path>"``), also inside longer strings such as a recorded command; relative paths, hub repo ids
    (``"owner/name"``) and URLs are kept. This is what the card and ``training.json`` show, locally and on the hub.
    """
    if extra is None:
        return None
    plain = json.loads(json.dumps(extra, default=_json_default))

    def walk(v: Any) -> Any:
        if isinstance(v, str):
            return _scrub(v)
        if isinstance(v, dict):
            return {_scrub(k): walk(x) for k, x in v.items()}
        if isinstance(v, list):
            return [walk(x) for x in v]
        return v

    return walk(plain)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def model_card(model: VQACETokenizer, extra: dict | None = None, repo_id: str | None = None) -> str:
    """The README.md model card: what the model is, data, metrics, how to load and use it.

    ``extra`` should already be :func:`public_record`'s output (:func:`save_pretrained` passes it so).
    """
    cfg = model.config
    extra = extra or {}
    dataset = extra.get("dataset") or extra.get("dataset_repo_id")
    front = ["---", "library_name: vqace", "license: apache-2.0", "pipeline_tag: robotics",
             "tags:", "- robotics", "- vq-ace", "- action-tokenizer", "- dexterous-manipulation",
             "- model_hub_mixin", "- pytorch_model_hub_mixin"]
    if isinstance(dataset, str) and dataset.count("/") == 1 and not os.path.isabs(dataset) \
            and not dataset.startswith("."):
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
    lines += ["```", "", f"Files: `config.json` (`\"type\": \"{MODEL_TYPE}\"`, hyperparameters, joint names, ctrl "
              "ranges, fps), `model.safetensors` (weights, codebook and the dataset min/max used for normalisation)"
              + (", `training.json` (training metadata)." if extra else "."), ""]
    return "\n".join(lines)


def config_dict(model: VQACETokenizer) -> dict[str, Any]:
    """What ``config.json`` holds: ``{"type": "vqace", **config.to_dict()}``."""
    return {"type": MODEL_TYPE, **model.config.to_dict()}


def save_pretrained(model: VQACETokenizer, directory: str | Path, *, extra: dict | None = None,
                    repo_id: str | None = None) -> Path:
    """Write the checkpoint folder; returns its path. Files are written to temporaries and renamed into place.

    Args:
        model: The tokenizer.
        directory: The folder (created if needed).
        extra: Training metadata for ``training.json`` and the card; absolute paths in it are reduced to their last
            component (:func:`public_record`).
        repo_id: Hub repo id the card's usage example names (default ``"path/to/checkpoint"``).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    record = public_record(extra)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    texts = {CONFIG_FILE: json.dumps(config_dict(model), indent=2) + "\n",
             CARD_FILE: model_card(model, record, repo_id)}
    if record is not None:
        texts[TRAINING_FILE] = json.dumps(record, indent=2) + "\n"
    tmp = directory / f".{WEIGHTS_FILE}.tmp"
    save_file(state, str(tmp), metadata={"format": "pt", "vqace_format_version": str(model.config.format_version)})
    os.replace(tmp, directory / WEIGHTS_FILE)
    for name, text in texts.items():
        t = directory / f".{name}.tmp"
        t.write_text(text)
        os.replace(t, directory / name)
    logger.info("saved VQ-ACE tokenizer to %s", directory)
    return directory


def _resolve(path_or_repo_id: str | Path, *, revision: str | None = None, cache_dir: str | Path | None = None,
             force_download: bool = False, token: str | bool | None = None,
             local_files_only: bool = False) -> Path:
    p = Path(path_or_repo_id).expanduser()
    if p.is_dir():
        return p
    s = str(path_or_repo_id)
    if p.exists() or s.startswith((".", "/", "~")) or s.count("/") != 1:
        raise InputError(f"{s}: not a checkpoint folder (and not a hub repo id of the form 'owner/name')")
    import huggingface_hub
    from huggingface_hub.errors import HfHubHTTPError, HFValidationError, LocalEntryNotFoundError

    try:
        return Path(huggingface_hub.snapshot_download(
            repo_id=s, revision=revision, repo_type="model", cache_dir=cache_dir, force_download=force_download,
            token=token, local_files_only=local_files_only, allow_patterns=list(FILES)))
    except LocalEntryNotFoundError as exc:
        why = "local_files_only=True" if local_files_only else \
            f"HF_HUB_OFFLINE={os.environ.get('HF_HUB_OFFLINE', '0')}"
        raise InputError(f"{s}: not in the local hub cache and the hub cannot be reached ({why}): "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    except HFValidationError as exc:
        raise InputError(f"{s}: not a valid hub repo id ({exc})") from None
    except (HfHubHTTPError, OSError) as exc:  # repo not found, gated, network down
        raise InputError(f"{s}: hub download failed: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None


def _device(map_location: str | torch.device) -> torch.device:
    try:
        return torch.device(map_location)
    except (RuntimeError, TypeError) as exc:
        raise InputError(f"map_location: {map_location!r} is not a torch device ({exc})") from None


def from_pretrained(cls, pretrained_model_name_or_path: str | Path, *, revision: str | None = None,
                    cache_dir: str | Path | None = None, force_download: bool = False,
                    token: str | bool | None = None, local_files_only: bool = False,
                    map_location: str | torch.device = "cpu", expected_joint_names=None) -> VQACETokenizer:
    """Load a checkpoint folder or hub repo (see :meth:`VQACETokenizer.from_pretrained`)."""
    device = _device(map_location)
    root = _resolve(pretrained_model_name_or_path, revision=revision, cache_dir=cache_dir,
                    force_download=force_download, token=token, local_files_only=local_files_only)
    cfg_path, w_path = root / CONFIG_FILE, root / WEIGHTS_FILE
    for f in (cfg_path, w_path):
        if not f.is_file():
            raise InputError(f"{f}: missing (a VQ-ACE checkpoint needs {CONFIG_FILE} and {WEIGHTS_FILE})")
    try:
        data = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{cfg_path}: not valid JSON ({exc})") from None
    if isinstance(data, dict) and "type" not in VQACEConfig.__dataclass_fields__:
        kind = data.pop("type", MODEL_TYPE)  # absent in folders saved before the field existed
        if kind != MODEL_TYPE:
            raise InputError(f"{cfg_path}: type {kind!r} is not a VQ-ACE tokenizer (expected {MODEL_TYPE!r})")
    config = VQACEConfig.from_dict(data, where=str(cfg_path))
    if expected_joint_names is not None:
        check_compatible(config, joint_names=list(expected_joint_names), where=str(cfg_path), against="the expected")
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
    if device != torch.device("cpu"):
        try:
            model.to(device)
        except (RuntimeError, AssertionError) as exc:  # e.g. "cuda" on a machine without CUDA
            raise InputError(f"map_location: cannot move the model to {device} ({exc})") from None
    logger.info("loaded VQ-ACE tokenizer from %s", root)
    return model


def push_to_hub(model: VQACETokenizer, repo_id: str, *, commit_message: str = "Upload VQ-ACE tokenizer",
                private: bool | None = None, token: str | None = None, branch: str | None = None,
                create_pr: bool | None = None, allow_patterns: list[str] | str | None = None,
                ignore_patterns: list[str] | str | None = None, delete_patterns: list[str] | str | None = None,
                extra: dict | None = None):
    """Create the model repo (exist_ok), and the branch if one is named, and upload the checkpoint folder.

    As ``ModelHubMixin.push_to_hub``, plus: the branch is created from ``main`` when it does not exist yet (the mixin
    leaves that to the user and fails), and ``extra`` becomes ``training.json``. Returns ``HfApi.upload_folder``'s
    result (a ``CommitInfo``; with ``create_pr=True`` its ``pr_url`` names the pull request).
    """
    from huggingface_hub import HfApi

    api = HfApi(token=token)
    url = api.create_repo(repo_id=repo_id, repo_type="model", private=private, exist_ok=True)
    repo_id = getattr(url, "repo_id", None) or repo_id  # the hub may complete a bare name with the user's
    if branch is not None and branch != "main":
        api.create_branch(repo_id=repo_id, branch=branch, repo_type="model", exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="vqace_push_") as tmp:
        folder = Path(tmp) / "model"
        save_pretrained(model, folder, extra=extra, repo_id=repo_id)
        info = api.upload_folder(repo_id=repo_id, repo_type="model", folder_path=folder,
                                 commit_message=commit_message, revision=branch, create_pr=create_pr,
                                 allow_patterns=allow_patterns, ignore_patterns=ignore_patterns,
                                 delete_patterns=delete_patterns)
    logger.info("pushed VQ-ACE tokenizer to %s%s", repo_id, f" (branch {branch})" if branch else "")
    return info
