"""Keyvector retargeting: numpy kinematics against MuJoCo, recovery of known motion, the whole-trajectory solver
against a slow scipy reference of the same objective on the real glove recordings, and semantics on real data."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from vqace.data.handkin import HandKinematics
from vqace.data.retarget import KEYVECTOR_NAMES, NUM_KEYVECTORS, Retargeter, RetargetResult, huber
from vqace.errors import InputError
from vqace.hand import joints as J
from vqace.hand.model import fingertip_positions, load_hand_model, load_mjcf


@pytest.fixture(scope="module")
def p0_model(p0_xml):
    return load_mjcf(p0_xml)


@pytest.fixture(scope="module")
def own_model():
    return load_hand_model()


def _random_c(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(J.CTRL_LOW, J.CTRL_HIGH, size=(n, J.NUM_JOINTS))


@pytest.mark.parametrize("which", ["own", "p0"])
def test_fk_matches_mujoco(which, request):
    model = request.getfixturevalue("own_model" if which == "own" else "p0_model")
    kin = HandKinematics(model)
    c = _random_c(200, seed=1)
    data = mujoco.MjData(model)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, J.PALM_BODY)
    ref = []
    for ci in c:
        world = fingertip_positions(model, data, ci)
        ref.append((world - data.xpos[palm]) @ data.xmat[palm].reshape(3, 3))  # palm frame
    np.testing.assert_allclose(kin.fingertips(c), np.array(ref), rtol=0, atol=1e-9)


def test_fk_jacobian_matches_finite_differences(p0_model):
    kin = HandKinematics(p0_model)
    c = _random_c(50, seed=2)
    _, jac = kin.fingertips(c, jacobian=True)
    eps = 1e-6
    for j in range(J.NUM_JOINTS):
        cp, cm = c.copy(), c.copy()
        cp[:, j] += eps
        cm[:, j] -= eps
        fd = (kin.fingertips(cp) - kin.fingertips(cm)) / (2 * eps)
        np.testing.assert_allclose(jac[..., j], fd, rtol=0, atol=1e-8)


def _human_from_robot(rt: Retargeter, q: np.ndarray, scale: float, seed: int = 0) -> np.ndarray:
    """Synthetic 'human' keypoints (T, 21, 3): the robot's own points at q, shrunk by 1/scale, moved rigidly."""
    from scipy.spatial.transform import Rotation

    kin = rt.kin
    T = q.shape[0]
    tips = kin.fingertips(q)
    kp = np.zeros((T, 21, 3))
    middle = J.FINGERS.index("middle")
    kp[:, 0] = kin.bases[middle] - 0.09 * rt.robot_frame[:, 1]  # a wrist behind the middle MCP, along "forward"
    kp[:, 1] = kin.bases[0]
    for f, mcp in zip(range(1, 5), (5, 9, 13, 17)):
        pts = kin.group_points[f]  # MCP, PIP, DIP anchors and tip at q = 0: rigid lengths for the scale
        kp[:, mcp : mcp + 3] = pts[:3]
    for f, tip in enumerate((4, 8, 12, 16, 20)):
        kp[:, tip] = tips[:, f]
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.03, (T, 3)), axis=0)).as_matrix()
    shift = np.cumsum(rng.normal(0, 0.002, (T, 3)), axis=0)
    return np.einsum("tij,tkj->tki", rot, kp / scale) + shift[:, None]


def _smooth_q(T: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, T / 50.0, T)[:, None]
    freq, phase = rng.uniform(0.3, 1.2, J.NUM_JOINTS), rng.uniform(0, 2 * np.pi, J.NUM_JOINTS)
    mid, half = (J.CTRL_LOW + J.CTRL_HIGH) / 2, (J.CTRL_HIGH - J.CTRL_LOW) / 2
    return mid + 0.9 * half * np.sin(2 * np.pi * freq * t + phase)


def test_recovers_known_motion_through_rigid_motion_and_scale(own_model):
    """Keypoints made from the robot's own FK at known q (then moved and scaled) are fitted exactly (keyvectors
    alone: the synthetic keypoints carry tips only, their PIP points stay at q = 0, so no split term)."""
    q_true = _smooth_q(400, seed=3)
    rt = Retargeter(own_model, scale=1.25, smooth_weight=0.0, angle_weight=0.0)
    kp = _human_from_robot(rt, q_true, 1.25, seed=4)
    res = rt.retarget(kp)
    assert isinstance(res, RetargetResult)
    assert res.q.shape == (400, 11) and res.per_frame_err_mm.shape == (400,)
    assert res.err_mean_mm < 0.01 and res.err_max_mm < 0.5
    assert np.all(res.q >= J.CTRL_LOW - 1e-12) and np.all(res.q <= J.CTRL_HIGH + 1e-12)
    # the fingers' tips fix their two joints; the thumb tip alone can have two exact solutions, so check its tip
    np.testing.assert_allclose(res.q[:, 3:], q_true[:, 3:], atol=2e-3)
    tips = rt.kin.fingertips(res.q)[:, 0]
    np.testing.assert_allclose(tips, rt.kin.fingertips(q_true)[:, 0], atol=5e-4)


def test_scale_calibration_from_hand_size(own_model):
    rt = Retargeter(own_model)
    q = _smooth_q(100, seed=5)
    q[:] = 0.0  # straight fingers: the synthetic bone lengths equal the robot's at q = 0
    kp = _human_from_robot(rt, q, 1.4, seed=6)
    assert rt.calibrate_scale(kp) == pytest.approx(1.4, rel=1e-9)
    assert rt.retarget(kp).scale == pytest.approx(1.4, rel=1e-9)
    assert Retargeter(own_model, scale=0.9).retarget(kp).scale == 0.9


def test_default_smoothing_stays_accurate_and_damps_noise(own_model):
    q_true = _smooth_q(300, seed=7)
    rt0 = Retargeter(own_model, scale=1.0, smooth_weight=0.0, angle_weight=0.0)  # tips only: no split term
    kp = _human_from_robot(rt0, q_true, 1.0, seed=8)
    kp += np.random.default_rng(9).normal(0, 0.002, kp.shape)  # 2 mm tracking noise
    raw = rt0.retarget(kp)
    smooth = Retargeter(own_model, scale=1.0, angle_weight=0.0).retarget(kp)  # the default smoothing
    jerk = lambda q: np.abs(np.diff(q[:, 3:], n=2, axis=0)).mean()  # noqa: E731  (frame-to-frame noise)
    assert jerk(smooth.q) < 0.7 * jerk(raw.q)
    assert smooth.err_mean_mm < raw.err_mean_mm + 2.0


def test_objective_and_errors_are_consistent(own_model):
    rt = Retargeter(own_model, scale=1.1)
    kp = _human_from_robot(rt, _smooth_q(60, seed=10), 1.3, seed=11)
    res = rt.retarget(kp)
    targets, angles = rt.target_vectors(kp, res.scale), rt.target_angles(kp)
    n = np.linalg.norm(targets - rt.robot_vectors(res.q), axis=-1)
    f = np.sum(rt.weights * huber(n, rt.huber_delta)) + rt.smooth_weight * np.sum(np.diff(res.q, axis=0) ** 2)
    pairs, qh = _split_pairs(angles)
    assert len(pairs) == 4 and np.isnan(angles[:, :3]).all()  # index .. pinky; none for the thumb
    f_split = sum(np.sum(((res.q[:, a] - res.q[:, b]) - (qh[:, a] - qh[:, b])) ** 2) for a, b in pairs)
    f += rt.angle_weight * f_split
    assert res.objective == pytest.approx(f, rel=1e-9)
    assert rt.objective(res.q, targets, angles) == pytest.approx(f, rel=1e-9)
    assert rt.objective(res.q, targets) == pytest.approx(f - rt.angle_weight * f_split, rel=1e-9)
    np.testing.assert_allclose(res.per_frame_err_mm, 1000 * n.mean(axis=1))
    assert res.err_max_mm == pytest.approx(1000 * n.max())
    assert res.err_mean_mm == pytest.approx(1000 * n.mean())


def test_very_short_recordings(own_model):
    rt = Retargeter(own_model, scale=1.0, smooth_weight=0.0, angle_weight=0.0)
    kp = _human_from_robot(rt, _smooth_q(3, seed=12), 1.0, seed=13)
    for T in (1, 2, 3):
        res = rt.retarget(kp[:T])
        assert res.q.shape == (T, 11) and res.err_mean_mm < 0.05


def test_huber():
    n = np.array([0.0, 0.01, 0.02, 0.05])
    np.testing.assert_allclose(huber(n, 0.02), [0.0, 0.5e-4, 2e-4, 0.02 * (0.05 - 0.01)])


def test_bad_input_raises_input_error(own_model):
    rt = Retargeter(own_model)
    with pytest.raises(InputError, match=r"^keypoints: expected shape"):
        rt.retarget(np.zeros((10, 20, 3)))
    kp = np.random.default_rng(0).normal(size=(5, 21, 3))
    kp[3, 2, 1] = np.nan
    with pytest.raises(InputError, match=r"^keypoints: non-finite values in 1 frame\(s\), first at frame 3"):
        rt.retarget(kp)
    kp[3, 2, 1] = 0.0
    kp[1] = 0.0  # all keypoints on one point: no hand frame
    with pytest.raises(InputError, match=r"^keypoints: frame 1: wrist and MCPs are degenerate"):
        rt.retarget(kp)
    with pytest.raises(InputError, match=r"^weights: expected 13"):
        Retargeter(own_model, weights=[1.0, 2.0])
    with pytest.raises(InputError, match=r"^weights: unknown keyvector names \['palm->elbow'\]"):
        Retargeter(own_model, weights={"palm->elbow": 1.0})
    with pytest.raises(InputError, match=r"^scale: must be a positive number"):
        Retargeter(own_model, scale=-1.0)
    assert len(KEYVECTOR_NAMES) == NUM_KEYVECTORS == 13


def test_model_without_the_names_is_refused():
    bare = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body name='palm'/></worldbody></mujoco>")
    with pytest.raises(InputError, match="missing actuators root2thumb_base"):
        Retargeter(bare)


# ---------------------------------------------------------------------------------------------- slow reference solve
def reference_solve(
    rt: Retargeter, targets: np.ndarray, q0: np.ndarray, angles: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """The same total objective minimised by scipy ``least_squares`` (trust-region reflective with bounds) to tight
    tolerance: one residual per keyvector norm with a per-residual Huber loss (a callable loss), one per
    smoothness component; the Jacobian is sparse, from the numpy kinematics (checked against MuJoCo and finite
    differences above). Nothing of the Retargeter's solver (IRLS, banded Gauss-Newton, projection, line search,
    initialisation) is used.

    Args:
        targets: (T, 13, 3); q0: (T, 11) start.

    Returns:
        q (T, 11) and the objective value (scipy's cost, i.e. computed independently of Retargeter.objective).
    """
    from scipy.optimize import least_squares
    from scipy.sparse import csr_matrix

    from vqace.data.retarget import _SIGN, _TIP_SIGN

    T, nj, nk = targets.shape[0], J.NUM_JOINTS, NUM_KEYVECTORS
    w, delta, ws = rt.weights, rt.huber_delta, rt.smooth_weight
    n_kv, n_sm = T * nk, (T - 1) * nj
    pairs, qh = _split_pairs(angles)
    # the split term rides on the smoothness rows' quadratic loss: residual c d with ws c^2 = w_a
    assert ws > 0 or not pairs
    c_split = np.sqrt(rt.angle_weight / ws) if pairs else 0.0
    n_sp = T * len(pairs)

    def robot(q, jac=False):
        out = rt.kin.fingertips(q, jacobian=jac)
        tips, tj = out if jac else (out, None)
        v = np.einsum("kp,tpd->tkd", _TIP_SIGN, tips) + _SIGN[:, 0, None] * rt.robot_palm
        return v, (np.einsum("kp,tpdj->tkdj", _TIP_SIGN, tj) if jac else None)

    def residuals(x):
        q = x.reshape(T, nj)
        v, _ = robot(q)
        split = [c_split * ((q[:, a] - q[:, b]) - (qh[:, a] - qh[:, b])) for a, b in pairs]
        return np.concatenate([np.linalg.norm(targets - v, axis=-1).reshape(-1), np.diff(q, axis=0).reshape(-1),
                               *split])  # fmt: skip

    rows_kv = np.repeat(np.arange(n_kv), nj)
    cols_kv = (np.arange(T)[:, None, None] * nj + np.arange(nj)[None, None, :]).repeat(nk, axis=1).reshape(-1)
    rows_sm = n_kv + np.repeat(np.arange(n_sm), 2)
    cols_sm = np.stack([np.arange(n_sm), np.arange(n_sm) + nj], axis=1).reshape(-1)
    vals_sm = np.tile([-1.0, 1.0], n_sm)
    rows_sp = n_kv + n_sm + np.repeat(np.arange(n_sp), 2)
    cols_sp = np.concatenate([np.stack([np.arange(T) * nj + a, np.arange(T) * nj + b], 1).reshape(-1) for a, b in pairs]
                             or [np.zeros(0, dtype=int)])  # fmt: skip
    vals_sp = np.tile([c_split, -c_split], n_sp)
    rows_sm, cols_sm, vals_sm = (np.concatenate([rows_sm, rows_sp]), np.concatenate([cols_sm, cols_sp]),
                                 np.concatenate([vals_sm, vals_sp]))  # fmt: skip

    def jacobian(x):
        q = x.reshape(T, nj)
        v, jv = robot(q, jac=True)
        r = targets - v
        n = np.maximum(np.linalg.norm(r, axis=-1, keepdims=True), 1e-12)
        vals = -np.einsum("tkd,tkdj->tkj", r / n, jv).reshape(-1)
        return csr_matrix((np.concatenate([vals, vals_sm]), (np.concatenate([rows_kv, rows_sm]),
                          np.concatenate([cols_kv, cols_sm]))), shape=(n_kv + n_sm + n_sp, T * nj))  # fmt: skip

    wk = np.tile(w, T)

    def loss(z):
        out = np.empty((3, z.size))
        zk, zs = z[:n_kv], z[n_kv:]
        nrm = np.sqrt(zk)
        inside = nrm <= delta
        # rho(z) = 2 w huber(sqrt z), so that scipy's cost 0.5 * sum rho = sum w huber(norm)
        out[0, :n_kv] = 2 * wk * np.where(inside, 0.5 * zk, delta * (nrm - 0.5 * delta))
        out[1, :n_kv] = 2 * wk * np.where(inside, 0.5, 0.5 * delta / np.maximum(nrm, 1e-12))
        out[2, :n_kv] = 2 * wk * np.where(inside, 0.0, -0.25 * delta / np.maximum(nrm, 1e-12) ** 3)
        out[0, n_kv:] = 2 * ws * zs
        out[1, n_kv:] = 2 * ws
        out[2, n_kv:] = 0.0
        return out

    lo, hi = np.tile(rt.low, T), np.tile(rt.high, T)
    x0 = np.clip(q0.reshape(-1), lo + 1e-9, hi - 1e-9)
    sol = least_squares(residuals, x0, jac=jacobian, bounds=(lo, hi), loss=loss, method="trf", x_scale="jac",
                        ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=500)  # fmt: skip
    return sol.x.reshape(T, nj), float(sol.cost)


def _split_pairs(angles: np.ndarray | None) -> tuple[list[tuple[int, int]], np.ndarray]:
    """(pp, mp) actuator pairs of the split term and the human values (T, 11), written out from the docs."""
    if angles is None:
        return [], np.zeros((0, J.NUM_JOINTS))
    pairs = [(J.JOINT_NAMES.index(f"root2{f}_pp"), J.JOINT_NAMES.index(f"{f}_pp2mp")) for f in J.FINGERS[1:]]
    return [(a, b) for a, b in pairs if np.isfinite(angles[:, [a, b]]).all()], np.nan_to_num(angles)


def reference_lbfgsb(
    rt: Retargeter, targets: np.ndarray, q0: np.ndarray, angles: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """The same total objective minimised by scipy's L-BFGS-B (bounds) to machine-precision tolerance, with the
    exact gradient of the objective (chain rule through the numpy kinematics). Converges in a few seconds on a
    couple of hundred frames, unlike ``least_squares`` with an iterative trust-region solver.

    Returns:
        q (T, 11) and the objective value (computed here, independently of Retargeter.objective).
    """
    from scipy.optimize import minimize

    from vqace.data.retarget import _SIGN, _TIP_SIGN

    T, nj = targets.shape[0], J.NUM_JOINTS
    w, delta, ws = rt.weights, rt.huber_delta, rt.smooth_weight
    pairs, qh = _split_pairs(angles)

    def fun(x):
        q = x.reshape(T, nj)
        tips, tj = rt.kin.fingertips(q, jacobian=True)
        v = np.einsum("kp,tpd->tkd", _TIP_SIGN, tips) + _SIGN[:, 0, None] * rt.robot_palm
        jv = np.einsum("kp,tpdj->tkdj", _TIP_SIGN, tj)
        r = targets - v
        n = np.linalg.norm(r, axis=-1)
        dq = np.diff(q, axis=0)
        f = np.sum(w * np.where(n <= delta, 0.5 * n**2, delta * (n - 0.5 * delta))) + ws * np.sum(dq**2)
        drho = w * np.minimum(n, delta) / np.maximum(n, 1e-12)  # w * huber'(n) / n
        g = -np.einsum("tk,tkd,tkdj->tj", drho, r, jv)
        g[:-1] -= 2 * ws * dq
        g[1:] += 2 * ws * dq
        for a, b in pairs:  # the split term: w_a ((q_a - q_b) - (qh_a - qh_b))^2
            d = (q[:, a] - q[:, b]) - (qh[:, a] - qh[:, b])
            f += rt.angle_weight * np.sum(d**2)
            g[:, a] += 2 * rt.angle_weight * d
            g[:, b] -= 2 * rt.angle_weight * d
        return f, g.reshape(-1)

    bounds = list(zip(np.tile(rt.low, T), np.tile(rt.high, T)))
    sol = minimize(fun, np.clip(q0, rt.low, rt.high).reshape(-1), jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 20000, "maxfun": 40000, "ftol": 1e-15, "gtol": 1e-12, "maxcor": 30})  # fmt: skip
    return sol.x.reshape(T, nj), float(sol.fun)


def _leap(glove_dir, name: str, fps: float = 50.0) -> np.ndarray:
    """A real Leap Motion recording as the converter feeds it to the retargeter (resampled to ``fps``)."""
    bvh = pytest.importorskip("vqace.data.bvh", reason="vqace.data.bvh (the BVH reader) is not in the tree yet")
    from vqace.data.resample import resample_keypoints

    rec = bvh.read_bvh(glove_dir / "leapmotion_jaanga" / f"{name}.bvh")
    return resample_keypoints(rec.keypoints, rec.times, fps)


def _check_against_reference(rt: Retargeter, kp: np.ndarray, solvers=(reference_lbfgsb,)) -> tuple[float, float]:
    """Our objective and the best reference objective (each solver from a neutral pose and from our answer)."""
    res = rt.retarget(kp)
    targets, angles = rt.target_vectors(kp, res.scale), rt.target_angles(kp)
    assert rt.objective(res.q, targets, angles) == pytest.approx(res.objective, rel=1e-9)
    neutral = np.tile(0.5 * (rt.low + rt.high), (kp.shape[0], 1))
    best = min(solve(rt, targets, q0, angles)[1] for solve in solvers for q0 in (neutral, res.q))
    return res.objective, best


def test_real_recording_slice_matches_the_reference_solve(glove_dir, own_model):
    """Default-run check on a slice of the shortest real file (a full open-clench-open cycle): our objective is
    within 2% of scipy's tight solve of the same objective (L-BFGS-B from two starts)."""
    kp = _leap(glove_dir, "clenching")[:120]
    ours, ref = _check_against_reference(Retargeter(own_model), kp)
    assert ours <= 1.02 * ref, (ours, ref)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["clenching", "fingers-ok", "thumbelina"])
@pytest.mark.parametrize("which", ["own", "p0"])
def test_real_recordings_match_the_reference_solve(glove_dir, name, which, request):
    model = request.getfixturevalue("own_model" if which == "own" else "p0_model")
    ours, ref = _check_against_reference(Retargeter(model), _leap(glove_dir, name), (reference_lbfgsb, reference_solve))
    assert ours <= 1.02 * ref, (ours, ref)


def test_clenching_sweeps_the_flexion_joints(glove_dir, own_model):
    """A fist clenching: each of index .. pinky curls as far as the human's (summed flexion, the robot's from its
    joints' total bend) and follows it (Pearson r > 0.9)."""
    from vqace.data.retarget import flexion_correlations, human_flexion, robot_flexion

    rt = Retargeter(own_model)
    kp = _leap(glove_dir, "clenching")
    res = rt.retarget(kp)
    human, robot = human_flexion(kp), robot_flexion(res.q)
    corr = flexion_correlations(human, robot)
    ratio = np.ptp(robot, axis=0) / np.ptp(human, axis=0)
    for f, finger in enumerate(J.FINGERS[1:], start=1):
        assert corr[finger] > 0.9 and ratio[f] > 0.9, (finger, corr, ratio.round(2))
    # and the error the converter reports is what the result says
    assert 0 < res.err_mean_mm <= res.err_max_mm


def test_p0_and_own_model_retarget_alike(glove_dir, own_model, p0_model):
    """The project's hand copies P0's kinematics, so retargeting to either gives (nearly) the same joints."""
    kp = _leap(glove_dir, "fingers-ok")[:150]
    a, b = Retargeter(own_model).retarget(kp), Retargeter(p0_model).retarget(kp)
    assert a.scale == pytest.approx(b.scale, rel=1e-3)
    assert np.abs(a.q - b.q).mean() < 0.02


def _bench_convert():
    """bench/convert.py as a module (bench/ is not a package)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "bench" / "convert.py"
    spec = importlib.util.spec_from_file_location("vqace_bench_convert", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_reports_single_thread_speed():
    out = _bench_convert().retarget_speed(num_frames=500, repeats=1)
    assert out["num_frames"] == 500 and out["frames_per_s"] > 0 and out["cpu_frames_per_s"] > 0
    assert set(out) >= {"frames_per_s", "cpu_frames_per_s", "iterations", "err_mean_mm", "blas_threads_limited"}


def test_benchmark_flexion_fidelity(glove_dir, tmp_path):
    """bench/convert.py's per-finger fidelity: one r per finger over the clips' frames together, as the converter
    computes it; nulls (and where it looked) without the clips."""
    from vqace.data.convert import ConvertOptions, convert_recording
    from vqace.data.bvh import read_bvh
    from vqace.data.retarget import flexion_correlations, human_flexion, robot_flexion

    bench = _bench_convert()
    (tmp_path / "clips").mkdir()
    for name in ("clenching", "thumbelina"):
        (tmp_path / "clips" / f"{name}.bvh").symlink_to(glove_dir / "leapmotion_jaanga" / f"{name}.bvh")
    out = bench.flexion_fidelity(tmp_path / "clips")
    rt = Retargeter()
    eps = [convert_recording(read_bvh(p), ConvertOptions(), lambda: rt) for p in sorted((tmp_path / "clips").iterdir())]
    ref = flexion_correlations(np.concatenate([human_flexion(e.keypoints) for e in eps]),
                               np.concatenate([robot_flexion(e.q) for e in eps]))  # fmt: skip
    assert out["flexion_clips"] == 2
    for finger in J.FINGERS:
        assert out[f"flexion_corr_{finger}"] == pytest.approx(ref[finger], abs=1e-9)
        assert -1 <= out[f"flexion_corr_{finger}"] <= 1
    missing = bench.flexion_fidelity(tmp_path / "absent")
    assert all(missing[f"flexion_corr_{f}"] is None for f in J.FINGERS) and "absent" in missing["flexion_missing"]


def test_min_marginal_path_is_the_viterbi_path():
    from vqace.data.retarget import _min_marginal_path

    rng = np.random.default_rng(0)
    for T, K in [(1, 3), (2, 3), (7, 4), (50, 3), (333, 5), (1001, 4)]:
        unary, pair = rng.random((T, K)), 2 * rng.random((max(T - 1, 0), K, K))
        cost, back = unary[0].copy(), []  # textbook Viterbi with a loop over frames
        for t in range(1, T):
            c = cost[:, None] + pair[t - 1] + unary[t][None]
            back.append(np.argmin(c, axis=0))
            cost = c.min(axis=0)
        path = [int(np.argmin(cost))]
        for b in reversed(back):
            path.append(int(b[path[-1]]))
        np.testing.assert_array_equal(_min_marginal_path(unary, pair), path[::-1])
