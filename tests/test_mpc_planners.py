"""The planners against slow references: candidate costs vs stepping the env, the shifted nominal, the noise,
token flips, one decode per distinct sequence, tokenizer compatibility."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vqace import keys as K
from vqace.envs import make_env
from vqace.errors import CompatibilityError
from vqace.hand import joints as J
from vqace.policies.mpc import LatentSampling, LatentSamplingConfig, PredictiveSampling, PredictiveSamplingConfig
from vqace.policies.mpc.latent_sampling import sample_tokens
from vqace.policies.vqace import VQACEConfig, VQACETokenizer

TASK = "ball_rolling"
FAST = dict(task=TASK, num_samples=6, horizon=0.1, nthread=1)  # 5-step horizon


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK, num_envs=1, seed=3, emit_state=True)
    yield e
    e.close()


@pytest.fixture(scope="module")
def tokenizer():
    torch.manual_seed(0)
    return VQACETokenizer(VQACEConfig.small(codebook_size=8)).eval()


def step_reference(env, state, controls):
    """Slow reference: restore ``state`` and step the env through ``controls`` (H, nu); its per-step costs."""
    from tensordict import TensorDict

    env.set_state(state)
    costs = []
    for u in controls:
        td = TensorDict({K.ACTION: torch.as_tensor(u[None], dtype=env.dtype)}, batch_size=[1])
        costs.append(float(env.step(td)["next", K.COST]))
    return np.array(costs)


@pytest.mark.parametrize("planner_kind", ["spline", "latent"])
def test_candidate_costs_equal_stepping_the_env(env, tokenizer, planner_kind):
    if planner_kind == "spline":
        planner = PredictiveSampling(PredictiveSamplingConfig(**FAST, sigma=0.3))
    else:
        planner = LatentSampling(LatentSamplingConfig(**FAST, flip_prob=0.5), tokenizer=tokenizer)
    td = env.reset()
    state = env.get_state()
    out = planner(td.clone())
    controls = planner.last_controls[0]  # (K, H, nu)
    costs = planner.last_evaluation.costs  # (K, H)
    # controls are float32 in the env's action; evaluate the same rounding
    for j in (0, 3):
        ref = step_reference(env, state, controls[j].astype(np.float32).astype(np.float64))
        np.testing.assert_allclose(costs[j], ref, rtol=2e-4, atol=2e-5)
    # the plan's first action is the chosen candidate's first control
    best = int(np.argmin(costs.sum(1)))
    np.testing.assert_allclose(out[K.ACTION].numpy()[0], controls[best, 0], atol=1e-6)
    planner.close()


def test_candidate_zero_is_the_shifted_nominal(env):
    planner = PredictiveSampling(PredictiveSamplingConfig(**FAST, sigma=0.3, num_knots=4))
    td = env.reset()
    out = planner(td.clone())
    knots = planner.plan.knots[0].copy()  # the chosen plan, at the start of step 0
    td = env.step(out)["next"]
    np.random.seed(0)
    planner(td.clone())
    expected_knots = planner.plan.shift_matrix(1) @ knots
    nominal_controls = planner.plan.values(expected_knots)
    np.testing.assert_allclose(planner.last_controls[0, 0], planner.clip(nominal_controls), atol=1e-12)
    # and the shifted plan is the old spline one control step later
    old_times = planner.plan.times + 1.0
    from vqace.policies.mpc.splines import interpolate

    np.testing.assert_allclose(expected_knots, interpolate(planner.plan.times, knots, old_times, "cubic"), atol=1e-12)
    planner.close()


def test_noise_std_and_clamping(env):
    planner = PredictiveSampling(PredictiveSamplingConfig(**dict(FAST, num_samples=4000), sigma=0.2, num_knots=3))
    mid = 0.5 * (planner.ctrl_low + planner.ctrl_high)
    planner.plan.allocate(2)
    planner.plan.hold(np.array([0, 1]), np.stack([mid, planner.ctrl_high]))
    cand = planner.candidates(np.array([0, 1]), np.array([0, 0]))  # (2, K, P, nu)
    np.testing.assert_array_equal(cand[:, 0], planner.plan.knots)
    noise = cand[0, 1:] - mid
    std = noise.reshape(-1, planner.nu).std(axis=0)
    np.testing.assert_allclose(std, 0.2 * planner.ctrl_half_range, rtol=0.06)
    top = cand[1, 1:]
    assert (top <= planner.ctrl_high + 1e-12).all() and (top >= planner.ctrl_low - 1e-12).all()
    at_bound = np.isclose(top, planner.ctrl_high).mean()
    assert 0.45 < at_bound < 0.55  # half the draws clamp at the upper bound
    planner.close()


def test_token_flip_probability():
    rng = np.random.default_rng(0)
    p, c, k, m = 0.3, 8, 20000, 5
    nominal = np.array([[1, 2, 3, 4, 5]])
    cand = sample_tokens(nominal, k, p, c, rng)
    np.testing.assert_array_equal(cand[0, 0], nominal[0])
    differ = (cand[0, 1:] != nominal[0]).mean(axis=0)  # per position
    expected = p * (c - 1) / c  # a replacement draws the old code with probability 1 / c
    sd = np.sqrt(expected * (1 - expected) / (k - 1))
    assert np.all(np.abs(differ - expected) < 5 * sd), (differ, expected)
    codes = cand[0, 1:][cand[0, 1:] != nominal[0]]
    counts = np.bincount(codes, minlength=c)
    assert counts.min() > 0  # every code drawn


def test_theta_is_reset_for_changed_tokens(tokenizer):
    planner = LatentSampling(LatentSamplingConfig(**FAST, sigma=0.05), tokenizer=tokenizer)
    k = 4000
    nominal = np.full((1, planner.theta.p, J.NUM_JOINTS), 0.3)
    changed = np.zeros((1, k), dtype=bool)
    changed[0, k // 2:] = True
    theta = planner.sample_theta(nominal, changed)
    np.testing.assert_array_equal(theta[0, 0], nominal[0])
    std = planner.theta_std
    kept, redrawn = theta[0, 1 : k // 2], theta[0, k // 2 :]
    np.testing.assert_allclose(kept.mean(axis=(0, 1)), 0.3, atol=4 * std.max() / np.sqrt(k // 2))
    np.testing.assert_allclose(redrawn.mean(axis=(0, 1)), 0.0, atol=4 * std.max() / np.sqrt(k // 2))
    np.testing.assert_allclose(redrawn.std(axis=(0, 1)), std, rtol=0.05)
    planner.close()


def test_decode_once_per_distinct_sequence(env, tokenizer, monkeypatch):
    planner = LatentSampling(LatentSamplingConfig(**dict(FAST, num_samples=30, horizon=0.04), flip_prob=0.15),
                             tokenizer=tokenizer)
    calls = []
    real = planner.tokenizer.decode

    def spy(q, z, start_step=0, num_steps=None):
        calls.append(z.clone())
        return real(q, z, start_step, num_steps)

    monkeypatch.setattr(planner.tokenizer, "decode", spy)
    td = env.reset()
    for _ in range(3):
        calls.clear()
        out = planner(td.clone())
        assert len(calls) <= 1 + (planner.iterations == 1)  # the first call also decodes the initial plan
        batch = calls[-1]
        assert len(torch.unique(batch, dim=0)) == len(batch)  # no sequence twice
        cand = planner.last_controls  # (1, K, H, nu)
        assert cand.shape[1] == 30
        td = env.step(out)["next"]


def test_candidates_with_the_plans_tokens_reuse_its_decode(env, tokenizer):
    planner = LatentSampling(LatentSamplingConfig(**dict(FAST, num_samples=20), flip_prob=0.0), tokenizer=tokenizer)
    td = env.reset()
    out = planner(td.clone())  # start (1 decode) + iteration: no flips, all candidates are the plan: no decode
    assert planner.decode_calls == 1
    td = env.step(out)["next"]
    planner(td.clone())
    assert planner.decode_calls == 1
    planner.close()


def _tokenizer_with(**overrides):
    return VQACETokenizer(VQACEConfig.small(**overrides)).eval()


def test_tokenizer_with_other_joints_is_refused():
    names = list(J.JOINT_NAMES)
    names[0], names[1] = names[1], names[0]
    with pytest.raises(CompatibilityError, match="tokenizer .*joint names"):
        LatentSampling(LatentSamplingConfig(**FAST), tokenizer=_tokenizer_with(joint_names=names))


def test_tokenizer_with_other_fps_is_refused():
    with pytest.raises(CompatibilityError, match="fps 50.0 does not match the tokenizer's 30.0"):
        LatentSampling(LatentSamplingConfig(**FAST), tokenizer=_tokenizer_with(fps=30.0))


def test_tokenizer_from_a_folder(tmp_path, env, tokenizer):
    tokenizer.save_pretrained(tmp_path / "tok")
    planner = LatentSampling(LatentSamplingConfig(**FAST, tokenizer=str(tmp_path / "tok")))
    out = planner(env.reset())
    assert out[K.MPC_TOKENS].shape == (1, tokenizer.config.num_tokens)
    planner.close()


@pytest.mark.parametrize("overrides,time_shift", [
    (dict(quantizer="vae", latent_dim=6), "slide"),
    (dict(conditional=False), "slide"),
    (dict(encoder_causal=True), "slide"),
    ({}, "reanchor"),
])
def test_ablations_and_time_shifts_run(env, overrides, time_shift):
    planner = LatentSampling(LatentSamplingConfig(**dict(FAST, num_samples=3), time_shift=time_shift),
                             tokenizer=_tokenizer_with(**overrides))
    td = env.reset()
    for _ in range(11):  # past one token period (10 steps)
        out = planner(td.clone())
        assert np.isfinite(out[K.ACTION].numpy()).all()
        td = env.step(out)["next"]
    key = K.MPC_LATENTS if overrides.get("quantizer") == "vae" else K.MPC_TOKENS
    assert key in out.keys(include_nested=True)
    planner.close()


def test_planning_model_with_its_own_timestep(env):
    import inspect

    from vqace.envs.base import HandEnv

    if "timestep" not in inspect.signature(HandEnv.__init__).parameters:
        pytest.skip("this checkout's envs take no timestep option yet")
    planner = PredictiveSampling(PredictiveSamplingConfig(**FAST, planning_timestep=0.01))
    assert planner.env.model.opt.timestep == 0.01 and planner.env.frame_skip == 2
    out = planner(env.reset())  # the 2 ms env's state row plans on the 10 ms model
    assert np.isfinite(out[K.ACTION].numpy()).all()
    planner.close()
