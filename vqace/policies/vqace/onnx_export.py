"""ONNX export of the VQ-ACE decoder, as the authors ship it: indices (B, 5) + q_t (B, 11) -> actions (B, 50, 11).

Also the one-token short variant of the RL section: index (B,) + q_t (B, 11) -> (B, short_chunk_steps, 11), the
other four tokens padded with code 0. Both have a dynamic batch dimension, are traced with ``torch.onnx.export(...,
dynamo=True)`` and can be checked against PyTorch with onnxruntime (:func:`check_onnx_decoder`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from vqace.errors import MissingDependencyError
from vqace.policies.vqace.modeling_vqace import VQACETokenizer

logger = logging.getLogger(__name__)


class DecoderGraph(nn.Module):
    """The traced function: ``forward(indices (B, m) int64[, q (B, A)]) -> (B, num_steps, A)`` in radians.

    Args:
        tokenizer: A discrete tokenizer (not the VAE).
        short: Take one index (B,) and pad the other tokens with code 0.
        num_steps: Steps returned from the chunk start (default: the whole chunk, ``config.short_chunk_steps``
            for ``short``).
    """

    def __init__(self, tokenizer: VQACETokenizer, short: bool = False, num_steps: int | None = None) -> None:
        super().__init__()
        if not tokenizer.config.is_discrete:
            raise ValueError("tokenizer: the VAE variant has no token indices to export a decoder for")
        self.tokenizer, self.short = tokenizer, short
        self.num_steps = num_steps or (tokenizer.config.short_chunk_steps if short else tokenizer.config.chunk_size)
        tokenizer._window(0, self.num_steps)

    def forward(self, indices: Tensor, q: Tensor | None = None) -> Tensor:
        tok = self.tokenizer
        if self.short:
            pad = torch.zeros(indices.shape[0], tok.config.num_tokens - 1, dtype=indices.dtype, device=indices.device)
            indices = torch.cat([indices.unsqueeze(1), pad], dim=1)
        z = tok.quantizer.lookup(indices)
        qn = tok.normalize(q) if tok.config.conditional else None
        return tok.unnormalize(tok._decode_norm(qn, z, 0, self.num_steps))


def example_inputs(tokenizer: VQACETokenizer, batch: int = 2, short: bool = False) -> tuple[Tensor, ...]:
    """Inputs of the exported graph: (indices (B, m) or index (B,) int64[, q (B, A) float32])."""
    cfg = tokenizer.config
    shape = (batch,) if short else (batch, cfg.num_tokens)
    indices = torch.randint(0, cfg.codebook_size, shape, dtype=torch.long)
    if not cfg.conditional:
        return (indices,)
    lo, hi = tokenizer.stat_min, tokenizer.stat_max
    return indices, lo + (hi - lo) * torch.rand(batch, cfg.action_dim)


def input_names(tokenizer: VQACETokenizer, short: bool = False) -> list[str]:
    """ONNX input names, in order."""
    first = "index" if short else "indices"
    return [first, "q"] if tokenizer.config.conditional else [first]


def export_decoder(tokenizer: VQACETokenizer, path: str | Path, *, short: bool = False,
                   num_steps: int | None = None) -> Path:
    """Export the decoder to an ONNX file with a dynamic batch dimension.

    Args:
        tokenizer: The tokenizer to export (its weights, codebook and normalisation are baked in).
        path: Output ``.onnx`` file.
        short: Export the one-token short variant.
        num_steps: Steps of the chunk the graph returns (default ``chunk_size``, or ``short_chunk_steps`` for
            ``short``).

    Returns:
        The path written. Graph inputs: ``indices`` (B, m) int64 (``index`` (B,) for ``short``) and ``q`` (B, A)
        float32 (absent for an unconditional tokenizer); output ``actions`` (B, num_steps, A) float32.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    graph = DecoderGraph(tokenizer, short, num_steps).eval()
    was_training = tokenizer.training
    tokenizer.eval()
    names = input_names(tokenizer, short)
    batch = torch.export.Dim("batch", min=1, max=1 << 16)
    dynamic = tuple({0: batch} for _ in names)
    try:
        # the exporter prints its progress to stdout; a library keeps that in the debug log
        with torch.no_grad(), contextlib.redirect_stdout(io.StringIO()) as chatter, warnings.catch_warnings():
            # every input shares the one "batch" dim; the exporter warns that it keeps a single name for it
            warnings.filterwarnings("ignore", message=".*shares the same shape constraints.*")
            onnx_program = torch.onnx.export(graph, example_inputs(tokenizer, 3, short), dynamo=True,
                                             dynamic_shapes=dynamic, input_names=names,
                                             output_names=["actions"], verbose=False)
        logger.debug("torch.onnx.export: %s", chatter.getvalue())
        onnx_program.save(str(path))
    finally:
        tokenizer.train(was_training)
    logger.info("exported %s decoder to %s", "short" if short else "full", path)
    return path


def check_onnx_decoder(tokenizer: VQACETokenizer, path: str | Path, *, short: bool = False,
                       num_steps: int | None = None, batch_sizes: tuple[int, ...] = (1, 5)) -> float:
    """Run the ONNX file with onnxruntime against the PyTorch decoder; returns the max abs difference (radians)."""
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise MissingDependencyError("onnxruntime is needed to check an ONNX export: pip install onnxruntime") \
            from exc
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = input_names(tokenizer, short)
    graph = DecoderGraph(tokenizer, short, num_steps).eval()
    worst = 0.0
    tokenizer.eval()
    for b in batch_sizes:
        inputs = example_inputs(tokenizer, b, short)
        with torch.no_grad():
            ref = graph(*inputs).numpy()
        (out,) = sess.run(["actions"], {n: x.numpy() for n, x in zip(names, inputs)})
        worst = max(worst, float(abs(out - ref).max()))
    return worst
