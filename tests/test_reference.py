"""The reference tokenizers shipped in the package: loadable, described by their cards, and as good as the cards say."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from vqace.hand import joints as J
from vqace.policies.vqace import REFERENCE, REFERENCE_UNCONDITIONAL, REFERENCE_VAE, VQACETokenizer
from vqace.policies.vqace.reference import HELD_OUT, NAMES, REFERENCE_ROOT, content_hash

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "glove"
ALL = {"REFERENCE": REFERENCE, "REFERENCE_UNCONDITIONAL": REFERENCE_UNCONDITIONAL, "REFERENCE_VAE": REFERENCE_VAE}


@pytest.mark.parametrize("name", sorted(ALL))
def test_reference_loads_and_its_card_names_its_weights_data_and_score(name):
    path = Path(ALL[name])
    assert path.parent == REFERENCE_ROOT and path.name == NAMES[name]
    tok = VQACETokenizer.from_pretrained(path)
    assert not tok.training
    tok.check_compatible(J.JOINT_NAMES, fps=50.0)
    record = json.loads((path / "training.json").read_text())
    card = (path / "README.md").read_text()
    digest = content_hash(path)
    assert record["content_hash"] == f"sha256:{digest}" and digest in card  # the card names the weights beside it
    assert record["data"]["held_out"] == {k: list(v) for k, v in HELD_OUT.items()}
    for names in HELD_OUT.values():
        for n in names:
            assert n in card
    m = record["metrics"]
    assert not {"held_out_val_l1", "held_out_ratio_to_hold"} & set(record)  # the figures live once, under metrics
    ratio = m["held_out_ratio_to_hold"]
    assert ratio == pytest.approx(m["held_out_val_l1"] / m["held_out_hold_l1"])
    assert f"{ratio:.3f}" in card
    # published files carry no local paths or user names
    for f in path.iterdir():
        text = f.read_bytes().decode("utf-8", errors="ignore")
        assert str(REPO) not in text and os.path.expanduser("~") + "/" not in text, f
    # the variants are what their names say
    c = tok.config
    assert c.encoder_causal
    if name == "REFERENCE":
        assert c.conditional and c.quantizer == "ema_vq" and c.is_discrete
    elif name == "REFERENCE_UNCONDITIONAL":
        assert not c.conditional and c.quantizer == "ema_vq"
    else:
        assert c.quantizer == "vae" and not c.is_discrete


def test_reference_decodes_short_and_full_chunks():
    tok = VQACETokenizer.from_pretrained(REFERENCE).eval()
    q = torch.tensor(J.CTRL_LOW + 0.3 * (J.CTRL_HIGH - J.CTRL_LOW), dtype=torch.float32).expand(4, -1)
    tokens = torch.arange(4)[:, None].expand(4, tok.config.num_tokens)
    full = tok.decode(q, tokens)
    short = tok.decode_short(q, tokens[:, 0])
    assert full.shape == (4, tok.config.chunk_size, J.NUM_JOINTS)
    assert short.shape == (4, tok.config.short_chunk_steps, J.NUM_JOINTS)
    assert torch.isfinite(full).all()
    assert (full[:, 0] - full[:, 0].mean(0)).abs().max() > 1e-4  # different tokens, different motion


@pytest.mark.slow
def test_reference_score_on_the_held_out_files_is_the_cards(tmp_path):
    """Convert the held-out real files again and score REFERENCE on them: the card's ratio to hold q_t comes back."""
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} absent: the real recordings live in ../shared (docs/data.md names their sources)")
    from vqace.data.convert import convert
    from vqace.policies.vqace.data import ChunkWindows, load_frames
    from vqace.policies.vqace.training import evaluate_tokenizer

    files = [SHARED / folder / n for folder, names in HELD_OUT.items() for n in names]
    convert(files, tmp_path / "held_out")
    table = load_frames(tmp_path / "held_out")
    tok = VQACETokenizer.from_pretrained(REFERENCE)
    m = evaluate_tokenizer(tok, ChunkWindows(table, table.episodes, tok.config.chunk_size))
    record = json.loads((Path(REFERENCE) / "training.json").read_text())
    assert m["hold_l1"] == pytest.approx(record["metrics"]["held_out_hold_l1"], rel=1e-4)
    assert m["val_l1"] / m["hold_l1"] == pytest.approx(record["metrics"]["held_out_ratio_to_hold"], rel=1e-3)


def test_docs_reference_snippet_runs(capsys):
    import re

    text = (REPO / "docs" / "tokenizer.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "REFERENCE" in b)
    ns: dict = {}
    exec(compile(block, "docs/tokenizer.md#reference-tokenizers", "exec"), ns)
    assert not ns["tok"].training and content_hash(REFERENCE) in capsys.readouterr().out
