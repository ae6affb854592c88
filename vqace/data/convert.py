"""``vqace-convert-glove``: hand recordings (BVH, Leap JSON, keypoint .npz, MCAP, ROS 2 .db3) -> a LeRobot dataset.

Each input file becomes one episode: read (21 MANO keypoints, or joint states), drop samples that repeat the
previous one, resample to ``--fps`` (keypoints interpolated in the wrist frame, the wrist rotation by slerp, never
Euler angles), retarget to the hand's 11 actuated joints (keypoint
inputs only), write with lerobot. Everything is read and retargeted before anything is written; the dataset is
written to a temporary folder beside ``--out`` and renamed at the end, so a failure leaves no output behind.

Python use::

    from vqace.data.convert import ConvertOptions, convert
    summary = convert(["rec.bvh"], "outputs/ds", ConvertOptions(fps=50))
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from vqace.cli import main_wrapper
from vqace.data import lerobot_writer as W
from vqace.data._lerobot import check_lerobot_installed
from vqace.data import mcap_io
from vqace.data.recording import Recording
from vqace.data.rosbag_io import is_bag_folder
from vqace.data.skeletons import ANATOMICAL, CONVENTIONS
from vqace.errors import InputError
from vqace.hand import joints as J

log = logging.getLogger(__name__)

PROG = "vqace-convert-glove"
#: Recording file types, by how the name ends (case-insensitive): BVH, MCAP, Leap Motion JSON (plain or lz-string),
#: keypoint arrays, ROS 2 sqlite3 bags (a bag folder with metadata.yaml is one recording too).
SUFFIXES = (".bvh", ".mcap", ".json", ".json.lz", ".npz", ".db3")
#: The closing summary lists at most this many episodes one by one.
MAX_SUMMARY_EPISODES = 12


@dataclass
class ConvertOptions:
    """Everything the converter can be told (the CLI flags, one field each; see ``--help``)."""

    fps: int = 50
    hand: str | None = None
    units: str | None = None
    convention: str | None = None
    skeleton_map: Path | None = None
    allow_static: bool = False
    scale: float | None = None
    hand_model: Path | None = None
    topic: str = mcap_io.DEFAULT_TOPIC
    jointstate_convention: str = "actuator"
    task: str | None = None
    repo_id: str | None = None
    push_to_hub: bool = False
    export_mcap: Path | None = None
    keypoints: bool = False
    overwrite: bool = False

    def __post_init__(self) -> None:
        self.fps = W.check_fps(self.fps)
        if self.hand not in (None, "right", "left"):
            raise InputError(f"--hand: expected right or left, got {self.hand!r}")
        if self.jointstate_convention not in mcap_io.JOINTSTATE_CONVENTIONS:
            raise InputError(
                f"--jointstate-convention: expected one of {mcap_io.JOINTSTATE_CONVENTIONS}, "
                f"got {self.jointstate_convention!r}"
            )
        if self.scale is not None and not (np.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"--scale: expected a positive number, got {self.scale}")
        if self.task is not None and not self.task.strip():
            raise InputError("--task: must not be empty")
        if self.hand_model is not None:
            self.hand_model = Path(self.hand_model)
        if self.skeleton_map is not None:
            self.skeleton_map = Path(self.skeleton_map)
        if self.export_mcap is not None:
            self.export_mcap = Path(self.export_mcap)


@dataclass
class Episode:
    """One converted input file, before writing.

    Attributes:
        source: the input file.
        task: its task string.
        q: (T, 11) float32 joint positions in actuator space at ``fps``.
        keypoints: (T, 21, 3) float32 resampled keypoints (metres), or None for joint-state inputs.
        rows: number of frames in the input (after the reader dropped any rest row).
        info: per-episode provenance (hand, convention, retarget scale and error, notes) for the record.
        per_frame_err_mm: (T,) keyvector error per frame, or None when not retargeted.
    """

    source: Path
    task: str
    q: np.ndarray
    keypoints: np.ndarray | None
    rows: int
    info: dict[str, Any] = field(default_factory=dict)
    per_frame_err_mm: np.ndarray | None = None


@dataclass
class ConvertSummary:
    """What a conversion wrote (what the CLI prints at the end)."""

    out: Path
    repo_id: str
    fps: int
    episodes: list[Episode]
    export_paths: list[Path] = field(default_factory=list)
    pushed: bool = False

    @property
    def frames(self) -> int:
        return sum(e.q.shape[0] for e in self.episodes)

    @property
    def seconds(self) -> float:
        return sum((e.q.shape[0] - 1) / self.fps for e in self.episodes)

    def retarget_error_mm(self) -> tuple[float, float] | None:
        """Keyvector error over all retargeted frames, or None when nothing was retargeted.

        Returns:
            (mean over frames of the per-frame mean keyvector error, max over frames and keyvectors), millimetres.
        """
        done = [e for e in self.episodes if e.per_frame_err_mm is not None]
        if not done:
            return None
        mean = float(np.concatenate([e.per_frame_err_mm for e in done]).mean())
        return mean, max(float(e.info["retarget_err_max_mm"]) for e in done)

    def flexion_corr(self) -> dict[str, float | None] | None:
        """Retargeting fidelity per finger over all retargeted frames, or None when nothing was retargeted.

        Returns:
            ``{finger: r}``: Pearson r between the human's summed flexion (bend angles at the finger's joints, from
            the keypoints) and the robot's (its actuated joints' total bend), frames of all episodes together;
            None for a finger whose human flexion varies by less than 1 degree
            (:func:`vqace.data.retarget.flexion_correlations`).
        """
        from vqace.data import retarget as R

        done = [e for e in self.episodes if e.per_frame_err_mm is not None and e.keypoints is not None]
        if not done:
            return None
        human = np.concatenate([R.human_flexion(e.keypoints) for e in done])
        robot = np.concatenate([R.robot_flexion(e.q) for e in done])
        return R.flexion_correlations(human, robot)

    def lines(self) -> list[str]:
        """The closing summary, a few lines of text."""
        n = len(self.episodes)
        out = [
            f"{PROG}: wrote {n} episode{'s' if n != 1 else ''}, {self.frames} frames, {self.seconds:.1f} s at "
            f"{self.fps} fps to {self.out} (repo_id {self.repo_id})"
        ]
        err = self.retarget_error_mm()
        if err is not None:
            k = sum(e.per_frame_err_mm is not None for e in self.episodes)
            out.append(f"  retarget error (keyvector): mean {err[0]:.1f} mm, max {err[1]:.1f} mm over {k} retargeted "
                       f"episode(s)")
            corr = self.flexion_corr() or {}
            shown_r = ", ".join(f"{f} {'n/a' if r is None else f'{r:.2f}'}" for f, r in corr.items())
            out.append(f"  flexion fidelity (Pearson r, human vs robot summed flexion per finger): {shown_r}"
                       + (" (n/a: the human finger's flexion varies by less than 1 degree)" if None in corr.values()
                          else ""))  # fmt: skip
        shown = self.episodes if len(self.episodes) <= MAX_SUMMARY_EPISODES else self.episodes[:MAX_SUMMARY_EPISODES]
        for e in shown:
            desc = f"  {e.source.name}: {e.q.shape[0]} frames ({e.rows} input frames), task {e.task!r}"
            if e.per_frame_err_mm is not None:
                desc += (f", scale {e.info['retarget_scale']:.3f}, error mean {e.info['retarget_err_mean_mm']:.1f} / "
                         f"max {e.info['retarget_err_max_mm']:.1f} mm")
            else:
                desc += ", joint states (no retargeting)"
            out.append(desc)
            out.extend(f"    note: {note}" for note in e.info.get("notes", []))
            out.extend(f"    warning: {w}" for w in e.info.get("warnings", []))
        if len(shown) < len(self.episodes):
            out.append(f"  ... and {len(self.episodes) - len(shown)} more episodes (all listed in "
                       f"{self.out / 'meta' / 'vqace.json'})")
        if len(self.export_paths) <= MAX_SUMMARY_EPISODES:
            out.extend(f"  exported MCAP: {p}" for p in self.export_paths)
        else:
            out.append(f"  exported {len(self.export_paths)} MCAP files to {self.export_paths[0].parent}")
        if self.pushed:
            out.append(f"  pushed to https://huggingface.co/datasets/{self.repo_id}")
        return out


def recording_suffix(path: Path) -> str | None:
    """The entry of :data:`SUFFIXES` the file name ends with (the longest), or None."""
    name = path.name.lower()
    matches = [s for s in SUFFIXES if name.endswith(s)]
    return max(matches, key=len) if matches else None


def recording_stem(path: Path) -> str:
    """The file name without its recording suffix (``grab.json.lz`` -> ``grab``; ``Path.stem`` would keep ``.json``)."""
    kind = recording_suffix(path)
    return path.name[: len(path.name) - len(kind)] if kind and len(path.name) > len(kind) else path.stem


def _found_recording(path: Path) -> bool:
    """A file met in a folder search that is a recording: a recording suffix, and for plain ``.json`` a Leap
    recording's keys near the start (so a config or skeleton-map JSON beside the recordings is passed over)."""
    kind = recording_suffix(path)
    if kind != ".json":
        return kind is not None
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError:
        return True  # collect_inputs reports it as unreadable
    if b'"frames"' in head or b'"formatVersion"' in head:
        return True
    log.info("%s: skipped (a .json file that is no Leap Motion recording)", path)
    return False


def collect_inputs(paths: Sequence[str | Path]) -> list[Path]:
    """Expand files and folders (searched recursively for :data:`SUFFIXES`) into a sorted, unique file list.

    A ROS 2 bag folder (``metadata.yaml`` + ``.db3``), given or met in a search, is one recording.

    Raises:
        InputError: a path is missing, unreadable, of an unsupported type, or a folder holds no recordings.
    """
    files: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if not os.access(p, os.R_OK):
            raise InputError(f"{p}: cannot read (permission denied)")
        if is_bag_folder(p):
            files.append(p)
        elif p.is_dir():
            bags = sorted(d for d in p.rglob("*") if is_bag_folder(d))
            found = sorted([f for f in p.rglob("*") if f.is_file() and _found_recording(f)
                            and not any(b in f.parents for b in bags)] + bags)  # fmt: skip
            if not found:
                raise InputError(f"{p}: folder holds no {', '.join(SUFFIXES)} recordings")
            files.extend(found)
        elif recording_suffix(p) is not None:
            files.append(p)
        else:
            raise InputError(f"{p}: unsupported file type {p.suffix or '(none)'!r}; expected {', '.join(SUFFIXES)}")
    unique: list[Path] = []
    seen: set[Path] = set()
    for f in files:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(f)
    for f in unique:
        if not os.access(f, os.R_OK):
            raise InputError(f"{f}: cannot read (permission denied)")
    return unique


def read_any(path: Path, opts: ConvertOptions) -> Recording:
    """Read one recording with the reader its suffix calls for."""
    kind = recording_suffix(path)
    if kind == ".db3" or is_bag_folder(path):
        from vqace.data.rosbag_io import read_rosbag

        return read_rosbag(path, topic=opts.topic, jointstate_convention=opts.jointstate_convention, hand=opts.hand,
                           units=opts.units, allow_static=opts.allow_static)
    if kind == ".npz":
        from vqace.data.keypoint_npz import read_keypoint_npz

        return read_keypoint_npz(path, hand=opts.hand, units=opts.units, allow_static=opts.allow_static)
    if kind in (".json", ".json.lz"):
        from vqace.data.leap_json import read_leap_json

        return read_leap_json(path, hand=opts.hand, allow_static=opts.allow_static)
    if kind == ".mcap":
        return mcap_io.read_mcap(
            path,
            topic=opts.topic,
            jointstate_convention=opts.jointstate_convention,
            hand=opts.hand,
            units=opts.units,
            allow_static=opts.allow_static,
        )
    from vqace.data.bvh import read_bvh

    return read_bvh(path, hand=opts.hand, units=opts.units, convention=opts.convention, allow_static=opts.allow_static,
                    skeleton_map=opts.skeleton_map)


def _resample(rec: Recording, values: np.ndarray, fps: int, notes: list[str] | None = None) -> np.ndarray:
    """Resample keypoints (T, 21, 3) in the wrist frame, or joint values (T, 11) linearly, on the distinct samples.

    Samples that repeat the previous one exactly (a bag publishing faster than its tracker updates) are left out
    (:func:`vqace.data.resample.distinct_samples`), with a note in ``notes``.
    """
    from vqace.data.resample import distinct_samples, resample, resample_keypoints

    try:
        keep, repeats = distinct_samples(values, rec.times)
        interp = resample_keypoints if values.ndim == 3 else resample
        out = np.asarray(interp(values[keep], rec.times[keep], fps))
    except ValueError as exc:  # the readers guarantee increasing finite times; say so if one did not
        raise InputError(f"{rec.source}: cannot resample to {fps} fps: {exc}") from None
    if repeats and notes is not None:
        what = "frames" if rec.source.suffix.lower() == ".bvh" else "messages"
        rate = (keep.size - 1) / rec.duration if rec.duration > 0 else float("nan")
        notes.append(f"{repeats} of {rec.num_frames} {what} repeat the previous sample; resampled on {keep.size} "
                     f"of them (the new samples, about {rate:.0f} per second)")
    if out.shape[0] < 2:
        raise InputError(f"{rec.source}: {rec.duration:.3f} s of motion gives {out.shape[0]} frame at {fps} fps; "
                         "need at least 2")
    return out


def convert_recording(rec: Recording, opts: ConvertOptions, retargeter_factory: Callable[[], Any]) -> Episode:
    """Resample one recording to ``opts.fps`` and retarget it (keypoint inputs) into an :class:`Episode`."""
    task = opts.task or recording_stem(rec.source)
    info: dict[str, Any] = {"hand": rec.hand, "convention": rec.convention, "notes": list(rec.notes)}
    if rec.keypoints is not None:
        from vqace.data import retarget as R

        kp = _resample(rec, rec.keypoints, opts.fps, info["notes"])  # (T', 21, 3): positions, never angles
        retargeter = retargeter_factory()
        result = retargeter.retarget(kp)
        q = np.asarray(result.q)
        per_frame = np.asarray(result.per_frame_err_mm, dtype=np.float64)
        info.update(
            retarget_scale=float(result.scale),
            retarget_err_mean_mm=float(result.err_mean_mm),
            retarget_err_max_mm=float(result.err_max_mm),
            flexion_corr=R.flexion_correlations(R.human_flexion(kp), R.robot_flexion(q)),
        )
        warning = R.follow_warning(q, getattr(retargeter, "low", J.CTRL_LOW), getattr(retargeter, "high", J.CTRL_HIGH),
                                   float(result.err_mean_mm))  # fmt: skip
        if warning is not None:
            log.warning("%s: %s", rec.source, warning)
            info["warnings"] = [warning]
    elif rec.joints is not None:
        if opts.keypoints:
            raise InputError(f"{rec.source}: holds joint states, not keypoints; drop --keypoints to convert it")
        kp = None
        q = _resample(rec, rec.joints, opts.fps, info["notes"])
        per_frame = None
    else:
        raise InputError(f"{rec.source}: the reader returned neither keypoints nor joints")
    if q.shape != (kp.shape[0] if kp is not None else q.shape[0], J.NUM_JOINTS) or not np.isfinite(q).all():
        raise InputError(f"{rec.source}: conversion gave an invalid trajectory of shape {q.shape}")
    return Episode(
        source=rec.source,
        task=task,
        q=q.astype(np.float32),
        keypoints=None if kp is None else kp.astype(np.float32),
        rows=rec.num_frames,
        info=info,
        per_frame_err_mm=per_frame,
    )


def _check_out(out: Path, overwrite: bool, what: str) -> None:
    if not out.exists() and not out.is_symlink():
        return
    if not overwrite:
        raise InputError(f"{out}: {what} exists; pass --overwrite to replace it")
    # --overwrite replaces what this tool writes, never an unrelated folder or file given by mistake.
    if what == "output" and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder; refusing to replace it even with --overwrite")
    if out.is_dir() and any(out.iterdir()):
        if what == "output" and not (out / "meta" / "info.json").is_file():
            raise InputError(
                f"{out}: exists and is not a LeRobot dataset folder; refusing to replace it even with --overwrite"
            )
        if what != "output" and any(f.suffix.lower() != ".mcap" for f in out.iterdir()):
            raise InputError(
                f"{out}: exists and holds more than .mcap files; refusing to replace it even with --overwrite"
            )


def _replace(src: Path, dst: Path, trash: Path) -> None:
    """Move ``src`` to ``dst``, moving an existing ``dst`` into ``trash`` first."""
    if dst.exists() or dst.is_symlink():
        shutil.move(str(dst), str(trash))
    shutil.move(str(src), str(dst))  # a rename on one filesystem; a copy across (an --export-mcap elsewhere)


def _model_ctrlrange(model, actuator_ids) -> np.ndarray:
    """(11, 2) ctrl ranges of the model's joint-table actuators (the joint table's where one is not ctrllimited)."""
    ids = actuator_ids(model)
    limited = model.actuator_ctrllimited[ids].astype(bool)[:, None]
    return np.where(limited, model.actuator_ctrlrange[ids], J.CTRL_RANGE)


def _unique_stems(paths: Sequence[Path]) -> list[str]:
    """File stems, with ``-1``, ``-2`` ... appended where two inputs share one (a/rec.bvh, b/rec.bvh)."""
    counts: dict[str, int] = {}
    names = []
    for p in paths:
        stem = recording_stem(p)
        n = counts.get(stem, 0)
        counts[stem] = n + 1
        names.append(stem if n == 0 else f"{stem}-{n}")
    return names


def convert(
    inputs: Sequence[str | Path],
    out: str | Path,
    opts: ConvertOptions | None = None,
    *,
    progress: bool = False,
) -> ConvertSummary:
    """Convert recordings into one LeRobot dataset at ``out`` (one episode per input file).

    Args:
        inputs: files (``.bvh``, ``.mcap``) and folders (searched recursively).
        out: the dataset folder to create.
        opts: conversion options (defaults: 50 fps, the project's hand model, ...).
        progress: show tqdm progress bars (the CLI does).

    Returns:
        A :class:`ConvertSummary`.

    Raises:
        InputError: any bad input, before anything is written; nothing is left behind on failure.
        vqace.data.lerobot_writer.HubPushError: ``push_to_hub`` failed (the dataset is kept).
    """
    from tqdm.auto import tqdm

    from vqace.hand.model import DEFAULT_MODEL, actuator_ids, hand_model_hash, load_hand_model

    opts = opts or ConvertOptions()
    out = Path(out)
    repo_id = opts.repo_id or f"local/{out.resolve().name}"
    if opts.push_to_hub and repo_id.startswith("local/"):
        raise InputError(f"--push-to-hub: give --repo-id USER/NAME (the default {repo_id!r} is local only)")
    files = collect_inputs(inputs)
    _check_out(out, opts.overwrite, "output")
    check_lerobot_installed()  # before minutes of retargeting, not after
    export = opts.export_mcap
    if export is not None:
        if len(files) > 1 and export.suffix.lower() == ".mcap":
            raise InputError(f"--export-mcap {export}: {len(files)} inputs need a folder (one .mcap per episode)")
        _check_out(export, opts.overwrite, "--export-mcap target")

    model_path = opts.hand_model or DEFAULT_MODEL
    model = load_hand_model(opts.hand_model)
    model_hash = hand_model_hash(model_path)
    retargeter = None

    def retargeter_factory():
        nonlocal retargeter
        if retargeter is None:
            from vqace.data.retarget import Retargeter

            retargeter = Retargeter(model, scale=opts.scale)
        return retargeter

    episodes: list[Episode] = []
    # leave=False: a failure's one error line is not preceded by a half-drawn bar; disable=None: no bar off a tty
    bar_opts = {"disable": None if progress else True, "leave": False}
    with tqdm(files, desc="read + retarget", unit="file", **bar_opts) as bar:
        for path in bar:
            bar.set_postfix_str(path.name)
            episodes.append(convert_recording(read_any(path, opts), opts, retargeter_factory))

    import datasets

    datasets.disable_progress_bars()  # lerobot's per-episode "Map" bars would drown our own progress and summary
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    export_paths: list[Path] = []
    try:
        writer = W.DatasetWriter(
            tmp / "dataset",
            repo_id=repo_id,
            fps=opts.fps,
            keypoints=opts.keypoints,
            hand_model_hash=model_hash,
            hand_model=str(model_path) if opts.hand_model else f"vqace:{DEFAULT_MODEL.name}",
            ctrlrange=_model_ctrlrange(model, actuator_ids),
        )
        with writer:
            for ep in tqdm(episodes, desc="write dataset", unit="episode", **bar_opts):
                writer.add_episode(ep.q, ep.task, keypoints=ep.keypoints, source=str(ep.source), extra=ep.info)
        if export is not None:
            single = export.suffix.lower() == ".mcap"  # one input -> one file; else a folder of files
            export_tmp = tmp / ("export.mcap" if single else "export")
            if not single:
                export_tmp.mkdir()
            names = _unique_stems([ep.source for ep in episodes])
            for ep, name in zip(episodes, names):
                mcap_io.write_mcap(
                    export_tmp if single else export_tmp / f"{name}.mcap",
                    np.arange(ep.q.shape[0]) / opts.fps,
                    ep.q,
                    keypoints=ep.keypoints,
                    metadata={"source": str(ep.source), "task": ep.task, "fps": str(opts.fps)},
                )
        # Everything is written: move it into place.
        _replace(tmp / "dataset", out, tmp / "old-output")
        if export is not None:
            export.parent.mkdir(parents=True, exist_ok=True)
            _replace(export_tmp, export, tmp / "old-export")
            export_paths = [export] if single else sorted(export.glob("*.mcap"))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    summary = ConvertSummary(out=out, repo_id=repo_id, fps=opts.fps, episodes=episodes, export_paths=export_paths)
    if opts.push_to_hub:
        W.push_dataset_to_hub(out, repo_id)
        summary.pushed = True
    return summary


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show a flag's default only where it says something (not None / False, not already in the help text)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Convert hand recordings (BVH, MCAP or sqlite3 ROS 2 bags, Leap Motion JSON, keypoint .npz) into a "
            "LeRobot dataset of 11-DoF Faive-hand trajectories: one episode per input file, observation.state = "
            "joint positions in actuator space, action = the next frame's state. Keypoints are resampled to --fps "
            "and retargeted to the hand's joints. Bad input exits 2 with one line naming the file; nothing is written."
        ),
        epilog="Example: vqace-convert-glove recordings/ --out outputs/glove_ds --keypoints  (docs/data.md)",
        formatter_class=_HelpFormatter,
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="recording files (.bvh, .mcap, .db3 or a ROS 2 bag folder, .json/.json.lz, .npz) or folders "
                        "searched recursively for them")
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="dataset folder to create (written to a temporary folder beside it, renamed at the end)")
    p.add_argument("--fps", type=float, default=50, help="output frame rate (a whole number; LeRobot stores an int)")
    p.add_argument("--hand", choices=("right", "left"), default=None,
                   help="which hand to read; default: the hand the file has (right if it has both). Left hands are "
                        "mirrored into the right-hand frame")
    p.add_argument("--units", choices=("m", "cm", "mm"), default=None,
                   help="length unit of the input (default: detected from the BVH skeleton; metres for MCAP)")
    p.add_argument("--convention", default=None, choices=(*CONVENTIONS, ANATOMICAL),
                   help="BVH skeleton naming convention (docs/data.md, 'Skeleton conventions'); default: detected")
    p.add_argument("--skeleton-map", type=Path, default=None, metavar="FILE.json",
                   help="BVH joint name -> MANO keypoint (name or index 0-20) for a skeleton the converter does not "
                        "recognise (docs/data.md, 'Skeleton maps')")
    p.add_argument("--allow-static", action="store_true",
                   help="accept recordings whose fingers do not move (e.g. a suit recorded without gloves)")
    p.add_argument("--scale", type=float, default=None,
                   help="human-to-robot keyvector scale factor; default: calibrated per recording from hand size")
    p.add_argument("--hand-model", type=Path, default=None, metavar="PATH",
                   help="hand MJCF to retarget to (its actuators and fingertip bodies must carry the joint table's "
                        "names, e.g. the real Faive P0 faive_hand.xml); default: the project's own model")
    p.add_argument("--topic", default=mcap_io.DEFAULT_TOPIC,
                   help="MCAP topic of the MANO keypoints (std_msgs/msg/Float32MultiArray, 63 numbers), or of a "
                        "sensor_msgs/msg/JointState; without the keypoint topic a JointState with the 11 hand joints "
                        "is used")
    p.add_argument("--jointstate-convention", choices=mcap_io.JOINTSTATE_CONVENTIONS, default="actuator",
                   help="convention of MCAP JointState values: actuator (MuJoCo ctrl of the P0 hand) or total (the "
                        "real hand's total angle, twice the actuator value on the nine rolling joints)")
    p.add_argument("--task", default=None, help="task string of every episode (default: each input's file name)")
    p.add_argument("--repo-id", default=None, metavar="USER/NAME",
                   help="dataset id (default: local/<output folder name>)")
    p.add_argument("--push-to-hub", action="store_true",
                   help="upload the dataset to the Hugging Face hub as --repo-id after writing it (needs a token)")
    p.add_argument("--export-mcap", type=Path, default=None, metavar="PATH",
                   help="also write the retargeted trajectory as sensor_msgs/msg/JointState (actuator space) plus the "
                        "keypoints to an MCAP file (one input) or a folder of <input name>.mcap (several inputs)")
    p.add_argument("--keypoints", action="store_true",
                   help="also store the resampled human keypoints as observation.keypoints (21x3, metres)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output dataset / export")
    p.add_argument("-v", "--verbose", action="store_true", help="log what each stage does")
    return p


class DropLibraryChatter(logging.Filter):
    """lerobot logs through the root logger at import and on create() (codec choices): not news to a user."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.name == "root" and "lerobot" in record.pathname and record.levelno < logging.ERROR)


def quiet_logs(verbose: bool = False) -> None:
    """CLI log levels: vqace at INFO only when verbose; lerobot's root-logger chatter dropped unless verbose."""
    logging.getLogger("vqace").setLevel(logging.INFO if verbose else logging.WARNING)
    if not verbose:
        logging.getLogger().setLevel(logging.WARNING)
        for handler in logging.getLogger().handlers:
            handler.addFilter(DropLibraryChatter())


@main_wrapper(PROG)
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    quiet_logs(args.verbose)
    opts = ConvertOptions(
        fps=args.fps,
        hand=args.hand,
        units=args.units,
        convention=args.convention,
        skeleton_map=args.skeleton_map,
        allow_static=args.allow_static,
        scale=args.scale,
        hand_model=args.hand_model,
        topic=args.topic,
        jointstate_convention=args.jointstate_convention,
        task=args.task,
        repo_id=args.repo_id,
        push_to_hub=args.push_to_hub,
        export_mcap=args.export_mcap,
        keypoints=args.keypoints,
        overwrite=args.overwrite,
    )
    summary = convert(args.inputs, args.out, opts, progress=True)
    print("\n".join(summary.lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
