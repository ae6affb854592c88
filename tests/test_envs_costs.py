"""Task costs as MuJoCo MPC writes them (``sum_i w_i n_i(r_i)``): the norms and every task's terms against slow
references (scalar loops, residuals from MuJoCo's own functions on one MjData), and per-instance weights."""

from __future__ import annotations

import vqace.envs  # noqa: F401  (isort: skip) loads triton before MuJoCo's OSMesa; see vqace/envs/__init__.py

import math

import mujoco
import numpy as np
import pytest
import torch

from vqace import keys as K
from vqace.envs import arm, make_env
from vqace.envs.base import Physics
from vqace.envs.costs import NORMS, CostTerm, apply_norm
from vqace.envs.registry import TASKS
from vqace.errors import InputError
from vqace.hand import joints as J


def _norm_reference(norm: str, r: np.ndarray, params) -> float:
    """MJPC's mjpc/norm.cc, one residual vector, Python scalars."""
    r = [float(x) for x in r]
    p = params[0] if params else 0.0
    q = params[1] if len(params) > 1 else 0.0
    c = sum(x * x for x in r)
    if norm == "quadratic":
        return 0.5 * c
    if norm == "l22":
        return (c ** (q / 2) + p**q) ** (1 / q) - p
    if norm == "l2":
        return math.sqrt(c + p * p) - p
    if norm == "cosh":
        return sum(p * p * (math.cosh(x / p) - 1) for x in r)
    if norm == "power":
        return sum(abs(x) ** p for x in r)
    if norm == "smooth_abs":
        return sum(math.sqrt(x * x + p * p) - p for x in r)
    if norm == "smooth_abs2":
        return sum((abs(x) ** q + p**q) ** (1 / q) - p for x in r)
    if norm == "rectify":
        return sum(p * math.log(1 + math.exp(x / p)) for x in r)
    raise AssertionError(norm)


@pytest.mark.parametrize("norm", sorted(NORMS))
def test_norms_match_mjpc_formulas(norm):
    rng = np.random.default_rng(0)
    params = {0: (), 1: (0.05,), 2: (0.05, 1.5)}[NORMS[norm][0]]
    r = rng.normal(0, 0.2, size=(4, 5, 3))
    got = apply_norm(norm, r, params)
    assert got.shape == (4, 5)
    for idx in np.ndindex(4, 5):
        assert got[idx] == pytest.approx(_norm_reference(norm, r[idx], params), rel=1e-10, abs=1e-12)
    if norm not in ("power", "rectify"):  # smooth at zero (q = 2): no first-order price on a small motion
        eps = 1e-4
        smooth = {0: (), 1: (0.05,), 2: (0.05, 2.0)}[NORMS[norm][0]]
        assert apply_norm(norm, np.full((1, 3), eps), smooth)[0] < 0.01 * eps


def test_cost_term_checks_its_norm():
    with pytest.raises(ValueError, match="unknown norm"):
        CostTerm("x", "huber", 1.0)
    with pytest.raises(ValueError, match="parameters"):
        CostTerm("x", "l2", 1.0, ())


def _quat_err(qa, qb):
    out = np.zeros(3)
    mujoco.mju_subQuat(out, np.asarray(qa, float), np.asarray(qb, float))
    return out


def _reference_residuals(env, d: mujoco.MjData, goal: np.ndarray) -> dict[str, np.ndarray]:
    """Each task's residuals from MuJoCo's own quantities (mj_forward on one MjData), written out per task."""
    m = env.model
    body = m.body(env.OBJECT_BODY).id
    pos = d.xpos[body].copy()
    quat = d.xquat[body].copy()
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)  # (angular, linear), world frame
    lin = vel[3:]
    q_act = np.array([d.qpos[m.jnt_qposadr[m.actuator_trnid[i, 0]]] for i in range(m.nu)])
    qd_act = np.array([d.qvel[m.jnt_dofadr[m.actuator_trnid[i, 0]]] for i in range(m.nu)])
    effort = d.actuator_force / m.actuator_gainprm[:, 0]
    if env.NAME == "ball_rolling":
        return {"position": pos - goal[:3], "orientation": _quat_err(goal[3:7], quat), "ball_velocity": lin,
                "effort": effort, "posture": q_act - env.q_neutral, "joint_velocity": qd_act}
    if env.NAME == "cube_reorientation":
        return {"position": pos - env.rest_position, "orientation": _quat_err(goal, quat), "cube_velocity": lin,
                "effort": effort, "posture": q_act - env.q_rest, "joint_velocity": qd_act}
    grasp = d.site_xpos[m.site(arm.GRASP_SITE).id]
    points = [grasp] + [d.xpos[m.body(b).id] for b in arm.CONTACT_BODIES]
    careful = np.array([math.log10(1 + arm.CAREFUL_STIFFNESS * max(0.0, arm.TABLE_TOP_Z + 0.005 - p[2]))
                        for p in points])
    if env.NAME == "object_picking":
        from vqace.envs.tasks.object_picking import BRING_POINTS

        mat, gmat = d.xmat[body].reshape(3, 3), np.zeros(9)
        mujoco.mju_quat2Mat(gmat, goal[3:7])
        ends = [pos + s * BRING_POINTS * mat[:, 0] for s in (1, -1)]
        tends = [goal[:3] + s * BRING_POINTS * gmat.reshape(3, 3)[:, 0] for s in (1, -1)]
        same = [np.linalg.norm(ends[0] - tends[0]), np.linalg.norm(ends[1] - tends[1])]
        swap = [np.linalg.norm(ends[0] - tends[1]), np.linalg.norm(ends[1] - tends[0])]
        bring = np.array(same if sum(same) <= sum(swap) else swap)
        return {"reach": grasp - pos, "bring": bring, "careful": careful}
    if env.NAME == "cube_stacking":
        stacked = np.array([d.qpos[a] for a in env.base_qadr[:2]] + [arm.TABLE_TOP_Z + 2 * 0.035 + 0.025])
        return {"reach": grasp - pos, "place": pos - stacked, "careful": careful}
    raise AssertionError(env.NAME)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_cost_terms_equal_the_formula_per_term(task):
    """For random states, every observed term equals weight-free ``norm(residual)`` computed the slow way, and the
    cost is the weighted sum."""
    env = make_env(task, num_envs=1, seed=1)
    env.reset()
    rng = np.random.default_rng(2)
    m = env.model
    d = mujoco.MjData(m)
    for trial in range(4):
        if trial:
            if bool(env.rand_step()["next"][K.DONE].any()):
                env.reset()
        d.qpos[:] = env.qpos[0]
        d.qvel[:] = env.qvel[0] + rng.normal(0, 0.05, m.nv)
        d.ctrl[:] = env.ctrl[0]
        mujoco.mj_forward(m, d)
        phys = Physics(d.qpos[None].copy(), d.qvel[None].copy(), d.ctrl[None].copy(), d.sensordata[None].copy())
        terms = env.cost_terms(phys, env.goal[:1])
        ref = _reference_residuals(env, d, env.goal[0])
        assert set(terms) == {t.name for t in env.COST_TERMS} == set(ref)
        total = 0.0
        for t in env.COST_TERMS:
            assert ref[t.name].shape == (t.dim,)
            expected = _norm_reference(t.norm, ref[t.name], t.params)
            assert terms[t.name][0] == pytest.approx(expected, rel=1e-7, abs=1e-9), t.name
            total += env.cost_weights[t.name] * expected
        assert env.total_cost(terms)[0] == pytest.approx(total, rel=1e-7, abs=1e-9)
    env.close()


def test_weights_are_per_instance_and_checked():
    base = make_env("ball_rolling", num_envs=1, seed=0)
    heavy = make_env("ball_rolling", num_envs=1, seed=0, cost_weights={"orientation": 30.0, "effort": 0})
    assert base.cost_weights["orientation"] == 3.0 and heavy.cost_weights["orientation"] == 30.0
    assert heavy.cost_weights["effort"] == 0.0 and heavy.cost_weights["position"] == base.cost_weights["position"]
    assert type(heavy).COST_TERMS[1].weight == 3.0  # the class defaults are untouched
    a = torch.as_tensor(base.u_neutral, dtype=torch.float32)[None]
    tb, th = base.reset(), heavy.reset()
    for _ in range(10):
        tb = base.step(tb.set(K.ACTION, a))["next"]
        th = heavy.step(th.set(K.ACTION, a))["next"]
    torch.testing.assert_close(tb[K.COST_TERMS, "orientation"], th[K.COST_TERMS, "orientation"])
    expected = sum(heavy.cost_weights[n] * th[K.COST_TERMS, n] for n in heavy.cost_weights)
    torch.testing.assert_close(th[K.COST], expected, rtol=1e-5, atol=1e-6)
    assert float(th[K.COST]) > float(tb[K.COST])
    with pytest.raises(InputError, match="ball_rolling has no cost term 'spin'"):
        make_env("ball_rolling", cost_weights={"spin": 1.0})
    with pytest.raises(InputError, match="'position' must be finite and >= 0"):
        make_env("ball_rolling", cost_weights={"position": -1.0})


def test_observed_terms_follow_cost_terms():
    for task in TASKS:
        cls = __import__("vqace.envs.registry", fromlist=["task_class"]).task_class(task)
        names = [t.name for t in cls.COST_TERMS]
        assert len(names) == len(set(names)) and names
        assert cls.NAME == task  # the class takes its name from the registry


def test_random_shooting_can_beat_holding_still_on_ball_rolling():
    """The measured defect: with unsquared regularisers no perturbed candidate of an MJPC-like loop ever beat the
    nominal. Now, at the default weights, N = 16 candidates around holding still (sigma 0.1 of half the ctrl range,
    zero-order knots), 1 s horizon, over a few iterations: perturbed candidates do win (a measurement of the cost's
    shape, not of a planner)."""
    from vqace.envs.evaluator import OpenLoopEvaluator

    env = make_env("ball_rolling", num_envs=1, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    h, n, iters = 50, 16, 4
    half = 0.5 * (env.ctrl_high - env.ctrl_low)
    nominal = np.repeat(env.ctrl[0][None], h, axis=0)
    wins = 0
    with OpenLoopEvaluator(env, nthread=1) as ev:
        for _ in range(iters):
            knots = rng.normal(0, 0.1, size=(n, 5, env.nu)) * half
            knots[0] = 0.0  # candidate 0: the nominal
            noise = np.repeat(knots, h // 5, axis=1)
            cand = np.clip(nominal[None] + noise, env.ctrl_low, env.ctrl_high)
            out = ev.evaluate(env.get_state(), cand)
            total = out.costs.sum(axis=1)
            best = int(np.argmin(total))
            wins += best != 0
            nominal = cand[best]
    assert wins >= 1, "no perturbed candidate beat holding still"
