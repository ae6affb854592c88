"""The fused CPU dropout kernels (vqace/policies/vqace/fused_dropout.py) and their pure-torch fallback."""

from __future__ import annotations

import logging

import pytest
import torch
from torch import nn

from vqace.policies.vqace import fused_dropout as fd
from vqace.policies.vqace.layers import layer_forward


@pytest.fixture
def kernels():
    if not fd.available():
        pytest.skip(f"fused dropout kernels could not be built here: {fd._state.get('error')}")
    return fd


@pytest.mark.parametrize("p", [0.1, 0.5])
def test_mask_rate_values_and_seeds(kernels, p):
    m = kernels.keep_mask((1_000_003,), p, seed=123)
    assert m.dtype == torch.float32 and m.unique().tolist() == [0.0, 1.0]
    assert abs(1 - float(m.mean()) - p) < 0.002  # 1e6 draws: the rate's std is < 0.0005
    assert torch.equal(m, kernels.keep_mask((1_000_003,), p, seed=123))  # a seed fixes the mask
    other = kernels.keep_mask((1_000_003,), p, seed=124)
    agree = float((m == other).float().mean())
    assert abs(agree - (p * p + (1 - p) ** 2)) < 0.003  # another seed: independent, not a shifted copy
    # neighbours are not correlated (a weak hash of consecutive counters would show here)
    a, b = m[:-1] - m.mean(), m[1:] - m.mean()
    assert abs(float((a * b).mean() / (a * a).mean())) < 0.01


def test_masks_and_bias_gradients_do_not_depend_on_the_thread_count(kernels):
    torch.manual_seed(0)
    g, out = torch.randn(3000, 96), torch.relu(torch.randn(3000, 96))
    threads = torch.get_num_threads()
    results = []
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            results.append([kernels.keep_mask((257, 33, 64), 0.3, seed=99),
                            *kernels._ops().relu_grad_colsum(g, out), *kernels._ops().keep_mul_colsum(g, 7, 2**30)])
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(a, b) for a, b in zip(*results))
    assert torch.allclose(results[0][2], (g * (out > 0)).sum(0), atol=1e-4)  # the column sums are the sums


def test_fused_ops_match_their_definitions(kernels):
    torch.manual_seed(0)
    p, seed = 0.2, 2**63 - 25
    x = torch.randn(4, 7, 24, requires_grad=True)
    y0 = torch.randn(4, 7, 24, requires_grad=True)
    b = torch.randn(24, requires_grad=True)
    mask = kernels.keep_mask((4, 7, 24), p, seed)
    cases = [
        (lambda: kernels.dropout(y0 * 1.0, p, seed), lambda: y0 * mask),
        (lambda: kernels.bias_dropout_add(y0 * 1.0, b, x, p, seed), lambda: (y0 + b) * mask + x),
        (lambda: kernels.bias_relu_dropout(y0 * 1.0, b, p, seed), lambda: torch.relu(y0 + b) * mask),
        # a non-contiguous residual (the last layer's row slice)
        (lambda: kernels.bias_dropout_add(y0[:, 1:5] * 1.0, b, x[:, 2:6], p, seed),
         lambda: (y0[:, 1:5] + b) * kernels.keep_mask((4, 4, 24), p, seed) + x[:, 2:6]),
    ]
    for fused, ref in cases:
        out, want = fused(), ref()
        assert torch.allclose(out, want, atol=1e-6)
        w = torch.randn_like(out)
        g1 = torch.autograd.grad((out * w).sum(), [x, y0, b], allow_unused=True)
        g2 = torch.autograd.grad((want * w).sum(), [x, y0, b], allow_unused=True)
        for a, c in zip(g1, g2):
            assert (a is None and c is None) or torch.allclose(a, c, atol=1e-5)


def test_manual_seed_reproduces_a_training_forward(kernels):
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(16, 2, 32, 0.3, batch_first=True).train()
    x = torch.randn(8, 10, 16)
    torch.manual_seed(5)
    a = layer_forward(layer, x, None, 0.3)
    torch.manual_seed(5)
    b = layer_forward(layer, x, None, 0.3)
    c = layer_forward(layer, x, None, 0.3)
    assert torch.equal(a, b) and not torch.equal(b, c)


def test_a_failed_build_falls_back_to_pure_torch(monkeypatch, caplog):
    monkeypatch.setattr(fd, "_state", {})

    def broken():
        raise RuntimeError("Error building extension\n/bin/sh: 1: c++: not found\nninja: build stopped")

    monkeypatch.setattr(fd, "_build", broken)
    with caplog.at_level(logging.WARNING, logger=fd.__name__):
        assert not fd.available() and not fd.usable(torch.zeros(1))
    assert "c++: not found" in fd._state["error"] and "pure-torch dropout" in caplog.text
    assert not fd.available()  # decided once, no second build attempt
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(16, 2, 32, 0.3, batch_first=True).train()
    out = layer_forward(layer, torch.randn(4, 6, 16, requires_grad=True), None, 0.3)
    out.sum().backward()
    assert torch.isfinite(layer.linear1.weight.grad).all()


def test_the_environment_variable_turns_the_kernels_off(monkeypatch):
    monkeypatch.setattr(fd, "_state", {})
    monkeypatch.setattr(fd, "_build", lambda: pytest.fail("must not build"))
    monkeypatch.setenv("VQACE_FUSED_DROPOUT", "0")
    assert not fd.available() and fd._state["error"] == "disabled by VQACE_FUSED_DROPOUT"


def test_dropout_probability_is_checked():
    with pytest.raises(ValueError, match="dropout probability"):
        fd._threshold(1.0)
    assert fd._threshold(0.1) == round(0.1 * 2**32)
