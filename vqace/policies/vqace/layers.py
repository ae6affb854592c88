"""The transformer layers of the VQ-ACE tokenizer: one post-norm layer function for training and inference.

:func:`layer_forward` computes what ``nn.TransformerEncoderLayer`` computes, with the layer's own parameters, but
with cheaper dropout (:func:`dropout_mask`, or the fused CPU kernels of :mod:`.fused_dropout`), one copy of q/k/v
(:class:`_SplitHeads`) and, in eval, plain ops that ``torch.export`` / ONNX trace. :func:`build_stack` and
:func:`run_stack` build and run the encoder and decoder stacks of :class:`~.modeling_vqace.VQACETokenizer`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vqace.policies.vqace import fused_dropout
from vqace.policies.vqace.configuration_vqace import VQACEConfig


def dropout_mask(shape: tuple[int, ...], p: float, device: torch.device | None = None) -> Tensor:
    """Dropout keep mask of ``shape``: float32 1 with probability 1 - p, else 0 (unscaled: see :func:`layer_forward`).

    ``torch.bernoulli_`` (inside ``F.dropout``) draws one 32-bit number per element and on this CPU costs as much
    as a layer's matmuls. Here each 64-bit draw gives four 16-bit lanes, thresholded with an int16 ``clamp`` and
    cast to float: vectorised ops only, no bool tensors (float -> bool comparisons, bool -> float casts and
    ``torch.where`` on bool masks are 5-9x slower than a float multiply here). ``p`` is rounded to a multiple of
    2^-16.
    """
    n = math.prod(shape)
    words = torch.empty((n + 3) // 4, dtype=torch.int64, device=device).random_(-(2**63), None)
    t = round(p * 65536) - 32768  # lanes are uniform on [-2^15, 2^15): P(lane < t) = p
    keep = words.view(torch.int16).clamp_(t - 1, t).sub_(t - 1)  # int16 in {0, 1}
    return keep[:n].view(shape).to(torch.float32)


def _keep(x: Tensor, p: float, fused: bool = False) -> Tensor:
    """x * Bernoulli(1 - p) mask, *without* the 1 / (1 - p) rescaling (the caller folds it into a weight)."""
    if p == 0.0:
        return x
    return fused_dropout.dropout(x, p) if fused else x * dropout_mask(tuple(x.shape), p, x.device)


class _SplitHeads(torch.autograd.Function):
    """(B*S, 3d) q|k|v projections (a bare ``mm``) + bias -> q, k, v as (B*H, S, dh), one pass each way.

    ``bias`` is the in-projection bias (3d,), or a per-token bias (S, 3d) (the projected positions of
    :func:`layer_forward`'s ``pos`` on q and k). The plain ops take more: ``addmm`` copies the bias into its output
    first, three reshapes copy q, k and v apart for ``bmm``, and the backward of ``unbind`` + ``permute`` stacks
    and then copies the gradients again.
    """

    @staticmethod
    def forward(ctx, qkv: Tensor, bias: Tensor, b: int, h: int):
        n, d3 = qkv.shape
        s, dh = n // b, d3 // (3 * h)
        out = torch.empty(3, b, h, s, dh, dtype=qkv.dtype, device=qkv.device)
        if bias.dim() == 1:
            bias_v = bias.view(3, 1, h, 1, dh)
        else:  # (S, 3d) -> (3, 1, H, S, dh)
            bias_v = bias.view(s, 3, h, dh).permute(1, 2, 0, 3).unsqueeze(1)
        torch.add(qkv.view(b, s, 3, h, dh).permute(2, 0, 3, 1, 4), bias_v, out=out)
        ctx.dims, ctx.dtype, ctx.device, ctx.per_token = (b, s, h, dh), qkv.dtype, qkv.device, bias.dim() == 2
        return tuple(out.view(3, b * h, s, dh).unbind(0))

    @staticmethod
    def backward(ctx, *grads: Tensor | None):
        b, s, h, dh = ctx.dims
        g = torch.empty(b, s, 3, h, dh, dtype=ctx.dtype, device=ctx.device)
        gp = g.permute(2, 0, 3, 1, 4)  # (3, B, H, S, dh) view of the (B*S, 3d) layout the mm backward wants
        for i, gi in enumerate(grads):
            if gi is None:
                gp[i].zero_()
            else:
                gp[i].copy_(gi.unflatten(0, (b, h)))
        g2 = g.view(b * s, 3 * h * dh)
        g_bias = g.view(b, s * 3 * h * dh).sum(0).view(s, 3 * h * dh) if ctx.per_token else g2.sum(0)
        return g2, g_bias, None, None


def layer_forward(layer: nn.TransformerEncoderLayer, x: Tensor, mask: Tensor | None, p: float,
                  rows: tuple[int, int] | None = None, attn_p: float | None = None,
                  pos: Tensor | None = None) -> Tensor:
    """Forward of a post-norm ReLU ``nn.TransformerEncoderLayer`` (batch_first) with its parameters, dropout ``p``.

    With ``p = layer.dropout.p`` this computes what ``layer(x, src_mask=mask)`` computes in training mode (dropout
    on attention weights, after attention, after the ReLU and after the second linear), with cheaper dropout masks
    (:func:`dropout_mask`) and one copy of q/k/v instead of MultiheadAttention's transposes. On a float32 CPU
    tensor the dropouts run as one-pass fused kernels instead (:mod:`.fused_dropout`: mask drawn inside the pass,
    recomputed in the backward, feed-forward bias + ReLU + dropout in one pass) when they could be built. With
    ``p = 0`` it is the eval-mode layer in plain ops (scaled-dot-product attention), which ``torch.export`` /
    ONNX can trace.

    With ``pos`` the layer is DETR's (the VQ-ACE authors' ``TransformerEncoderLayer.forward_post``): the position
    embeddings are added to the queries and keys, not to the values, i.e. ``self_attn(x + pos, x + pos, x)``.
    Since ``(x + pos) W^T = x W^T + pos W^T``, they enter as a per-token bias ``pos W_qk^T`` (S, 2d) of the q and
    k projections, computed once per layer and call (not per batch row).

    Args:
        layer: The layer whose parameters to use.
        x: (B, S, d) input tokens.
        mask: (S, S) additive float mask or None.
        p: Dropout probability.
        rows: ``(start, stop)``: compute only these output tokens (their queries attend all S keys). The last
            layer of a stack needs only the tokens that are read out (the 5 latent queries of the encoder, the
            output steps of the decoder), which saves most of the encoder's last layer.
        attn_p: Dropout on the attention weights (default ``p``, as in ``nn.TransformerEncoderLayer``). With 0
            the attention runs in the fused scaled-dot-product kernel.
        pos: (S, d) position embeddings added to the queries and keys only, or None.

    Returns:
        (B, S, d) output tokens, or (B, stop - start, d) with ``rows``.
    """
    attn = layer.self_attn
    b, s, d = x.shape
    h = attn.num_heads
    dh = d // h
    w, bias = attn.in_proj_weight, attn.in_proj_bias
    attn_p = p if attn_p is None else attn_p
    # training on a float32 CPU tensor: the one-pass dropout kernels, with every bias folded into a kernel
    fused = (p > 0.0 or attn_p > 0.0) and fused_dropout.usable(x)
    if pos is not None:  # per-token bias (S, 3d): the positions' share of q and k, the plain bias of v
        bias = torch.cat([F.linear(pos, w[: 2 * d], bias[: 2 * d]), bias[2 * d:].expand(s, d)], dim=1)
    if rows is None:
        r = s
        if fused:
            q, k, v = _SplitHeads.apply(F.linear(x, w).view(b * s, 3 * d), bias, b, h)  # (B*H, S, dh)
        else:
            qkv = F.linear(x, w, bias) if pos is None else F.linear(x, w) + bias
            q, k, v = qkv.view(b, s, 3, h, dh).permute(2, 0, 3, 1, 4).unbind(0)  # (B, H, S, dh)
    else:
        x_all, x = x, x[:, rows[0]: rows[1]]
        r = rows[1] - rows[0]
        if pos is None:
            q = F.linear(x, w[:d], bias[:d])
            kv = F.linear(x_all, w[d:], bias[d:])
        else:
            q = F.linear(x, w[:d]) + bias[rows[0]: rows[1], :d]
            kv = F.linear(x_all, w[d:]) + bias[:, d:]
        q = q.view(b, r, h, dh).transpose(1, 2)  # (B, H, R, dh)
        k, v = kv.view(b, s, 2, h, dh).permute(2, 0, 3, 1, 4).unbind(0)
        if mask is not None:
            mask = mask[rows[0]: rows[1]]
    # Inverted dropout's 1/(1-p) is folded into the next weight instead of a pass over the activations:
    # dropout(o) @ W^T = keep(o) @ (W/(1-p))^T, and dropout(o @ W^T + b) = keep(o @ (W/(1-p))^T + b/(1-p)).
    c, ca = 1.0 / (1.0 - p), 1.0 / (1.0 - attn_p)
    if attn_p == 0.0:
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (B, H, R, dh) or (B*H, R, dh), fused kernel
    else:
        if q.dim() == 4:
            q, k, v = q.reshape(b * h, r, dh), k.reshape(b * h, s, dh), v.reshape(b * h, s, dh)  # copies for bmm
        scale = 1.0 / math.sqrt(dh)
        kt = k.transpose(1, 2)
        scores = torch.bmm(q, kt).mul_(scale) if mask is None else torch.baddbmm(mask, q, kt, alpha=scale)
        o = torch.bmm(_keep(torch.softmax(scores, dim=-1), attn_p, fused), v)  # (B*H, R, dh), dropout unscaled
    if p == 0.0 and attn_p == 0.0:
        w_out, b_out, w2, b2 = attn.out_proj.weight, attn.out_proj.bias, layer.linear2.weight, layer.linear2.bias
    else:
        w_out, b_out = attn.out_proj.weight * (ca * c), attn.out_proj.bias * c  # attention + residual dropout
        w2, b2 = layer.linear2.weight * (c * c), layer.linear2.bias * c  # ReLU dropout + residual dropout
    o = o.view(b, h, r, dh).transpose(1, 2).reshape(b, r, d)
    n1, n2 = layer.norm1, layer.norm2
    if fused:  # bare mm's; bias (+ ReLU) + dropout (+ residual) in one pass each
        x = F.layer_norm(fused_dropout.bias_dropout_add(F.linear(o, w_out), b_out, x, p), (d,), n1.weight,
                         n1.bias, n1.eps)
        hid = fused_dropout.bias_relu_dropout(F.linear(x, layer.linear1.weight), layer.linear1.bias, p)
        y = fused_dropout.bias_dropout_add(F.linear(hid, w2), b2, x, p)
        return F.layer_norm(y, (d,), n2.weight, n2.bias, n2.eps)
    # residuals added in place into the fresh linear / dropout output (neither's backward needs its output)
    x = F.layer_norm(_keep(F.linear(o, w_out, b_out), p).add_(x), (d,), n1.weight, n1.bias, n1.eps)
    if p == 0.0 and not torch.is_grad_enabled() and not torch.compiler.is_exporting():
        # inference: Linear + ReLU in one GEMM epilogue (what PyTorch's fused encoder layer uses)
        hid = torch._addmm_activation(layer.linear1.bias, x.reshape(-1, d), layer.linear1.weight.t())
        y = F.linear(hid.view(b, r, -1), w2, b2)
    else:
        y = F.linear(_keep(torch.relu(F.linear(x, layer.linear1.weight, layer.linear1.bias)), p), w2, b2)
    return F.layer_norm(_keep(y, p).add_(x), (d,), n2.weight, n2.bias, n2.eps)


def build_stack(cfg: VQACEConfig) -> nn.TransformerEncoder:
    """The encoder or decoder stack of ``cfg``: ``n_layers`` post-norm ReLU layers (run by :func:`run_stack`)."""
    layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.n_heads, cfg.dim_feedforward, cfg.dropout,
                                       activation="relu", batch_first=True, norm_first=False)
    stack = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
    stack.attention_dropout = cfg.attention_dropout  # None: same as dropout (read by run_stack)
    return stack


def run_stack(stack: nn.TransformerEncoder, x: Tensor, mask: Tensor | None, rows: tuple[int, int],
              pos: Tensor | None = None) -> Tensor:
    """Run a stack on x (B, S, d) through :func:`layer_forward`; returns the tokens ``rows`` (B, R, d) of its last
    layer.

    ``pos`` (S, d), if given, is added to the queries and keys of every layer (see :func:`layer_forward`).

    The layers' own forward is bypassed: in training, layer_forward's dropout is ~3x cheaper; in eval, the fused
    C++ path of nn.TransformerEncoderLayer falls back to bmm + masked softmax whenever a mask is given (7x slower
    at batch 1 here), while layer_forward's scaled-dot-product attention costs the same with or without the time
    mask. It is also plain ops, so torch.export / ONNX trace it.
    """
    p = stack.layers[0].dropout.p if stack.training else 0.0
    attn_p = getattr(stack, "attention_dropout", None) if stack.training else 0.0
    last = len(stack.layers) - 1
    # Computing only the read-out rows in the last layer saves their share of its FLOPs (the encoder reads 5
    # of 56 tokens); for a small batch reading most of the sequence, one full layer and a slice is fewer ops.
    r, s = rows[1] - rows[0], x.shape[1]
    few = 2 * r <= s or (r < s and x.shape[0] >= 16)
    for i, layer in enumerate(stack.layers):
        x = layer_forward(layer, x, mask, p, rows if few and i == last else None, attn_p, pos)
    return x if few else x[:, rows[0]: rows[1]]
