"""Speed of the glove -> dataset path on a 10-minute synthetic recording; prints ONE JSON line.

* ``parse_frames_per_s``: :func:`vqace.data.bvh.read_bvh` (parse + forward kinematics to 21 keypoints), input rows/s.
* ``retarget_frames_per_s``: :meth:`vqace.data.retarget.Retargeter.retarget` on the keypoints resampled to 50 fps
  (the whole-recording solve, scale calibration included), output frames/s.
* ``write_frames_per_s``: :class:`vqace.data.lerobot_writer.DatasetWriter` (lerobot add_frame / save_episode /
  finalize), frames/s.
* ``end_to_end_frames_per_s``: :func:`vqace.data.convert.convert` (what ``vqace-convert-glove`` runs: read,
  resample, retarget, write to a temporary folder, rename), output frames per wall-clock second.
* ``hand_speed_ratio``: the project's hand vs the real Faive P0 model, physics steps/s, from ``bench/hand.py``
  (``--hand-seconds`` simulated seconds per model).
* ``flexion_corr_thumb`` .. ``flexion_corr_pinky``: retargeting fidelity per finger on the 12 real Leap Motion clips
  in ``../shared/data/glove/leapmotion_jaanga`` (:func:`flexion_fidelity`): Pearson r between the human's and the
  robot's summed flexion of the finger; null where the human's varies by less than 1 degree or the clips are absent.

``--retarget-speed`` instead prints only :func:`retarget_speed` (the retargeter on 10 minutes of synthetic 50 fps
keypoints, one BLAS thread: frames/s wall clock and CPU).

Each stage is timed ``--repeats`` times (best kept), with one BLAS thread unless ``OPENBLAS_NUM_THREADS`` is set;
the machine is shared, so ratios within one run are what to compare, and ``cpu_seconds`` shows how much of each
wall time the process actually ran. Usage:
``.venv/bin/python bench/convert.py [--minutes 10] [--repeats 1] [--hand-seconds 20] [--retarget-speed]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

# One BLAS thread (set before numpy loads; export OPENBLAS_NUM_THREADS to override): per-core figures, and on a
# shared 2-core machine extra BLAS threads only fight the other jobs.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from vqace.data.bvh import read_bvh  # noqa: E402
from vqace.data.convert import ConvertOptions, convert  # noqa: E402
from vqace.data.lerobot_writer import DatasetWriter, lerobot_dataset_cls  # noqa: E402
from vqace.data.resample import resample  # noqa: E402
from vqace.data.retarget import Retargeter  # noqa: E402
from vqace.data.synthetic import write_synthetic_bvh  # noqa: E402

FPS = 50
RECORDING_FPS = 60.0


_CPU: dict[str, float] = {}


def _best(fn, repeats: int, name: str) -> tuple[float, object]:
    """Best wall time of ``repeats`` calls; the process CPU time of that call goes to ``_CPU[name]``."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall = time.perf_counter() - t0
        if wall < best:
            best, _CPU[name] = wall, time.process_time() - c0
    return best, out


def _hand_measure(seconds: float) -> dict:
    spec = importlib.util.spec_from_file_location("vqace_bench_hand", REPO / "bench" / "hand.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.measure(seconds=seconds)


def blas_set_threads(n: int) -> list[tuple[object, int]]:
    """Set the thread count of every loaded OpenBLAS (numpy's and scipy's) to n; returns what to restore."""
    import ctypes

    restore = []
    try:
        maps = open("/proc/self/maps").read().split("\n")
    except OSError:
        return restore
    paths = [line.split()[-1] for line in maps if "openblas" in line.lower()]
    libs = sorted({p for p in paths if p.startswith("/")})
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                          ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                          ("openblas_get_num_threads", "openblas_set_num_threads")):  # fmt: skip
            if hasattr(lib, get) and hasattr(lib, set_):
                old = int(getattr(lib, get)())
                getattr(lib, set_)(ctypes.c_int(n))
                restore.append((getattr(lib, set_), old))
                break
    return restore


def retarget_speed(num_frames: int = 30000, repeats: int = 3, model=None) -> dict:
    """Retargeting speed on one thread, on synthetic human-like keypoints at 50 fps (:mod:`vqace.data.synthetic`).

    BLAS is limited to one thread for the measurement (the solver is single-threaded numpy otherwise). Prints
    nothing.

    Returns:
        dict with ``frames_per_s`` (best of ``repeats``, wall clock), ``cpu_frames_per_s`` (process CPU time of the
        same run), ``num_frames``, ``iterations``, ``err_mean_mm``, ``blas_threads_limited``.
    """
    import ctypes

    from vqace.data.bvh import recording_from_bvh
    from vqace.data.synthetic import synthetic_bvh

    fps = 50.0
    rec = recording_from_bvh(synthetic_bvh(seconds=num_frames / fps, fps=fps, seed=0), "synthetic.bvh")
    kp = rec.keypoints[:num_frames]
    rt = Retargeter(model)
    rt.retarget(kp[: min(200, len(kp))])  # build the initialisation grids outside the timing
    restore = blas_set_threads(1)
    try:
        best_wall, best_cpu, res = np.inf, np.inf, None
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            res = rt.retarget(kp)
            best_wall = min(best_wall, time.perf_counter() - w0)
            best_cpu = min(best_cpu, time.process_time() - c0)
    finally:
        for set_, old in restore:
            set_(ctypes.c_int(old))
    return {
        "frames_per_s": kp.shape[0] / best_wall,
        "cpu_frames_per_s": kp.shape[0] / best_cpu,
        "num_frames": int(kp.shape[0]),
        "iterations": int(res.iterations),
        "err_mean_mm": float(res.err_mean_mm),
        "blas_threads_limited": bool(restore),
    }


#: The real clips the per-finger fidelity figures come from (../shared beside the checkout; SOURCES.md there).
JAANGA = Path(os.environ.get("VQACE_SHARED", REPO.parent / "shared")) / "data" / "glove" / "leapmotion_jaanga"


def flexion_fidelity(folder: Path = JAANGA) -> dict:
    """Per-finger retargeting fidelity on real recordings: ``flexion_corr_<finger>``.

    Every ``.bvh`` in ``folder`` (the 12 jaanga Leap Motion clips) goes through the converter's path (read,
    resample to 50 fps, retarget); the Pearson r between the human's summed flexion of a finger (bend angles at its
    joints, from the keypoints) and the robot's (its actuated joints' total bend) is taken over the frames of all
    clips together. None for a finger whose human flexion varies by less than 1 degree, or when the folder is
    absent (then ``flexion_missing`` says where it was looked for).
    """
    from vqace.data.convert import convert_recording
    from vqace.data.retarget import flexion_correlations, human_flexion, robot_flexion
    from vqace.hand import joints as J

    files = sorted(folder.glob("*.bvh")) if folder.is_dir() else []
    if not files:
        return {**{f"flexion_corr_{f}": None for f in J.FINGERS}, "flexion_missing": str(folder)}
    rt = Retargeter()
    human, robot, err = [], [], []
    for path in files:
        ep = convert_recording(read_bvh(path), ConvertOptions(fps=FPS), lambda: rt)
        human.append(human_flexion(ep.keypoints))
        robot.append(robot_flexion(ep.q))
        err.append(ep.info["retarget_err_mean_mm"])
    corr = flexion_correlations(np.concatenate(human), np.concatenate(robot))
    return {**{f"flexion_corr_{f}": r for f, r in corr.items()}, "flexion_clips": len(files),
            "flexion_clips_err_mean_mm": float(np.mean(err))}


def measure(minutes: float = 10.0, repeats: int = 1, hand_seconds: float = 20.0) -> dict:
    """Run the benchmark; returns the figures of the module docstring plus sizes and seconds per stage."""
    import datasets

    datasets.disable_progress_bars()
    logging.getLogger().setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = write_synthetic_bvh(tmp / "ten_minutes.bvh", seconds=minutes * 60.0, fps=RECORDING_FPS, seed=0)
        t_parse, rec = _best(lambda: read_bvh(path), repeats, "parse")
        kp = resample(rec.keypoints, rec.times, FPS)  # (T, 21, 3)
        retargeter = Retargeter()
        t_retarget, result = _best(lambda: retargeter.retarget(kp), repeats, "retarget")

        counter = iter(range(10**6))

        def write():
            with DatasetWriter(tmp / f"ds{next(counter)}", repo_id="local/bench", fps=FPS) as w:
                w.add_episode(result.q, "bench")

        lerobot_dataset_cls()  # import lerobot (seconds, once) outside the timed region
        t_write, _ = _best(write, repeats, "write")
        t_e2e, summary = _best(lambda: convert([path], tmp / f"e2e{next(counter)}", ConvertOptions(fps=FPS)), repeats,
                                 "end_to_end")
        file_mb = path.stat().st_size / 1e6

    out = {
        "parse_frames_per_s": rec.num_frames / t_parse,
        "retarget_frames_per_s": kp.shape[0] / t_retarget,
        "write_frames_per_s": kp.shape[0] / t_write,
        "end_to_end_frames_per_s": summary.frames / t_e2e,
        "hand_speed_ratio": None,
        "recording_minutes": minutes,
        "input_rows": rec.num_frames,
        "output_frames": int(summary.frames),
        "bvh_mb": round(file_mb, 2),
        "seconds": {"parse": t_parse, "retarget": t_retarget, "write": t_write, "end_to_end": t_e2e},
        # process CPU seconds of the same calls: far below the wall time means other users held the CPU
        "cpu_seconds": dict(_CPU),
        "retarget_err_mean_mm": float(result.err_mean_mm),
        "blas_threads": os.environ["OPENBLAS_NUM_THREADS"],
    }
    hand = _hand_measure(hand_seconds)
    out["hand_speed_ratio"] = hand.get("hand_speed_ratio")
    out["hand_steps_per_s"] = hand.get("hand_steps_per_s")
    out["p0_steps_per_s"] = hand.get("p0_steps_per_s")
    if hand.get("p0_missing"):
        out["p0_missing"] = hand["p0_missing"]
    out.update(flexion_fidelity())
    assert np.isfinite(out["end_to_end_frames_per_s"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="length of the synthetic recording")
    p.add_argument("--repeats", type=int, default=1, help="time each stage this many times, keep the best")
    p.add_argument("--hand-seconds", type=float, default=20.0, help="simulated seconds per model in bench/hand.py")
    p.add_argument("--retarget-speed", action="store_true",
                   help="only time the retargeter on 10 minutes of synthetic 50 fps keypoints (retarget_speed)")
    args = p.parse_args()
    figures = retarget_speed() if args.retarget_speed else measure(args.minutes, args.repeats, args.hand_seconds)
    def rounded(v):
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return round(v, 3) if isinstance(v, float) else v

    print(json.dumps(rounded(figures)))


if __name__ == "__main__":
    main()
