"""VQ-ACE tokenizer model: config validation, causality, decode variants, EMA VQ, dead codes, learning."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from vqace import keys
from vqace.errors import InputError, ShapeError
from vqace.hand import joints
from vqace.policies.vqace import VQACEConfig, VQACETokenizer
from vqace.policies.vqace.layers import dropout_mask, layer_forward
from vqace.policies.vqace.modeling_vqace import time_mask
from vqace.policies.vqace.quantizers import EMAVectorQuantizer, PerTokenVQ

A = joints.NUM_JOINTS


def synthetic(n: int, cfg: VQACEConfig, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Chunks that need the tokens: q_t anywhere in range, then one of 4 motion primitives (direction, speed)."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(cfg.ctrlrange, dtype=torch.float32).T
    q = lo + (hi - lo) * (0.25 + 0.5 * torch.rand(n, A, generator=g))
    dirs = 2 * torch.rand(4, A, generator=torch.Generator().manual_seed(1234)) - 1  # the same 4 primitives always
    kind = torch.randint(0, 4, (n,), generator=g)
    t = torch.arange(1, cfg.chunk_size + 1, dtype=torch.float32) / cfg.chunk_size  # (n_steps,)
    amp = 0.4 + 0.1 * torch.rand(n, 1, 1, generator=g)
    shape = torch.sin(math.pi * t)[None, :, None]  # out and back
    a = q[:, None] + amp * shape * dirs[kind][:, None, :] * (hi - lo) / 2
    return q, a


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(**kw) -> VQACETokenizer:
    torch.manual_seed(0)
    return VQACETokenizer(VQACEConfig.small(**kw))


# ---------------------------------------------------------------- config
def test_config_paper_defaults_and_roundtrip():
    c = VQACEConfig()
    assert (c.chunk_size, c.action_dim, c.num_tokens, c.latent_dim, c.codebook_size) == (50, 11, 5, 16, 4)
    assert (c.n_layers, c.n_heads, c.d_model, c.dim_feedforward, c.dropout) == (3, 4, 128, 512, 0.1)
    assert (c.commitment_weight, c.ema_decay, c.dead_code_steps) == (0.1, 0.99, 256)
    assert c.conditional and not c.encoder_causal and c.decoder_causal and c.quantizer == "ema_vq"
    assert c.joint_names == list(joints.JOINT_NAMES) and c.fps == 50.0 and c.bits_per_chunk == 10
    assert VQACEConfig.from_dict(c.to_dict()) == c
    assert VQACEConfig.vae().latent_dim == 6 and VQACEConfig.vae().quantizer == "vae"


@pytest.mark.parametrize("field,value", [
    ("chunk_size", 0), ("n_heads", 3), ("dropout", 1.5), ("ema_decay", 1.0), ("quantizer", "kmeans"),
    ("joint_names", ["a", "b"]), ("ctrlrange", [[1.0, 0.0]] * 11), ("fsq_levels", [3, 3]), ("conditional", "yes"),
    ("format_version", 99), ("codebook_size", 1), ("attention_dropout", 1.0), ("codebook_per_token", "yes"),
    ("short_chunk_steps", 0), ("short_chunk_steps", 51), ("position_scheme", "rope"), ("residual_scale", 0.0),
])
def test_config_validation_names_the_field(field, value):
    kw = {field: value}
    if field == "fsq_levels":
        kw["quantizer"] = "fsq"
    with pytest.raises(InputError, match=rf"VQACEConfig\.{field}"):
        VQACEConfig(**kw)


def test_codebook_per_token_needs_ema_vq():
    with pytest.raises(InputError, match=r"VQACEConfig\.codebook_per_token: applies to quantizer 'ema_vq' only"):
        VQACEConfig(quantizer="fsq", codebook_per_token=True)


def test_residual_decoding_needs_q_t():
    with pytest.raises(InputError, match=r"VQACEConfig\.decode_residual: needs conditional=True"):
        VQACEConfig(decode_residual=True, conditional=False)


def test_config_without_position_scheme_is_an_old_checkpoint(tmp_path):
    """A config.json written before position_scheme existed loads as the input scheme its weights were trained
    with, and decodes as before; a training dict (no format_version) takes the default."""
    import json

    old = {k: v for k, v in VQACEConfig.small(position_scheme="input").to_dict().items()
           if k not in ("position_scheme", "short_chunk_steps")}
    assert VQACEConfig.from_dict(old).position_scheme == "input"
    assert VQACEConfig.from_dict({"n_layers": 1}).position_scheme == VQACEConfig().position_scheme
    m = tiny(position_scheme="input").eval()
    m.save_pretrained(tmp_path / "old")
    cfg_path = tmp_path / "old" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    for k in ("position_scheme", "short_chunk_steps"):
        cfg.pop(k)
    cfg_path.write_text(json.dumps(cfg))
    loaded = VQACETokenizer.from_pretrained(tmp_path / "old")
    assert loaded.config.position_scheme == "input" and loaded.config.short_chunk_steps == 10
    q, a = synthetic(3, m.config)
    idx = m.encode(q, a)
    assert torch.equal(loaded.encode(q, a), idx) and torch.allclose(loaded.decode(q, idx), m.decode(q, idx))


def test_config_unknown_field():
    with pytest.raises(InputError, match="unknown config field 'n_layer'"):
        VQACEConfig.from_dict({"n_layer": 3}, where="cfg.json")


# ---------------------------------------------------------------- shapes and normalisation
BOTTLENECKS = [{"quantizer": "ema_vq"}, {"quantizer": "fsq"}, {"quantizer": "rvq"}, {"codebook_per_token": True}]


@pytest.mark.parametrize("bottleneck", BOTTLENECKS, ids=["ema_vq", "fsq", "rvq", "per_token"])
def test_encode_decode_shapes(bottleneck):
    m = tiny(**bottleneck).eval()
    q, a = synthetic(6, m.config)
    idx = m.encode(q, a)
    assert idx.shape == (6, 5) and idx.dtype == torch.long
    assert int(idx.min()) >= 0 and int(idx.max()) < 4
    assert m.decode(q, idx).shape == (6, 50, A)
    assert m.decode(q, idx, 5, 7).shape == (6, 7, A)


def test_normalisation_uses_stats():
    lo, hi = torch.zeros(A), torch.linspace(0.5, 1.5, A)
    m = VQACETokenizer(VQACEConfig.small(), stats={"min": lo, "max": hi})
    assert torch.allclose(m.normalize(lo), -torch.ones(A)) and torch.allclose(m.normalize(hi), torch.ones(A))
    assert torch.allclose(m.unnormalize(m.normalize(hi * 0.3)), hi * 0.3)
    assert {"stat_min", "stat_max"} <= set(m.state_dict())
    with pytest.raises(ShapeError, match=r"stats\['min'\]"):
        VQACETokenizer(VQACEConfig.small(), stats={"min": [0.0] * 3, "max": hi})


def test_bad_arguments_name_themselves():
    m = tiny().eval()
    q, a = synthetic(2, m.config)
    with pytest.raises(ShapeError, match="indices"):
        m.decode(q, torch.zeros(2, 4, dtype=torch.long))
    with pytest.raises(ShapeError, match="indices: code indices must be in"):
        m.decode(q, torch.full((2, 5), 4))
    with pytest.raises(ShapeError, match="q:"):
        m.decode(q[:, :5], torch.zeros(2, 5, dtype=torch.long))
    with pytest.raises(ShapeError, match="actions"):
        m.encode(q, a[:, :10])
    with pytest.raises(ShapeError, match="start_step/num_steps"):
        m.decode(q, torch.zeros(2, 5, dtype=torch.long), 45, 10)
    with pytest.raises(ShapeError, match="index"):
        m.decode_short(q, torch.zeros(2, 5, dtype=torch.long))


# ---------------------------------------------------------------- causality
SCHEMES = ["input", "every_layer"]


@pytest.mark.parametrize("scheme", SCHEMES)
def test_decoder_causal_later_queries_never_change_earlier_outputs(scheme):
    m = tiny(position_scheme=scheme).eval()
    q, a = synthetic(3, m.config)
    idx = m.encode(q, a)
    base = m.decode(q, idx)
    j = 20
    with torch.no_grad():
        m.dec_queries[j:] += torch.randn_like(m.dec_queries[j:])
    after = m.decode(q, idx)
    assert torch.equal(after[:, :j], base[:, :j])
    assert (after[:, j:] - base[:, j:]).abs().max() > 1e-3


@pytest.mark.parametrize("scheme", SCHEMES)
def test_noncausal_decoder_is_not_causal(scheme):
    m = tiny(decoder_causal=False, position_scheme=scheme).eval()
    q, a = synthetic(3, m.config)
    idx = m.encode(q, a)
    base = m.decode(q, idx)
    with torch.no_grad():
        m.dec_queries[30:] += torch.randn_like(m.dec_queries[30:])
    assert (m.decode(q, idx)[:, :30] - base[:, :30]).abs().max() > 1e-4


@pytest.mark.parametrize("scheme", SCHEMES)
def test_causal_encoder_latent_times(scheme):
    """Encoder causal: latent k sees steps < 10(k+1) only, and decoder step t only the latents with 10k <= t."""
    m = tiny(encoder_causal=True, position_scheme=scheme).eval()
    q, a = synthetic(3, m.config)
    z0 = m._encode_latents(m.normalize(q), m.normalize(a))
    a2 = a.clone()
    a2[:, 30:] += 0.3  # the segments of tokens 3 and 4
    z1 = m._encode_latents(m.normalize(q), m.normalize(a2))
    assert torch.allclose(z1[:, :3], z0[:, :3], atol=1e-6)  # latents of steps 0-9, 10-19, 20-29
    assert (z1[:, 3:] - z0[:, 3:]).abs().max() > 1e-4
    z = torch.randn(3, 5, m.config.latent_dim)
    out = m.decode_latents(q, z)
    z[:, 3] += 1.0  # latent at time 30
    out2 = m.decode_latents(q, z)
    assert torch.allclose(out2[:, :30], out[:, :30], atol=1e-6)
    assert (out2[:, 30:] - out[:, 30:]).abs().max() > 1e-4
    a3 = a.clone()
    a3[:, 9] += 0.3  # the last step of token 0's segment
    z3 = m._encode_latents(m.normalize(q), m.normalize(a3))
    assert (z3[:, 0] - z0[:, 0]).abs().max() > 1e-4
    idx = torch.randint(0, 4, (3, 5), generator=torch.Generator().manual_seed(0))
    assert torch.allclose(m.decode_short(q, idx[:, 0]), m.decode(q, idx)[:, :10], atol=1e-6)  # token 0 only


def test_time_mask_rule():
    mask = time_mask(torch.tensor([-1.0, 0.0, 0.0, 1.0]))
    blocked = torch.isinf(mask)
    expected = torch.tensor([[0, 1, 1, 1], [0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 0]], dtype=torch.bool)
    assert torch.equal(blocked, expected)


# ---------------------------------------------------------------- decode variants
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("decoder_causal", [True, False])
def test_window_decode_equals_slice(decoder_causal, scheme):
    m = tiny(decoder_causal=decoder_causal, position_scheme=scheme).eval()
    q, a = synthetic(4, m.config)
    idx = m.encode(q, a)
    full = m.decode(q, idx)
    for s, n in [(0, 10), (12, 25), (40, 10), (49, 1)]:
        assert torch.allclose(m.decode(q, idx, s, n), full[:, s:s + n], atol=1e-5)


def test_decode_unique_equals_decode():
    m = tiny().eval()
    q, _ = synthetic(3, m.config)
    q = q.repeat_interleave(6, 0)  # 18 rows, 3 distinct q_t
    idx = torch.randint(0, 4, (18, 5), generator=torch.Generator().manual_seed(1))
    idx[1::2] = idx[0]  # many repeats
    ref = m.decode(q, idx, 3, 20)
    assert torch.allclose(m.decode_unique(q, idx, 3, 20), ref, atol=1e-6)
    assert torch.allclose(m.decode_unique(q, idx), m.decode(q, idx), atol=1e-6)


def test_decode_short_equals_padded_decode():
    m = tiny().eval()
    q, _ = synthetic(5, m.config)
    index = torch.tensor([0, 1, 2, 3, 1])
    padded = torch.zeros(5, 5, dtype=torch.long)
    padded[:, 0] = index
    assert torch.allclose(m.decode_short(q, index), m.decode(q, padded)[:, :10], atol=1e-6)
    assert m.decode_short(q, index, num_steps=20).shape == (5, 20, A)
    m.config.short_chunk_steps = 15  # the default length is the config's
    assert torch.allclose(m.decode_short(q, index), m.decode(q, padded)[:, :15], atol=1e-6)


@pytest.mark.parametrize("bottleneck", BOTTLENECKS, ids=["ema_vq", "fsq", "rvq", "per_token"])
def test_decode_of_encode_equals_eval_reconstruction(bottleneck):
    m = tiny(**bottleneck)
    q, a = synthetic(8, m.config)
    m.train()
    m({keys.Q: q, keys.ACTION_CHUNK: a})  # one training forward: initialises the codebook from data
    m.eval()
    assert torch.allclose(m.decode(q, m.encode(q, a)), m.reconstruct(q, a), atol=1e-5)


def test_reconstruct_restores_mode_and_leaves_codebook():
    m = tiny().train()
    q, a = synthetic(8, m.config)
    m({keys.Q: q, keys.ACTION_CHUNK: a})
    before = m.quantizer.embed.clone()
    m.reconstruct(q, a)
    m.encode(q, a)
    assert m.training and torch.equal(m.quantizer.embed, before)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_untrained_residual_decoder_holds_q_t_and_learns_motion(scheme):
    """decode_residual: the output layer starts at zero, so any tokens decode to "hold q_t"; one training step
    moves it off hold, and windows still equal slices of the full decode."""
    m = tiny(decode_residual=True, position_scheme=scheme).eval()
    q, a = synthetic(4, m.config)
    idx = torch.randint(0, 4, (4, 5), generator=torch.Generator().manual_seed(0))
    assert torch.allclose(m.decode(q, idx), q[:, None].expand(4, 50, A), atol=1e-6)
    _train(m, 1)
    m.eval()
    full = m.decode(q, idx)
    assert (full - q[:, None]).abs().max() > 1e-4
    assert torch.allclose(m.decode(q, idx, 12, 25), full[:, 12:37], atol=1e-5)
    assert torch.allclose(m.reconstruct(q, a), m.decode(q, m.encode(q, a)), atol=1e-5)


def test_unconditional_ignores_q():
    m = tiny(conditional=False).eval()
    q, a = synthetic(4, m.config)
    idx = m.encode(None, a)
    assert torch.equal(m.decode(None, idx), m.decode(q, idx)) and torch.equal(idx, m.encode(q * 0.5, a))
    assert m.enc_q is None and m.dec_q is None


def test_vae_variant():
    m = tiny(quantizer="vae", latent_dim=6)
    q, a = synthetic(8, m.config)
    loss, metrics = m({keys.Q: q, keys.ACTION_CHUNK: a})
    assert "kl" in metrics and metrics["kl"] >= 0 and torch.isfinite(loss)
    m.eval()
    z = m.encode(q, a)
    assert z.shape == (8, 5, 6) and z.dtype == torch.float32
    assert torch.allclose(m.decode(q, z), m.reconstruct(q, a), atol=1e-5)
    with pytest.raises(ShapeError, match="VAE"):
        m.decode(q, torch.zeros(8, 5, dtype=torch.long))


# ---------------------------------------------------------------- loss
def test_forward_metrics_and_mask():
    m = tiny().train()
    q, a = synthetic(6, m.config)
    mask = torch.ones(6, 50, dtype=torch.bool)
    mask[:, 30:] = False
    torch.manual_seed(3)
    loss1, met = m({keys.Q: q, keys.ACTION_CHUNK: a, keys.CHUNK_MASK: mask})
    assert set(met) >= {"loss", "l1", "commit", "perplexity", "usage"}
    assert all(isinstance(v, float) for v in met.values())
    m.eval()  # no dropout / EMA update: compare two evaluations exactly
    a2 = a.clone()
    a2[:, 30:] = 123.0  # garbage past the episode end
    l_a, _ = m({keys.Q: q, keys.ACTION_CHUNK: a, keys.CHUNK_MASK: mask})
    l_b, _ = m({keys.Q: q, keys.ACTION_CHUNK: a2, keys.CHUNK_MASK: mask})
    assert torch.isclose(l_a, l_b)
    held = a.clone()
    held[:, 30:] = a[:, 29:30]  # what the encoder sees: the last valid action held
    pred = m.reconstruct(q, held)
    assert math.isclose(float(l_a.detach()) - 0.1 * m({keys.Q: q, keys.ACTION_CHUNK: held})[1]["commit"],
                        float((pred - a)[:, :30].abs().mean()), rel_tol=1e-4)


# ---------------------------------------------------------------- EMA VQ
def test_ema_update_moves_used_codes_toward_their_mean():
    torch.manual_seed(0)
    vq = EMAVectorQuantizer(3, 4, decay=0.9, init_from_data=False, dead_code_steps=0).train()
    with torch.no_grad():
        vq.embed.copy_(torch.tensor([[0.0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 50]]))
        vq.embed_avg.copy_(vq.embed)
    x = torch.cat([torch.randn(40, 3) * 0.3 + torch.tensor([1.0, 1, 0]),
                   torch.randn(40, 3) * 0.3 + torch.tensor([5.0, -1, 0])]).unsqueeze(0)  # (1, 80, 3)
    before = vq.embed.clone()
    _, idx = vq.quantize(x)
    _, idx2, aux = vq(x)
    assert torch.equal(idx, idx2)
    for k in idx.unique().tolist():
        mean_k = x[0][idx[0] == k].mean(0)
        assert (vq.embed[k] - mean_k).norm() < (before[k] - mean_k).norm()
    unused = sorted(set(range(4)) - set(idx.unique().tolist()))
    assert unused and all(torch.allclose(vq.embed[k], before[k], atol=1e-3) for k in unused)
    assert 1.0 <= float(aux["perplexity"]) <= 4.0 and float(aux["usage"]) == len(idx.unique()) / 4


def test_dead_code_is_replaced_by_farthest_input():
    vq = EMAVectorQuantizer(2, 4, init_from_data=False, dead_code_steps=3).train()
    with torch.no_grad():
        vq.embed.copy_(torch.tensor([[0.0, 0], [1, 0], [0, 1], [100, 100]]))
        vq.embed_avg.copy_(vq.embed)
    x = torch.tensor([[[0.1, 0.0], [0.9, 0.1], [0.0, 1.1], [3.0, 3.0]]])  # (3, 3) is far from every code
    for step in range(3):
        vq(x)
        if step < 2:
            assert torch.allclose(vq.embed[3], torch.tensor([100.0, 100.0]), atol=0.1)  # only smoothing moves it
    assert torch.allclose(vq.embed[3], torch.tensor([3.0, 3.0]))
    assert int(vq.steps_unused[3]) == 0


def test_per_token_codebooks_fit_their_own_position():
    """Position k's codes follow position k's latents only, and index i of token k reads codebook k."""
    torch.manual_seed(0)
    vq = PerTokenVQ(3, 2, 4, decay=0.5, dead_code_steps=0).train()
    centre = torch.tensor([[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0]])  # (M, D): each position's latents sit apart
    for _ in range(20):
        vq(centre + 0.5 * torch.randn(64, 3, 2))
    for k in range(3):
        assert (vq.codebooks[k].embed - centre[k]).norm(dim=-1).max() < 2.0  # all four codes near their centre
    idx = torch.tensor([[0, 1, 2], [3, 3, 3]])
    z = vq.lookup(idx)
    assert z.shape == (2, 3, 2) and vq.embed.shape == (3, 4, 2)
    assert all(torch.equal(z[b, k], vq.codebooks[k].embed[idx[b, k]]) for b in range(2) for k in range(3))
    assert torch.equal(vq.quantize(z)[1], idx)  # a code is its own nearest code
    with pytest.raises(ValueError, match="expected 3 tokens"):
        vq(torch.zeros(4, 5, 2))


def test_straight_through_gradient():
    vq = EMAVectorQuantizer(4, 4).train()
    z = torch.randn(2, 5, 4, requires_grad=True)
    zq, _, aux = vq(z)
    (zq.sum() + aux["loss"]).backward()
    assert torch.allclose(z.grad - 2 * 0.1 * (z - vq.lookup(vq.quantize(z)[1])).detach() / z.numel(),
                          torch.ones_like(z), atol=1e-5)


# ---------------------------------------------------------------- the fast training layer
def test_layer_forward_matches_torch_layer():
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(32, 4, 64, 0.0, batch_first=True).train()
    x = torch.randn(3, 12, 32, requires_grad=True)
    mask = time_mask(torch.tensor([-1.0, 0, 0] + list(range(9)), dtype=torch.float32))
    for mk in (None, mask):
        ref, ours = layer(x, src_mask=mk), layer_forward(layer, x, mk, 0.0)
        assert torch.allclose(ref, ours, atol=1e-5)
        g_ref = torch.autograd.grad(ref.square().sum(), [x, layer.linear1.weight, layer.self_attn.in_proj_weight])
        g_our = torch.autograd.grad(ours.square().sum(), [x, layer.linear1.weight, layer.self_attn.in_proj_weight])
        assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(g_ref, g_our))
        rows = layer_forward(layer, x, mk, 0.0, rows=(4, 9))  # only some output tokens
        assert rows.shape == (3, 5, 32) and torch.allclose(rows, ref[:, 4:9], atol=1e-5)


def _detr_layer_reference(layer: nn.TransformerEncoderLayer, x, pos, mask):
    """The authors' (DETR) post-norm layer without dropout, through nn.MultiheadAttention: q = k = x + pos, v = x."""
    att = layer.self_attn(x + pos, x + pos, x, attn_mask=mask, need_weights=False)[0]
    h = layer.norm1(x + att)
    return layer.norm2(h + layer.linear2(torch.relu(layer.linear1(h))))


def test_layer_forward_with_positions_matches_multihead_attention_reference():
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(32, 4, 64, 0.0, batch_first=True).train()
    with torch.no_grad():
        layer.self_attn.in_proj_bias.normal_()  # a zero bias would hide a bias mix-up
    x = torch.randn(3, 12, 32, requires_grad=True)
    pos = torch.randn(12, 32, requires_grad=True)
    mask = time_mask(torch.tensor([-1.0, 0, 0] + list(range(9)), dtype=torch.float32))
    sa = layer.self_attn
    params = [x, pos, sa.in_proj_weight, sa.in_proj_bias, layer.linear1.weight]
    for mk in (None, mask):
        ref, ours = _detr_layer_reference(layer, x, pos, mk), layer_forward(layer, x, mk, 0.0, pos=pos)
        assert torch.allclose(ref, ours, atol=1e-5)
        assert (ours - layer_forward(layer, x, mk, 0.0)).abs().max() > 1e-2  # the positions do something
        g_ref = torch.autograd.grad(ref.square().sum(), params)
        g_our = torch.autograd.grad(ours.square().sum(), params)
        assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(g_ref, g_our))
        rows = layer_forward(layer, x, mk, 0.0, rows=(4, 9), pos=pos)  # only some output tokens
        assert rows.shape == (3, 5, 32) and torch.allclose(rows, ref[:, 4:9], atol=1e-5)
        with torch.no_grad():  # the inference path (fused Linear + ReLU)
            assert torch.allclose(layer_forward(layer, x, mk, 0.0, pos=pos), ref, atol=1e-5)


def test_dropout_rate_and_scaling():
    m = dropout_mask((200_001,), 0.1)
    assert m.unique().tolist() == [0.0, 1.0] and m.dtype == torch.float32
    assert abs(float(m.mean()) - 0.9) < 0.005
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(16, 2, 32, 0.3, batch_first=True).train()
    x = torch.randn(64, 8, 16)
    outs = torch.stack([layer_forward(layer, x, None, 0.3) for _ in range(2)])
    assert not torch.equal(outs[0], outs[1])  # dropout is active


@pytest.fixture(params=["fused", "pure-torch"])
def dropout_path(request, monkeypatch):
    """Run a test once with the fused CPU dropout kernels and once with the pure-torch dropout."""
    from vqace.policies.vqace import fused_dropout

    if request.param == "fused":
        if not fused_dropout.available():
            pytest.skip(f"fused dropout kernels could not be built here: {fused_dropout._state.get('error')}")
    else:
        monkeypatch.setattr(fused_dropout, "usable", lambda x: False)
    return request.param


def test_attention_dropout_switch(dropout_path, monkeypatch):
    """attention_dropout=0 keeps the other dropouts but runs attention in the fused kernel (no weight masks)."""
    import vqace.policies.vqace.layers as mv
    from vqace.policies.vqace import fused_dropout

    torch.manual_seed(0)
    calls: list[tuple] = []
    real_mask, real_keep = mv.dropout_mask, mv._keep
    m = VQACETokenizer(VQACEConfig.small(dropout=0.1, attention_dropout=0.0)).train()
    q, a = synthetic(4, m.config)
    monkeypatch.setattr(mv, "dropout_mask", lambda shape, p, device=None: (calls.append(shape),
                                                                             real_mask(shape, p, device))[1])
    monkeypatch.setattr(mv, "_keep", lambda x, p, fused=False: (calls.append(tuple(x.shape)) if p else None,
                                                                 real_keep(x, p, fused))[1])
    m({keys.Q: q, keys.ACTION_CHUNK: a})
    assert all(len(shape) == 3 and shape[-1] in (32, 64) for shape in calls)  # no (B*H, S, S) masks
    assert calls or dropout_path == "fused"  # the fused path masks the residuals and ReLU without _keep
    assert VQACEConfig.from_dict(m.config.to_dict()).attention_dropout == 0.0


@pytest.mark.parametrize("with_pos", [False, True], ids=["no_pos", "pos_on_qk"])
def test_dropout_layer_matches_reference_with_the_same_masks(dropout_path, monkeypatch, with_pos):
    """layer_forward with dropout == nn.TransformerEncoderLayer's math with F.dropout replaced by the same masks
    (forward and every gradient), for the fused kernels (masks recomputed from their seeds) and the pure-torch
    path (masks recorded); so the two paths agree. With positions on q and k too (the every_layer scheme)."""
    import vqace.policies.vqace.layers as mv
    import torch.nn.functional as F
    from vqace.policies.vqace import fused_dropout

    torch.manual_seed(0)
    p = 0.25
    layer = nn.TransformerEncoderLayer(16, 2, 32, p, batch_first=True).train()
    x = torch.randn(3, 6, 16, requires_grad=True)
    pos = torch.randn(6, 16, requires_grad=True) if with_pos else None
    masks: list[torch.Tensor] = []
    if dropout_path == "fused":
        seeds = iter([11, -2**40 + 7, 2**62 + 3, 5])
        drawn: list[int] = []
        monkeypatch.setattr(fused_dropout, "_seed", lambda: (drawn.append(next(seeds)), drawn[-1])[1])
    else:
        real = mv.dropout_mask

        def recording(shape, p_, device=None):
            masks.append(real(shape, p_, device))
            return masks[-1]

        monkeypatch.setattr(mv, "dropout_mask", recording)
    ours = layer_forward(layer, x, None, p, pos=pos)
    if dropout_path == "fused":  # the shapes each op masks: attention weights, residual, hidden, residual
        shapes = [(6, 6, 6), (3, 6, 16), (3, 6, 32), (3, 6, 16)]
        masks = [fused_dropout.keep_mask(sh, p, sd) for sh, sd in zip(shapes, drawn)]
    attn_m, res1_m, ff_m, res2_m = masks  # in the order layer_forward draws them
    sa = layer.self_attn
    qkv = F.linear(x, sa.in_proj_weight, sa.in_proj_bias).view(3, 6, 3, 2, 8).permute(2, 0, 3, 1, 4)
    if with_pos:  # q and k from x + pos, v from x
        qk = F.linear(x + pos, sa.in_proj_weight, sa.in_proj_bias).view(3, 6, 3, 2, 8).permute(2, 0, 3, 1, 4)
        qkv = torch.stack([qk[0], qk[1], qkv[2]])
    att = torch.softmax(qkv[0] @ qkv[1].transpose(-1, -2) / math.sqrt(8), -1)
    att = att * attn_m.view(3, 2, 6, 6) / (1 - p)
    o = (att @ qkv[2]).transpose(1, 2).reshape(3, 6, 16)
    h = layer.norm1(x + F.linear(o, sa.out_proj.weight, sa.out_proj.bias) * res1_m / (1 - p))
    ff = F.linear(torch.relu(layer.linear1(h)) * ff_m / (1 - p), layer.linear2.weight, layer.linear2.bias)
    ref = layer.norm2(h + ff * res2_m / (1 - p))
    assert torch.allclose(ours, ref, atol=1e-5)
    params = [x, layer.linear1.weight, layer.linear1.bias, layer.linear2.weight, layer.linear2.bias,
              sa.out_proj.weight, sa.in_proj_weight, sa.in_proj_bias, layer.norm1.weight] + ([pos] if with_pos else [])
    g1 = torch.autograd.grad(ours.square().sum(), params)
    g2 = torch.autograd.grad(ref.square().sum(), params)
    assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(g1, g2))


# ---------------------------------------------------------------- learning
def _train(m: VQACETokenizer, steps: int, batch: int = 32) -> None:
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    m.train()
    for i in range(steps):
        q, a = synthetic(batch, m.config, seed=100 + i)
        loss, _ = m({keys.Q: q, keys.ACTION_CHUNK: a})
        opt.zero_grad()
        loss.backward()
        opt.step()


def test_latent_positions_start_apart():
    """At init the five encoder latents of a chunk differ from each other as much as across chunks, and the decoder
    sees the positions apart: with GPT-style 0.02 position inits they were near copies and training settled on
    constant token sequences (docs/results.md, "Token collapse")."""
    for cfg in (VQACEConfig.small(), VQACEConfig.paper()):
        torch.manual_seed(0)
        m = VQACETokenizer(cfg).eval()
        q, a = synthetic(64, cfg)
        with torch.no_grad():
            h = m._encode_latents(m.normalize(q), m.normalize(a))  # (B, 5, D)
        between = ((h[:, 1:] - h[:, :1]).norm(dim=-1) / h[:, :1].norm(dim=-1)).mean()
        across = ((h - h.mean(0)).norm(dim=-1) / h.norm(dim=-1)).mean()
        assert between > 0.5 and across > 0.05, (float(between), float(across))
        pe = m.dec_latent_pe.detach()
        assert torch.cdist(pe, pe).add(torch.eye(cfg.num_tokens) * 1e9).min() > 0.5 * pe.norm(dim=-1).mean()


@pytest.mark.slow
def test_demo_sized_training_uses_many_token_sequences(tmp_path):
    """The `make demo` run (small preset, 1000 steps, the 8 synthetic recordings): many distinct 5-token sequences
    on the validation episodes, not a handful of constant ones (the collapse fixed on 2026-12-13: 11-21 sequences,
    nearly all (k, k, k, k, k)).

    Since the generator moves like real manipulation (2026-12-17: about 0.10 rad per second), holding q_t is a strong
    baseline there and the small preset does not beat it (docs/results.md, eval table on the demo data: 1.087 +-
    0.036 of hold over 3 seeds; this seed 0.0638 vs 0.0606 rad, 21 sequences); the bound below only catches a model
    that falls far behind it.
    """
    from vqace.demo import convert_stage
    from vqace.policies.vqace.training import TrainConfig, train

    convert_stage(tmp_path)
    res = train(TrainConfig(dataset=str(tmp_path / "dataset"), output_dir=str(tmp_path / "tok"), checkpoint_every=0))
    mt = res.metrics
    assert mt["distinct_sequences"] >= 15, mt
    assert mt["val_l1"] < 1.2 * mt["hold_l1"], mt


def test_short_training_beats_hold_baseline():
    torch.manual_seed(0)
    m = VQACETokenizer(VQACEConfig.small(dead_code_steps=20, n_layers=1))
    q, a = synthetic(256, m.config, seed=7)
    hold = float((a - q[:, None]).abs().mean())
    untrained = float((m.reconstruct(q, a) - a).abs().mean())
    assert untrained > 0.9 * hold  # an untrained model is no better than predicting no motion
    _train(m, 300)
    trained = float((m.reconstruct(q, a) - a).abs().mean())
    assert trained < 0.6 * hold, (trained, hold)
    assert m.encode(q, a).unique().numel() >= 3  # several codes in use


# ---------------------------------------------------------------- docs
def test_docs_snippets_run():
    """The quick start and TensorDict snippets of docs/tokenizer.md run as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "tokenizer.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    ns: dict = {}
    exec(compile(blocks[0], "docs/tokenizer.md#quick-start", "exec"), ns)
    assert torch.allclose(ns["recon"], ns["tok"].reconstruct(ns["q"], ns["chunk"]), atol=1e-5)
    assert torch.allclose(ns["window"], ns["recon"][:, 10:30], atol=1e-5)
    exec(compile(blocks[1], "docs/tokenizer.md#torchrl", "exec"), ns)
    assert ns["td"][keys.DECODED].shape == (8, 50, 11)


@pytest.mark.parametrize("model", [{"position_scheme": "every_layer", "dropout": 0.1},
                                   {"decode_residual": True, "dropout": 0.1}], ids=["every_layer", "residual"])
def test_scheme_options_resume_exactly(synthetic_dataset, tmp_path, model):
    """The position scheme and residual decoding travel through checkpoints: 8 steps straight == 4 (interrupted at
    6) + resume, same losses and weights, and the saved model keeps the option."""
    from safetensors.torch import load_file

    from vqace.policies.vqace.data import load_frames
    from vqace.policies.vqace.training import TrainConfig, train

    table = load_frames(synthetic_dataset)
    common = dict(dataset=table.source, preset="tiny", steps=8, batch_size=64, log_every=1, eval_every=8,
                  checkpoint_every=4, model=model, seed=1)
    a = train(TrainConfig(output_dir=str(tmp_path / "a"), **common), table=table)
    train(TrainConfig(output_dir=str(tmp_path / "b"), **common), table=table, stop_after=6)
    b = train(TrainConfig(output_dir=str(tmp_path / "b"), resume=True, **common), table=table)
    wa, wb = load_file(str(a.model_dir / "model.safetensors")), load_file(str(b.model_dir / "model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    loaded = VQACETokenizer.from_pretrained(b.model_dir)
    assert all(getattr(loaded.config, k) == v for k, v in model.items())
