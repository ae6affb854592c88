"""The reference tokenizers shipped inside the package: the action prior of the MPC and RL recipes.

Three small-preset models trained by one recorded command (``python recipes/train_reference.py``, see
docs/tokenizer.md "Reference tokenizers") on the same data and the same episode split: every real hand-tracking
recording at hand (12 Leap Motion BVH clips and 13 Leap Motion JSON recordings, minus the named held-out files) plus
synthetic stand-in motion. Each folder is a normal checkpoint (``config.json``, ``model.safetensors``, model card),
so ``VQACETokenizer.from_pretrained(REFERENCE)`` loads it like any other; the card lists the held-out files, the
ratio to "hold q_t" on them and the content hash that later results record.

Attributes:
    REFERENCE: the conditional VQ-ACE tokenizer (the default of the planners and the chunked-RL transform).
    REFERENCE_UNCONDITIONAL: the same without q_t (the MPC ablation).
    REFERENCE_VAE: the continuous VAE bottleneck (the MPC ablation explored as splines).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

REFERENCE_ROOT = Path(__file__).resolve().parent / "reference"
NAMES = {
    "REFERENCE": "vqace-small",
    "REFERENCE_UNCONDITIONAL": "vqace-small-unconditional",
    "REFERENCE_VAE": "vqace-small-vae",
}
REFERENCE = str(REFERENCE_ROOT / NAMES["REFERENCE"])
REFERENCE_UNCONDITIONAL = str(REFERENCE_ROOT / NAMES["REFERENCE_UNCONDITIONAL"])
REFERENCE_VAE = str(REFERENCE_ROOT / NAMES["REFERENCE_VAE"])

WEIGHTS_FILE = "model.safetensors"

#: The real recordings the references train on (folders of ``shared/data/glove``, see docs/data.md for their public
#: sources) and the files held out from training, drawn once per folder with
#: ``numpy.random.default_rng(0).choice(sorted(names), 3, replace=False)`` before any model was trained.
REAL_FOLDERS = ("leapmotion_jaanga", "leapmotion_leapjs")
HELD_OUT = {
    "leapmotion_jaanga": ("handiness.bvh", "hello-world.bvh", "indexical.bvh"),
    "leapmotion_leapjs": ("grab.json.lz", "gun.json.lz", "pinch.json.lz"),
}


def content_hash(path_or_dir: str | Path) -> str:
    """SHA-256 (hex) of a checkpoint's ``model.safetensors``: what results record to name the model they used.

    Args:
        path_or_dir: a checkpoint folder or the weights file itself.
    """
    p = Path(path_or_dir)
    if p.is_dir():
        p = p / WEIGHTS_FILE
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def split_by_sources(dataset_root: str | Path, val_sources) -> dict[str, list[int]]:
    """Episode split of a vqace dataset by the file each episode was converted from.

    Args:
        dataset_root: a dataset written by ``vqace-convert-glove`` (its ``meta/vqace.json`` names each source).
        val_sources: file names (``grab.json.lz``) whose episodes are the validation set; all others train.

    Returns:
        ``{"train": [...], "val": [...]}`` episode indices.

    Raises:
        InputError: not a vqace dataset, or a named file is not among its episodes.
    """
    from vqace.data.lerobot_writer import read_compat_record
    from vqace.errors import InputError

    record = read_compat_record(dataset_root)
    wanted = set(val_sources)
    train, val, seen = [], [], set()
    for i, ep in enumerate(record.get("episodes", [])):
        name = Path(str(ep.get("source", ""))).name
        if name in wanted:
            val.append(i)
            seen.add(name)
        else:
            train.append(i)
    missing = sorted(wanted - seen)
    if missing:
        raise InputError(f"{dataset_root}: no episode was converted from {missing}")
    return {"train": train, "val": val}
