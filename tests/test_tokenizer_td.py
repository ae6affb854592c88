"""TensorDict modules of the tokenizer: on a TensorDict batch, in TensorDictSequential, in TorchRL transforms."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from vqace import keys
from vqace.policies.vqace import VQACEConfig, VQACETokenizer
from vqace.policies.vqace.tdmodules import (autoencoder_module, decode_module, decode_short_module,
                                            encode_module)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tok() -> VQACETokenizer:
    torch.manual_seed(0)
    return VQACETokenizer(VQACEConfig.small()).eval()


def _batch(*shape: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    q = 0.5 * torch.rand(*shape, 11, generator=g)
    chunk = q.unsqueeze(-2) + 0.05 * torch.randn(*shape, 50, 11, generator=g)
    return TensorDict({keys.Q: q, keys.ACTION_CHUNK: chunk}, batch_size=list(shape))


def test_encode_decode_modules_on_tensordict(tok):
    td = _batch(6)
    encode_module(tok)(td)
    assert td[keys.TOKENS].shape == (6, 5) and td[keys.TOKENS].dtype == torch.long
    assert torch.equal(td[keys.TOKENS], tok.encode(td[keys.Q], td[keys.ACTION_CHUNK]))
    decode_module(tok)(td)
    assert torch.equal(td[keys.DECODED], tok.decode(td[keys.Q], td[keys.TOKENS]))
    decode_module(tok, start_step=10, num_steps=5, out_key="window")(td)
    assert torch.allclose(td["window"], td[keys.DECODED][:, 10:15], atol=1e-6)


def test_sequential_reconstructs(tok):
    td = _batch(5)
    seq = autoencoder_module(tok)
    assert isinstance(seq, TensorDictSequential)
    out = seq(td)
    assert torch.allclose(out[keys.DECODED], tok.reconstruct(td[keys.Q], td[keys.ACTION_CHUNK]), atol=1e-5)
    # also as a user would compose it by hand, with the unique decode
    seq2 = TensorDictSequential(encode_module(tok), decode_module(tok, unique=True))
    assert torch.allclose(seq2(_batch(5))[keys.DECODED], out[keys.DECODED], atol=1e-5)


def test_leading_batch_dims(tok):
    td = _batch(3, 4)  # e.g. (n_envs, time) from a collector
    autoencoder_module(tok)(td)
    assert td[keys.TOKENS].shape == (3, 4, 5) and td[keys.DECODED].shape == (3, 4, 50, 11)
    flat = tok.reconstruct(td[keys.Q].reshape(12, 11), td[keys.ACTION_CHUNK].reshape(12, 50, 11))
    assert torch.allclose(td[keys.DECODED].reshape(12, 50, 11), flat, atol=1e-5)


def test_nested_keys_and_short_module(tok):
    td = TensorDict({"observation": {"hand_qpos": 0.3 * torch.rand(4, 11)}, keys.TOKEN: torch.tensor([0, 1, 2, 3])},
                    batch_size=[4])
    decode_short_module(tok, q_key=("observation", "hand_qpos"), num_steps=10)(td)
    assert torch.equal(td[keys.DECODED], tok.decode_short(td["observation", "hand_qpos"], td[keys.TOKEN]))


def test_unconditional_module_has_no_q_key():
    torch.manual_seed(0)
    tok = VQACETokenizer(VQACEConfig.small(conditional=False)).eval()
    mod = decode_module(tok)
    assert list(mod.in_keys) == [keys.TOKENS]
    td = TensorDict({keys.TOKENS: torch.zeros(2, 5, dtype=torch.long)}, batch_size=[2])
    assert mod(td)[keys.DECODED].shape == (2, 50, 11)


def test_inside_torchrl_module_transform(tok):
    from torchrl.envs.transforms import Compose, ModuleTransform

    t = Compose(ModuleTransform(module=encode_module(tok)), ModuleTransform(module=decode_module(tok)))
    td = t(_batch(4))
    assert torch.allclose(td[keys.DECODED], tok.reconstruct(td[keys.Q], td[keys.ACTION_CHUNK]), atol=1e-5)


def test_in_a_torchrl_collector(tok):
    """An env whose action is one token: the policy decodes the short chunk and the env plays its last step."""
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class TokenEnv(EnvBase):
        def __init__(self):
            super().__init__(batch_size=torch.Size([2]))
            self.observation_spec = Composite(
                {keys.Q: Bounded(0.0, 1.0, shape=(2, 11))}, shape=(2,))
            self.action_spec = Categorical(4, shape=(2,), dtype=torch.long)
            self.full_action_spec[keys.DECODED] = Unbounded(shape=(2, 10, 11))
            self.reward_spec = Unbounded(shape=(2, 1))

        def _reset(self, td):
            return TensorDict({keys.Q: torch.full((2, 11), 0.3)}, batch_size=[2])

        def _step(self, td):
            q = td[keys.DECODED][:, -1].clamp(0.0, 1.0)
            return TensorDict({keys.Q: q, "reward": -q.sum(-1, keepdim=True),
                               "done": torch.zeros(2, 1, dtype=torch.bool),
                               "terminated": torch.zeros(2, 1, dtype=torch.bool)}, batch_size=[2])

        def _set_seed(self, seed):
            return seed

    env = TokenEnv()
    pick = TensorDictModule(lambda q: torch.randint(0, 4, q.shape[:-1]), in_keys=[keys.Q], out_keys=["action"])
    to_token = TensorDictModule(lambda a: a, in_keys=["action"], out_keys=[keys.TOKEN])
    policy = TensorDictSequential(pick, to_token, decode_short_module(tok))
    collector = Collector(env, policy, frames_per_batch=8, total_frames=16, auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    b = batches[0]
    assert b[keys.DECODED].shape == (2, 4, 10, 11)
    ref = tok.decode_short(b[keys.Q].reshape(8, 11), b[keys.TOKEN].reshape(8)).reshape(2, 4, 10, 11)
    assert torch.allclose(b[keys.DECODED], ref, atol=1e-5)
    assert torch.allclose(b["next", keys.Q], ref[:, :, -1].clamp(0, 1), atol=1e-6)


# ---------------------------------------------------------------------------------------------- a frozen prior
def _dropout_tok(**over) -> VQACETokenizer:
    """A fresh tokenizer with dropout (the modules freeze in place, so each test gets its own)."""
    torch.manual_seed(0)
    return VQACETokenizer(VQACEConfig.small(dropout=0.1, **over)).eval()


def _actor(tok: VQACETokenizer, **kw) -> TensorDictSequential:
    """A policy: a trainable head picks the tokens, the tokenizer decodes them."""
    from tensordict.nn import TensorDictModule

    class Head(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(11, 5 * 4)
            self.drop = torch.nn.Dropout(0.5)

        def forward(self, q):
            return self.drop(self.lin(q)).reshape(*q.shape[:-1], 5, 4).argmax(-1)

    return TensorDictSequential(TensorDictModule(Head(), in_keys=[keys.Q], out_keys=[keys.TOKENS]),
                                decode_module(tok, **kw))


def _decode_twice(actor) -> tuple[torch.Tensor, torch.Tensor]:
    td = TensorDict({keys.Q: torch.rand(8, 11, generator=torch.Generator().manual_seed(1)),
                     keys.TOKENS: torch.randint(0, 4, (8, 5), generator=torch.Generator().manual_seed(2))},
                    batch_size=[8])
    dec = actor[-1]
    return dec(td.clone())[keys.DECODED], dec(td.clone())[keys.DECODED]


def test_actor_train_leaves_a_frozen_prior_in_eval_mode():
    tok = _dropout_tok()
    actor = _actor(tok).train()
    assert actor[0].module.drop.training and actor[-1].module.training  # the rest of the actor trains
    assert not tok.training and not any(m.training for m in tok.modules())
    a, b = _decode_twice(actor)
    assert torch.equal(a, b)
    td = TensorDict({keys.Q: torch.rand(8, 11, generator=torch.Generator().manual_seed(1)),
                     keys.TOKENS: torch.randint(0, 4, (8, 5), generator=torch.Generator().manual_seed(2))},
                    batch_size=[8])
    assert torch.equal(a, tok.decode(td[keys.Q], td[keys.TOKENS]))
    actor.eval()
    assert torch.equal(_decode_twice(actor)[0], a)


def test_trainable_prior_follows_the_actor_as_before():
    tok = _dropout_tok()
    actor = _actor(tok, trainable=True).train()
    assert tok.training
    a, b = _decode_twice(actor)
    assert not torch.equal(a, b)  # dropout on in the decoder: what trainable=False prevents
    actor.eval()
    assert not tok.training and torch.equal(*_decode_twice(actor))


def test_frozen_prior_parameters_are_not_trainable():
    tok = _dropout_tok()
    actor = _actor(tok)
    trainable = [p for p in actor.parameters() if p.requires_grad]
    ids = {id(p) for p in tok.parameters()}
    assert trainable and not any(id(p) in ids for p in trainable)
    assert {id(p) for p in trainable} == {id(p) for p in actor[0].parameters()}  # only the head's
    assert len(list(actor.parameters())) == len(list(actor[0].parameters())) + len(ids)  # still a submodule
    # autoencoder_module and the encoder are frozen the same way; trainable=True leaves requires_grad alone
    for mod in (autoencoder_module(_dropout_tok()), encode_module(_dropout_tok()), decode_short_module(_dropout_tok())):
        assert not [p for p in mod.parameters() if p.requires_grad]
    tok2 = _dropout_tok()
    mod = autoencoder_module(tok2, trainable=True)
    assert len([p for p in mod.parameters() if p.requires_grad]) == len(list(tok2.parameters()))


def test_a_tokenizer_in_training_mode_is_run_in_eval_and_left_as_it_was(caplog):
    tok = _dropout_tok().train()
    tok.quantizer.eval()  # a mixed state that must come back exactly
    modes = [m.training for m in tok.modules()]
    with caplog.at_level("WARNING", logger="vqace.policies.vqace.tdmodules"):
        mod = decode_module(tok)
    assert "freezing a tokenizer that is in training mode" in caplog.text and "trainable=True" in caplog.text
    td = TensorDict({keys.Q: torch.rand(4, 11), keys.TOKENS: torch.randint(0, 4, (4, 5))}, batch_size=[4])
    a, b = mod(td.clone())[keys.DECODED], mod(td.clone())[keys.DECODED]
    assert torch.equal(a, b)
    assert [m.training for m in tok.modules()] == modes
    tok.eval()
    assert torch.equal(a, tok.decode(td[keys.Q], td[keys.TOKENS]))


def test_short_module_length_defaults_to_the_config():
    tok = _dropout_tok(short_chunk_steps=7)
    td = TensorDict({keys.Q: torch.rand(3, 11), keys.TOKEN: torch.tensor([0, 1, 2])}, batch_size=[3])
    out = decode_short_module(tok)(td)[keys.DECODED]
    assert out.shape == (3, 7, 11) and torch.equal(out, tok.decode_short(td[keys.Q], td[keys.TOKEN]))
    assert decode_short_module(tok, num_steps=3)(td)[keys.DECODED].shape == (3, 3, 11)
