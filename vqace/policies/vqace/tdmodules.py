"""TensorDict modules around :class:`VQACETokenizer`, for TorchRL transforms, policies and collectors.

The tokenizer stays a tensor-in/tensor-out ``nn.Module``; these wrappers add the key names (from
:mod:`vqace.keys`) and accept any leading batch shape, so the same module works on a ``(B,)`` batch and on a
collector's ``(n_envs, T)`` rollout. Decoding runs without gradients (the decoder is a fixed prior for MPC and RL).

A prior stays a prior inside a policy. By default (``trainable=False``) each module

- freezes the tokenizer's parameters, **in place** (``requires_grad_(False)``, as one freezes a pretrained
  backbone), so an actor's ``parameters()`` that an optimiser or ``clip_grad_norm_`` sees hold none of them; every
  module built from the same tokenizer shares it, and a tokenizer that is in training mode when wrapped (a sign it
  is being trained elsewhere) gets a warning: wrap ``copy.deepcopy(tok)`` instead to keep training the original;
- runs the tokenizer in eval mode (no dropout): ``actor.train()`` / ``actor.eval()`` do not reach it, and a
  tokenizer someone else put in training mode is switched to eval for the call and back after it, so its own mode
  is never changed for good.

``trainable=True`` leaves the tokenizer as it is: it follows the module's ``train()``/``eval()`` and its parameters
keep ``requires_grad``, as before this option existed. (Encode and decode still run under ``torch.no_grad``;
fine-tuning goes through the tokenizer's training ``forward``.)

Example::

    from tensordict.nn import TensorDictSequential
    seq = TensorDictSequential(encode_module(tok), decode_module(tok))
    td = seq(TensorDict({keys.Q: q, keys.ACTION_CHUNK: chunk}, batch_size=[B]))
    td[keys.TOKENS], td[keys.DECODED]  # (B, 5) int64, (B, 50, 11)
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import Tensor, nn

from vqace import keys
from vqace.errors import ShapeError
from vqace.policies.vqace.modeling_vqace import VQACETokenizer

NestedKey = str | tuple[str, ...]

logger = logging.getLogger(__name__)

#: Steps of the one-token short chunk when the config predates ``VQACEConfig.short_chunk_steps``.
_SHORT_CHUNK_STEPS = 10


def _flatten(x: Tensor, n_trailing: int, name: str) -> tuple[Tensor, torch.Size]:
    if x.dim() < n_trailing + 1:
        raise ShapeError(f"{name}: expected at least {n_trailing + 1} dims (batch..., ...), got {tuple(x.shape)}")
    lead = x.shape[: x.dim() - n_trailing]
    return x.reshape(-1, *x.shape[x.dim() - n_trailing:]), lead


@contextmanager
def _eval_mode(module: nn.Module) -> Iterator[None]:
    """Run ``module`` in eval mode, then restore every submodule's own mode."""
    modes = [(m, m.training) for m in module.modules()]
    module.eval()
    try:
        yield
    finally:
        for m, mode in modes:
            m.training = mode


class TokenizerNet(nn.Module):
    """Base of the wrappers: holds the tokenizer as a frozen, eval-mode prior unless ``trainable``.

    Args:
        tokenizer: The tokenizer (a submodule, so ``.to(device)`` and ``state_dict()`` of a policy include it).
        trainable: False (default): freeze its parameters in place and always run it in eval mode (see the module
            docstring). True: leave it as it is; it follows this module's ``train()``/``eval()``.
    """

    def __init__(self, tokenizer: VQACETokenizer, trainable: bool = False) -> None:
        super().__init__()
        self.tokenizer, self.trainable = tokenizer, bool(trainable)
        if not self.trainable:
            thawed = sum(p.numel() for p in tokenizer.parameters() if p.requires_grad)
            if thawed and tokenizer.training:
                logger.warning("freezing a tokenizer that is in training mode: its %d parameters now have "
                               "requires_grad=False; pass trainable=True, or wrap copy.deepcopy(tokenizer), to keep "
                               "training it", thawed)
            elif thawed:
                logger.debug("froze the tokenizer's %d parameters in place (requires_grad=False)", thawed)
            tokenizer.requires_grad_(False)

    def train(self, mode: bool = True) -> TokenizerNet:
        """Set this module's mode; a frozen tokenizer keeps its own (it runs in eval mode regardless)."""
        if self.trainable:
            return super().train(mode)
        self.training = mode
        for child in self.children():
            if child is not self.tokenizer:
                child.train(mode)
        return self

    @contextmanager
    def _mode(self) -> Iterator[None]:
        if self.trainable or not self.tokenizer.training:
            yield
        else:
            with _eval_mode(self.tokenizer):
                yield


class EncodeNet(TokenizerNet):
    """(q (*B, A), actions (*B, n, A)) -> tokens (*B, m) int64 (VAE: latents (*B, m, D)).

    Args:
        tokenizer: The tokenizer.
        trainable: See :class:`TokenizerNet` (default False: a frozen, eval-mode prior).
    """

    def forward(self, *args: Tensor) -> Tensor:
        q, actions = args if self.tokenizer.config.conditional else (None, args[0])
        a, lead = _flatten(actions, 2, "actions")
        qf = None if q is None else q.reshape(-1, q.shape[-1])
        with self._mode():
            out = self.tokenizer.encode(qf, a)
        return out.reshape(*lead, *out.shape[1:])


class DecodeNet(TokenizerNet):
    """(q (*B, A), tokens (*B, m)) -> chunk window (*B, num_steps, A) in radians.

    Args:
        tokenizer: The tokenizer.
        start_step, num_steps: The window of the chunk to return (default: all of it).
        unique: Evaluate each distinct (q, tokens) row once (:meth:`VQACETokenizer.decode_unique`).
        trainable: See :class:`TokenizerNet` (default False: a frozen, eval-mode prior).
    """

    def __init__(self, tokenizer: VQACETokenizer, start_step: int = 0, num_steps: int | None = None,
                 unique: bool = False, trainable: bool = False) -> None:
        tokenizer._window(start_step, num_steps)  # fail at construction, not in the middle of a rollout
        super().__init__(tokenizer, trainable)
        self.start_step, self.num_steps, self.unique = start_step, num_steps, unique

    def forward(self, *args: Tensor) -> Tensor:
        q, tokens = args if self.tokenizer.config.conditional else (None, args[0])
        trailing = 1 if not tokens.dtype.is_floating_point else 2
        t, lead = _flatten(tokens, trailing, keys.TOKENS)
        qf = None if q is None else q.reshape(-1, q.shape[-1])
        dec = self.tokenizer.decode_unique if self.unique and trailing == 1 else self.tokenizer.decode
        with self._mode():
            out = dec(qf, t, self.start_step, self.num_steps)
        return out.reshape(*lead, *out.shape[1:])


class DecodeShortNet(TokenizerNet):
    """(q (*B, A), token (*B,)) -> the one-token short chunk (*B, num_steps, A) (:meth:`decode_short`).

    Args:
        tokenizer: The tokenizer.
        num_steps: Steps of the short chunk (default ``tokenizer.config.short_chunk_steps``).
        trainable: See :class:`TokenizerNet` (default False: a frozen, eval-mode prior).
    """

    def __init__(self, tokenizer: VQACETokenizer, num_steps: int | None = None, trainable: bool = False) -> None:
        if num_steps is None:
            num_steps = int(getattr(tokenizer.config, "short_chunk_steps", _SHORT_CHUNK_STEPS))
        tokenizer._window(0, num_steps)
        super().__init__(tokenizer, trainable)
        self.num_steps = num_steps

    def forward(self, *args: Tensor) -> Tensor:
        q, token = args if self.tokenizer.config.conditional else (None, args[0])
        lead = token.shape
        qf = None if q is None else q.reshape(-1, q.shape[-1])
        with self._mode():
            out = self.tokenizer.decode_short(qf, token.reshape(-1), self.num_steps)
        return out.reshape(*lead, *out.shape[1:])


def _in(tokenizer: VQACETokenizer, q_key: NestedKey, other: NestedKey) -> list[NestedKey]:
    return [q_key, other] if tokenizer.config.conditional else [other]


def encode_module(tokenizer: VQACETokenizer, *, q_key: NestedKey = keys.Q,
                  actions_key: NestedKey = keys.ACTION_CHUNK, out_key: NestedKey = keys.TOKENS,
                  trainable: bool = False) -> TensorDictModule:
    """``TensorDictModule``: reads ``q_key`` (*B, A) and ``actions_key`` (*B, n, A), writes ``out_key`` (*B, m).

    ``trainable=False`` (default) freezes the tokenizer in place and runs it in eval mode (module docstring).
    """
    net = EncodeNet(tokenizer, trainable)
    return TensorDictModule(net, in_keys=_in(tokenizer, q_key, actions_key), out_keys=[out_key])


def decode_module(tokenizer: VQACETokenizer, *, start_step: int = 0, num_steps: int | None = None,
                  unique: bool = False, q_key: NestedKey = keys.Q, tokens_key: NestedKey = keys.TOKENS,
                  out_key: NestedKey = keys.DECODED, trainable: bool = False) -> TensorDictModule:
    """``TensorDictModule``: reads ``q_key`` (*B, A) and ``tokens_key`` (*B, m), writes ``out_key`` (*B, T, A).

    ``trainable=False`` (default) freezes the tokenizer in place and runs it in eval mode (module docstring).
    """
    net = DecodeNet(tokenizer, start_step, num_steps, unique, trainable)
    return TensorDictModule(net, in_keys=_in(tokenizer, q_key, tokens_key), out_keys=[out_key])


def decode_short_module(tokenizer: VQACETokenizer, *, num_steps: int | None = None, q_key: NestedKey = keys.Q,
                        token_key: NestedKey = keys.TOKEN, out_key: NestedKey = keys.DECODED,
                        trainable: bool = False) -> TensorDictModule:
    """``TensorDictModule``: reads ``q_key`` (*B, A) and one code ``token_key`` (*B,), writes ``out_key``
    (*B, num_steps, A); ``num_steps`` defaults to ``tokenizer.config.short_chunk_steps``.

    ``trainable=False`` (default) freezes the tokenizer in place and runs it in eval mode (module docstring).
    """
    net = DecodeShortNet(tokenizer, num_steps, trainable)
    return TensorDictModule(net, in_keys=_in(tokenizer, q_key, token_key), out_keys=[out_key])


def autoencoder_module(tokenizer: VQACETokenizer, *, trainable: bool = False,
                       **decode_kwargs) -> TensorDictSequential:
    """Encode then decode: (q, chunk) -> tokens -> reconstructed chunk, as one ``TensorDictSequential``."""
    return TensorDictSequential(encode_module(tokenizer, trainable=trainable),
                                decode_module(tokenizer, trainable=trainable, **decode_kwargs))


__all__: Sequence[str] = ["TokenizerNet", "EncodeNet", "DecodeNet", "DecodeShortNet", "encode_module", "decode_module",
                          "decode_short_module", "autoencoder_module"]
