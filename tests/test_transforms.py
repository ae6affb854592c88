"""The RL action transforms (vqace.envs.transforms): the plain mapping, the chunk-selection equations against a slow
per-env reference, specs, batched decoding, state save / restore, tokenizer checks, ParallelEnv and collectors."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from vqace import keys as K
from vqace.envs import ChunkedActionTransform, PlainActionTransform, make_env
from vqace.errors import CompatibilityError, InputError
from vqace.policies.vqace import REFERENCE, REFERENCE_VAE, VQACETokenizer

H = 11  # hand actuators


@pytest.fixture(scope="module")
def tokenizer():
    return VQACETokenizer.from_pretrained(REFERENCE)


def _env(task, transform, num_envs=4, seed=0):
    return TransformedEnv(make_env(task, num_envs=num_envs, seed=seed, nthread=1), transform)


def _random_actions(gen, n, low, high, overshoot=1.2):
    """Uniform actions a little beyond the spec (the transforms must clip them)."""
    mid, half = (low + high) / 2, (high - low) / 2
    return mid + overshoot * half * (2 * torch.rand(n, low.shape[-1], generator=gen) - 1)


# ---------------------------------------------------------------------------------------------- plain arm
@pytest.mark.parametrize("ma", [1.0, 0.3])
def test_plain_maps_to_ctrlrange_with_moving_average(ma):
    env = _env("cube_stacking", PlainActionTransform(moving_average=ma), num_envs=3)
    base = env.base_env
    low, high = torch.as_tensor(base.ctrl_low), torch.as_tensor(base.ctrl_high)
    assert env.action_spec.shape == (3, base.nu) and base.nu > H
    assert torch.equal(env.action_spec.space.low, -torch.ones(3, base.nu))
    td = env.reset()
    u_prev = torch.as_tensor(base.ctrl.copy())  # the reset targets
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        a = _random_actions(gen, 3, -torch.ones(base.nu), torch.ones(base.nu)).float()
        td[K.ACTION] = a
        td = env.step(td)
        assert torch.equal(td[K.ACTION], a)  # the policy's action stays in the output, unmapped
        td = step_mdp(td)
        a = a.double().clamp(-1, 1)
        target = low + (a + 1) / 2 * (high - low)
        expected = torch.minimum(torch.maximum(ma * target + (1 - ma) * u_prev, low), high)
        assert torch.allclose(torch.as_tensor(base.ctrl), expected, atol=1e-5)
        u_prev = expected


def test_plain_extremes_hit_the_range_ends():
    env = _env("cube_reorientation", PlainActionTransform(), num_envs=2)
    td = env.reset()
    td[K.ACTION] = torch.stack([-torch.ones(H), torch.ones(H)])
    env.step(td)
    assert np.allclose(env.base_env.ctrl[0], env.base_env.ctrl_low, atol=1e-6)
    assert np.allclose(env.base_env.ctrl[1], env.base_env.ctrl_high, atol=1e-6)


# ---------------------------------------------------------------------------------------------- specs
@pytest.mark.parametrize("task", ["cube_reorientation", "cube_stacking"])
def test_specs(task, tokenizer):
    check_env_specs(_env(task, PlainActionTransform(moving_average=0.5)))
    env = _env(task, ChunkedActionTransform(tokenizer, u_max=0.25, seed=0))
    check_env_specs(env)
    nu, k = env.base_env.nu, tokenizer.config.codebook_size
    spec = env.action_spec
    assert spec.shape == (4, nu + k)
    assert torch.equal(spec.space.low[0], torch.cat([-torch.ones(nu), torch.full((k,), -0.25)]))
    assert torch.equal(spec.space.high[0], -spec.space.low[0])
    obs = env.observation_spec
    assert obs[K.CHUNK_ACTION].shape == (4, H) and obs[K.CHUNK_SELECT].shape == (4, k)
    assert obs[K.CHUNK_TRIGGER].dtype == torch.bool


def test_float64_env(tokenizer):
    env = TransformedEnv(make_env("cube_reorientation", num_envs=2, seed=0, nthread=1, dtype=torch.float64),
                         ChunkedActionTransform(tokenizer, u_max=1.0, seed=0))
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert td["next", K.CHUNK_ACTION].dtype == torch.float64 and td["next", K.CHUNK_TRIGGER].any()


# ---------------------------------------------------------------------------------------------- the equations
class _Reference:
    """The paper's chunk-selection dynamics, one env at a time, written out plainly."""

    def __init__(self, tokenizer, low, high, delta_max, u_max, seed, moving_average=1.0, anchor="qpos",
                 min_chunk_steps=0):
        self.tok, self.low, self.high, self.anchor = tokenizer, low, high, anchor
        self.min_chunk_steps = min_chunk_steps
        self.delta_max, self.u_max, self.ma = delta_max, u_max, moving_average
        self.k, self.steps = tokenizer.config.codebook_size, tokenizer.config.short_chunk_steps
        self.gen = torch.Generator().manual_seed(seed)
        self.envs = {}

    def reset(self, i, ctrl, q):
        self.envs[i] = {
            "chunk": [ctrl[:H].clone() for _ in range(self.steps)],
            "pos": 0,
            "x": torch.rand(1, self.k, generator=self.gen)[0],
            "u_prev": ctrl.clone(),
            "q": q.clone(),
            "trigger": False,
        }

    def step(self, i, action):
        e = self.envs[i]
        nu = len(self.low)
        delta = self.delta_max * action[:H].clamp(-1, 1)
        hand = e["chunk"][e["pos"]] + delta
        u = torch.empty(nu)
        for j in range(H):
            u[j] = min(max(hand[j], self.low[j]), self.high[j])
        for j in range(H, nu):  # the arm: the plain mapping with its moving average
            a = min(max(float(action[j]), -1.0), 1.0)
            target = self.low[j] + (a + 1) / 2 * (self.high[j] - self.low[j])
            target = self.ma * target + (1 - self.ma) * e["u_prev"][j]
            u[j] = min(max(target, self.low[j]), self.high[j])
        e["u_prev"] = u.clone()
        u_s = action[nu:].clamp(-self.u_max, self.u_max)
        s = e["x"] + u_s
        played = e["pos"] + 1  # steps of the chunk played, this one included
        if float(s.max()) > 1.0 and played >= self.min_chunk_steps:
            code = int(torch.argmax(s))
            q = e["q"] if self.anchor == "qpos" else u[:H]  # the observed pose, or the target played now
            chunk = self.tok.decode_short(q[None], torch.tensor([code]))[0]
            e["chunk"] = [chunk[t] for t in range(self.steps)]
            e["x"] = torch.rand(1, self.k, generator=self.gen)[0]
            e["pos"] = 0
            e["trigger"] = True
        else:
            e["x"] = s
            e["pos"] = min(e["pos"] + 1, self.steps - 1)
            e["trigger"] = False
        return u

    def observe(self, i, q):
        e = self.envs[i]
        e["q"] = q.clone()
        return e["chunk"][e["pos"]], e["x"], e["trigger"]


@pytest.mark.parametrize("task,ma,anchor,min_steps", [("cube_reorientation", 1.0, "qpos", 0),
                                                      ("cube_stacking", 0.5, "qpos", 0),
                                                      ("cube_reorientation", 1.0, "target", 0),
                                                      ("cube_reorientation", 1.0, "qpos", 10)])
def test_chunked_against_per_env_reference(task, ma, anchor, min_steps, tokenizer, monkeypatch):
    n, seed, steps = 5, 7, 100
    calls = []
    decode = tokenizer.decode_short

    def counting(q, index, *args, **kwargs):
        calls.append(int(index.shape[0]))
        return decode(q, index, *args, **kwargs)

    transform = ChunkedActionTransform(tokenizer, delta_max=0.15, u_max=0.3, moving_average=ma, seed=seed,
                                       anchor=anchor, min_chunk_steps=min_steps)
    env = _env(task, transform, num_envs=n, seed=1)
    base = env.base_env
    low, high = torch.as_tensor(base.ctrl_low).float(), torch.as_tensor(base.ctrl_high).float()
    ref = _Reference(tokenizer, low, high, 0.15, 0.3, seed, moving_average=ma, anchor=anchor,
                     min_chunk_steps=min_steps)
    monkeypatch.setattr(tokenizer, "decode_short", counting)  # the reference decodes before the transform sees it

    def check(td, where):
        for i in range(n):
            a, x, trig = ref.observe(i, td[K.HAND_QPOS][i])
            assert torch.allclose(td[K.CHUNK_ACTION][i], a, atol=1e-5), f"{where}: chunk_action of env {i}"
            assert torch.allclose(td[K.CHUNK_SELECT][i], x, atol=1e-6), f"{where}: chunk_select of env {i}"
            assert bool(td[K.CHUNK_TRIGGER][i]) == trig, f"{where}: chunk_trigger of env {i}"

    td = env.reset()
    ctrl = torch.as_tensor(base.ctrl).float()
    for i in range(n):
        ref.reset(i, ctrl[i], td[K.HAND_QPOS][i])
    check(td, "reset")
    gen = torch.Generator().manual_seed(3)
    spec = env.action_spec.space
    triggers = 0
    last = {}  # env -> the step of its last trigger, forgotten at a reset
    for t in range(steps):
        action = _random_actions(gen, n, spec.low[0], spec.high[0])
        td[K.ACTION] = action
        n_ref_calls = len(calls)
        expected = torch.stack([ref.step(i, action[i]) for i in range(n)])
        ref_calls = len(calls) - n_ref_calls
        del calls[n_ref_calls:]  # count the transform's calls only
        td = env.step(td)
        assert torch.allclose(torch.as_tensor(base.ctrl).float(), expected, atol=1e-5), f"step {t}: executed ctrl"
        stepped = step_mdp(td)
        check(stepped, f"step {t}")
        fired = int(td["next", K.CHUNK_TRIGGER].sum())
        triggers += fired
        for i in td["next", K.CHUNK_TRIGGER].reshape(n).nonzero().flatten().tolist():
            if min_steps and i in last:  # a chunk plays min_steps steps before the next replaces it
                assert t - last[i] >= min_steps, f"step {t}: env {i} triggered {t - last[i]} steps after the last"
            last[i] = t
        # only the envs that triggered are decoded, all in one call
        assert calls[n_ref_calls:] == ([fired] if fired else []), f"step {t}: decode calls"
        assert ref_calls == fired
        if t % 23 == 11 or stepped[K.DONE].any():  # a partial reset (random envs, plus any that ended)
            mask = stepped[K.DONE].reshape(n) | (torch.rand(n, generator=gen) < 0.4)
            stepped.set("_reset", mask[:, None])
            td = env.reset(stepped)
            ctrl = torch.as_tensor(base.ctrl).float()
            for i in np.flatnonzero(mask.numpy()):
                ref.reset(int(i), ctrl[i], td[K.HAND_QPOS][i])
                last.pop(int(i), None)
            check(td, f"reset after step {t}")
        else:
            td = stepped
    assert 10 < triggers < n * steps  # the test exercised both branches


def test_reset_holds_reset_targets(tokenizer):
    env = _env("cube_stacking", ChunkedActionTransform(tokenizer, seed=0), num_envs=3)
    td = env.reset()
    ctrl = torch.as_tensor(env.base_env.ctrl).float()
    assert torch.allclose(td[K.CHUNK_ACTION], ctrl[:, :H])
    x = td[K.CHUNK_SELECT]
    assert ((x >= 0) & (x < 1)).all() and not td[K.CHUNK_TRIGGER].any()
    # zero residual, no selection push: the hand holds its reset targets
    hold = torch.cat([torch.zeros(3, env.base_env.nu), torch.full((3, x.shape[1]), -0.1)], dim=1)
    for _ in range(3):
        td[K.ACTION] = hold
        td = step_mdp(env.step(td))
        assert torch.allclose(torch.as_tensor(env.base_env.ctrl[:, :H]).float(), ctrl[:, :H], atol=1e-6)


def test_trigger_plays_the_decoded_chunk(tokenizer):
    env = _env("cube_reorientation", ChunkedActionTransform(tokenizer, delta_max=0.0, u_max=1.0, seed=0), 2)
    td = env.reset()
    k = tokenizer.config.codebook_size
    push = torch.full((2, k), -1.0)
    push[:, 2] = 1.0  # select code 2 at once
    td[K.ACTION] = torch.cat([torch.zeros(2, H), push], dim=1)
    q = td[K.HAND_QPOS].clone()
    td = step_mdp(env.step(td))
    assert td[K.CHUNK_TRIGGER].all()
    chunk = tokenizer.decode_short(q, torch.tensor([2, 2]))  # (2, S, 11)
    hold = torch.cat([torch.zeros(2, H), torch.full((2, k), -1.0)], dim=1)
    for t in range(chunk.shape[1] + 3):
        assert torch.allclose(td[K.CHUNK_ACTION], chunk[:, min(t, chunk.shape[1] - 1)], atol=1e-5)
        td[K.ACTION] = hold
        td = step_mdp(env.step(td))
        played = torch.as_tensor(env.base_env.ctrl).float()
        expected = chunk[:, min(t, chunk.shape[1] - 1)].clamp(torch.as_tensor(env.base_env.ctrl_low).float(),
                                                            torch.as_tensor(env.base_env.ctrl_high).float())
        assert torch.allclose(played, expected, atol=1e-5)


# ---------------------------------------------------------------------------------------------- state
def _run(env, td, actions):
    out = []
    for a in actions:
        td[K.ACTION] = a
        td = env.step(td)
        out.append(td["next"].select(K.CHUNK_ACTION, K.CHUNK_SELECT, K.CHUNK_TRIGGER, K.HAND_QPOS).clone())
        out[-1].set("ctrl", torch.as_tensor(env.base_env.ctrl.copy()))
        td = step_mdp(td)
    return td, out


@pytest.mark.parametrize("via", ["get_state", "state_dict"])
def test_state_restore_continues_identically(via, tokenizer):
    transform = ChunkedActionTransform(tokenizer, u_max=0.3, seed=4)
    env = _env("cube_reorientation", transform, num_envs=4, seed=2)
    gen = torch.Generator().manual_seed(5)
    spec = env.action_spec.space
    actions = [_random_actions(gen, 4, spec.low[0], spec.high[0]) for _ in range(60)]
    td, _ = _run(env, env.reset(), actions[:20])
    physics = env.base_env.get_state()
    saved = transform.get_state() if via == "get_state" else copy.deepcopy(env.state_dict())
    td_saved = td.clone()
    _, first = _run(env, td, actions[20:])
    # scramble the transform, then restore
    _run(env, td.clone(), actions[:15])
    env.base_env.set_state(physics)
    if via == "get_state":
        transform.set_state(saved)
    else:
        env.load_state_dict(saved)
    _, second = _run(env, td_saved, actions[20:])
    assert sum(bool(o[K.CHUNK_TRIGGER].any()) for o in first) > 0
    for t, (a, b) in enumerate(zip(first, second)):
        for key in a.keys():
            assert torch.equal(a[key], b[key]), f"step {t}: {key} differs after the restore"


def test_state_dict_holds_no_tokenizer_weights(tokenizer):
    env = _env("cube_reorientation", ChunkedActionTransform(tokenizer, seed=0), num_envs=2)
    env.reset()
    sd = env.state_dict()
    assert not any("weight" in key for key in sd), list(sd)
    (state,) = [v for key, v in sd.items() if key.endswith("_extra_state")]
    assert set(state) == {"x_s", "chunk", "pos", "u_prev", "q", "trigger", "rng"}


# ---------------------------------------------------------------------------------------------- refusals
def test_wrong_tokenizer_refused(tokenizer):
    other = copy.deepcopy(tokenizer)
    other.config.fps = 30.0
    with pytest.raises(CompatibilityError, match="fps"):
        _env("cube_reorientation", ChunkedActionTransform(other))
    other = copy.deepcopy(tokenizer)
    other.config.joint_names = list(reversed(other.config.joint_names))
    with pytest.raises(CompatibilityError):
        _env("cube_reorientation", ChunkedActionTransform(other))
    with pytest.raises(InputError, match="discrete"):
        ChunkedActionTransform(VQACETokenizer.from_pretrained(REFERENCE_VAE))
    with pytest.raises(InputError, match="u_max"):
        ChunkedActionTransform(tokenizer, u_max=0.0)
    with pytest.raises(InputError, match="anchor"):
        ChunkedActionTransform(tokenizer, anchor="ctrl")
    for bad in ("3", 2.5, -1, 11, None, True):
        with pytest.raises(InputError, match="min_chunk_steps"):
            ChunkedActionTransform(tokenizer, min_chunk_steps=bad)
    with pytest.raises(InputError, match="moving_average"):
        PlainActionTransform(moving_average=0.0)


def test_refuses_a_base_that_is_not_a_hand_env():
    from torchrl.envs import SerialEnv

    env = TransformedEnv(SerialEnv(2, functools.partial(make_env, "cube_reorientation", num_envs=1, nthread=1)),
                         PlainActionTransform())
    with pytest.raises(InputError, match="inside each worker"):
        env.reset()


def test_tokenizer_frozen_in_eval(tokenizer):
    tok = copy.deepcopy(tokenizer).train()
    ChunkedActionTransform(tok)
    assert not tok.training and not any(p.requires_grad for p in tok.parameters())


# ---------------------------------------------------------------------------------------------- parallel / collector
def _make_chunked(tok):
    return TransformedEnv(make_env("cube_stacking", num_envs=3, seed=0, nthread=1),
                          ChunkedActionTransform(tok, u_max=0.3, seed=0))


@pytest.mark.slow
def test_parallel_env_and_collector(tokenizer):
    from torchrl.collectors import Collector

    penv = ParallelEnv(2, functools.partial(_make_chunked, tokenizer))
    try:
        check_env_specs(penv)
        collector = Collector(penv, policy=None, frames_per_batch=2 * 3 * 40, total_frames=2 * 3 * 80)
        for i, data in enumerate(collector):
            assert data["next", K.CHUNK_TRIGGER].any()
            if i:
                continue
            # inside the loop: at the end of total_frames the collector closes the env, and a closed ParallelEnv
            # restarts fresh workers on the next call
            state = penv.state_dict()
            assert set(state) == {"worker0", "worker1"}
            (extra,) = [v for key, v in state["worker1"].items() if key.endswith("_extra_state")]
            assert extra["x_s"].shape == (3, tokenizer.config.codebook_size)  # each worker's chunk state
            penv.rollout(3, break_when_any_done=False)  # moves x_s on
            penv.load_state_dict(state)
            (back,) = [v for key, v in penv.state_dict()["worker1"].items() if key.endswith("_extra_state")]
            assert all(torch.equal(back[name], extra[name]) for name in extra)
        assert i == 1
        collector.shutdown()
    finally:
        if not penv.is_closed:
            penv.close()


def test_partial_step_advances_only_the_stepped_envs(tokenizer):
    env = _env("cube_reorientation", ChunkedActionTransform(tokenizer, u_max=0.3, seed=0), num_envs=3)
    td = env.reset()
    x0, a0 = td[K.CHUNK_SELECT].clone(), td[K.CHUNK_ACTION].clone()
    k = x0.shape[1]
    td[K.ACTION] = torch.cat([torch.zeros(3, H), torch.full((3, k), -0.3)], dim=1)
    td.set("_step", torch.tensor([True, False, True]))
    out = env.step(td)["next"]
    assert torch.allclose(out[K.CHUNK_SELECT][[0, 2]], x0[[0, 2]] - 0.3)
    assert torch.equal(out[K.CHUNK_SELECT][1], x0[1]) and torch.equal(out[K.CHUNK_ACTION], a0)


def test_collector_single_process_with_actor_observation(tokenizer):
    from torchrl.collectors import Collector
    from torchrl.envs import CatTensors

    env = _make_chunked(tokenizer)
    env.append_transform(CatTensors([K.OBSERVATION, K.CHUNK_ACTION, K.CHUNK_SELECT], "policy_obs", del_keys=False))
    check_env_specs(env)
    collector = Collector(env, policy=None, frames_per_batch=3 * 50, total_frames=3 * 100)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    data = batches[-1]
    assert data[K.ACTION].shape == (3, 50, env.base_env.nu + tokenizer.config.codebook_size)
    assert data["next", K.CHUNK_TRIGGER].any()
    k = tokenizer.config.codebook_size
    assert data["policy_obs"].shape[-1] == env.base_env.obs_dim + H + k


def test_stable_vecnorm_keeps_a_near_constant_input_finite():
    """TorchRL's VecNormV2 takes sqrt(E[x^2] - E[x]^2) before clamping: once float32 rounding puts E[x^2] below
    E[x]^2 (a near-constant input after ~1M frames), every normalised value of that input is NaN. StableVecNorm gives
    it the eps scale instead, and is VecNormV2 bit for bit where the variance is positive."""
    from tensordict import TensorDict
    from torchrl.envs import VecNormV2

    from vqace.envs.transforms import StableVecNorm

    x = torch.tensor([[0.4249, 1.3], [0.4249, 0.2]])
    data = TensorDict({"obs": x}, [2])
    loc = TensorDict({"obs": torch.tensor([0.4249, 0.5])}, [])
    # dim 0: E[x^2] rounded just below E[x]^2 (the state of the stacking run that died); dim 1: variance 0.25
    var = TensorDict({"obs": torch.tensor([0.4249 ** 2 * (1 - 1e-6), 0.5])}, [])
    count = TensorDict({"obs": torch.tensor(1_031_360)}, [])
    kwargs = dict(in_keys=["obs"], decay=0.99999, eps=1e-2)
    plain = VecNormV2(**kwargs)._norm(data.clone(), loc, var, count)["obs"]
    stable = StableVecNorm(**kwargs)._norm(data.clone(), loc, var, count)["obs"]
    assert torch.isnan(plain[:, 0]).all()  # the failure this guards against
    assert torch.isfinite(stable).all()
    bc = 1 - np.exp(1_031_360 * np.log(0.99999))
    assert stable[:, 0] == pytest.approx(((x[:, 0] - 0.4249 / bc) / 1e-2).tolist(), rel=1e-4)  # the eps scale
    assert torch.equal(stable[:, 1], plain[:, 1])  # a positive variance: VecNormV2's output exactly
    # the same through the public scale (what denorm and to_observation_norm read), from the stateful statistics
    scales = {}
    for cls in (VecNormV2, StableVecNorm):
        vn = cls(**kwargs)
        vn._loc, vn._var, vn._count = loc.clone(), var.clone(), count.clone()
        scales[cls] = vn.scale["obs"]
        assert torch.equal(vn._var["obs"], var["obs"])  # reading the scale leaves the live statistics alone
    assert torch.isnan(scales[VecNormV2][0]) and scales[StableVecNorm][0] == pytest.approx(1e-2)
    assert torch.equal(scales[StableVecNorm][1], scales[VecNormV2][1])
