"""Writing 11-DoF hand trajectories as a LeRobot (v3) dataset, and checking a dataset before later stages use it.

The dataset is written with lerobot's own ``LeRobotDataset.create / add_frame / save_episode / finalize``:

- ``observation.state`` (11,) float32: joint positions in actuator space, feature names = the joint table's names;
- ``action`` (11,) float32: the next frame's state (the last frame repeated), so ``delta_timestamps`` of
  ``[k / fps for k in 1..50]`` on ``action`` gives the 50-step chunk that follows ``observation.state``;
- ``observation.keypoints`` (21, 3) float32, optional: the human MANO-order keypoints (metres, right-hand frame)
  the state was retargeted from.

Beside lerobot's own metadata the dataset carries ``meta/vqace.json`` (:data:`vqace.keys.COMPAT_FILE`): the
compatibility record of :func:`vqace.hand.joints.compat_record` (joint names and order, ctrl ranges, convention, fps,
hand-model hash, format version) plus a per-episode provenance list. Later stages read it with
:func:`read_compat_record` and refuse mismatches with :func:`check_dataset_compat`.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vqace import keys as K
from vqace.data._lerobot import lerobot_dataset_cls, skip_image_embedding_without_images
from vqace.errors import CompatibilityError, InputError, VQACEError
from vqace.hand import compat
from vqace.hand import joints as J

log = logging.getLogger(__name__)

ROBOT_TYPE = "faive_hand_p0"
KEYPOINT_NAMES = ["keypoint", "xyz"]


@dataclass
class EpisodeInfo:
    """Provenance of one episode, stored in ``meta/vqace.json``.

    Attributes:
        source: the input file (as given on the command line).
        task: the episode's task string.
        frames: number of frames written.
        extra: anything else worth keeping (hand, skeleton convention, retarget scale and error, notes).
    """

    source: str
    task: str
    frames: int
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "task": self.task, "frames": self.frames, **self.extra}


def dataset_features(keypoints: bool = False) -> dict[str, dict]:
    """The lerobot ``features`` dict of a vqace dataset (without lerobot's default index/timestamp features)."""
    names = list(J.JOINT_NAMES)
    features = {
        K.STATE: {"dtype": "float32", "shape": (J.NUM_JOINTS,), "names": names},
        K.ACTION: {"dtype": "float32", "shape": (J.NUM_JOINTS,), "names": names},
    }
    if keypoints:
        features[K.KEYPOINTS] = {"dtype": "float32", "shape": (21, 3), "names": list(KEYPOINT_NAMES)}
    return features


def next_state_actions(q: np.ndarray) -> np.ndarray:
    """Actions of a trajectory: the next frame's state, the last frame repeated.

    Args:
        q: (T, 11) states.

    Returns:
        (T, 11) actions with ``a[t] = q[t + 1]`` and ``a[T - 1] = q[T - 1]``.
    """
    q = np.asarray(q)
    return np.concatenate([q[1:], q[-1:]], axis=0)


def check_fps(fps: float, where: str = "--fps") -> int:
    """LeRobot stores fps as an integer: return it as one, or raise :class:`InputError`."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected a positive whole number of frames per second, got {fps!r}") from None
    if not math.isfinite(value) or value <= 0 or value != round(value):
        raise InputError(f"{where}: expected a positive whole number of frames per second, got {fps!r}")
    return int(round(value))


class DatasetWriter:
    """Writes episodes of hand trajectories into a new LeRobot dataset folder.

    Example::

        with DatasetWriter("out/ds", repo_id="local/ds", fps=50) as w:
            w.add_episode(q, task="clenching")          # q: (T, 11) actuator space

    Args:
        root: the dataset folder; must not exist yet (lerobot's ``create`` refuses an existing one).
        repo_id: the dataset's hub id (``local/<name>`` for a purely local dataset).
        fps: frames per second (a whole number; LeRobot stores an int).
        keypoints: also store ``observation.keypoints`` (21, 3) per frame.
        hand_model_hash: :func:`vqace.hand.model.hand_model_hash` of the model the states were retargeted for.
        hand_model: a human-readable name/path of that model, kept in the record.
        ctrlrange: (11, 2) ctrl ranges of that model's actuators (joint-table order) for the record; default the
            joint table's. A model with other ranges makes :func:`check_dataset_compat` refuse the dataset.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        repo_id: str,
        fps: float = 50,
        keypoints: bool = False,
        hand_model_hash: str | None = None,
        hand_model: str | None = None,
        ctrlrange: np.ndarray | None = None,
    ) -> None:
        self.root = Path(root)
        if self.root.exists():
            raise InputError(f"{self.root}: a dataset folder must not exist before it is written")
        self.fps = check_fps(fps)
        self.keypoints = keypoints
        self.repo_id = repo_id
        self.hand_model_hash = hand_model_hash
        self.hand_model = hand_model
        self.ctrlrange = J.CTRL_RANGE if ctrlrange is None else np.asarray(ctrlrange, dtype=np.float64)
        if self.ctrlrange.shape != J.CTRL_RANGE.shape:
            raise ValueError(f"ctrlrange: expected shape {J.CTRL_RANGE.shape}, got {self.ctrlrange.shape}")
        self.episodes: list[EpisodeInfo] = []
        self._features = dataset_features(keypoints)
        self._ds = lerobot_dataset_cls().create(
            repo_id=repo_id,
            fps=self.fps,
            features=self._features,
            root=self.root,
            robot_type=ROBOT_TYPE,
            use_videos=False,
        )
        self._closed = False

    @property
    def total_frames(self) -> int:
        return sum(e.frames for e in self.episodes)

    def add_episode(
        self,
        q: np.ndarray,
        task: str,
        *,
        keypoints: np.ndarray | None = None,
        source: str = "",
        extra: dict[str, Any] | None = None,
    ) -> EpisodeInfo:
        """Append one episode.

        Args:
            q: (T, 11) joint positions in actuator space, joint-table order, T >= 1.
            task: the episode's task string (lerobot needs one in every frame).
            keypoints: (T, 21, 3) keypoints in metres; required when the writer stores keypoints, else ignored.
            source: where the episode came from (kept in ``meta/vqace.json``).
            extra: more provenance for ``meta/vqace.json`` (JSON-serialisable).

        Raises:
            ValueError: shapes are wrong or values are not finite (a programming error, not a user one).
        """
        if self._closed:
            raise RuntimeError("DatasetWriter is closed")
        q = np.asarray(q, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != J.NUM_JOINTS or q.shape[0] < 1:
            raise ValueError(f"q: expected shape (T>=1, {J.NUM_JOINTS}), got {q.shape}")
        if not np.isfinite(q).all():
            raise ValueError("q: contains NaN or inf")
        if not task:
            raise ValueError("task: must be a non-empty string")
        kp = None
        if self.keypoints:
            if keypoints is None:
                raise ValueError("keypoints: the dataset stores observation.keypoints; pass (T, 21, 3)")
            kp = np.asarray(keypoints, dtype=np.float32)
            if kp.shape != (q.shape[0], 21, 3):
                raise ValueError(f"keypoints: expected shape ({q.shape[0]}, 21, 3), got {kp.shape}")
        actions = next_state_actions(q)
        for t in range(q.shape[0]):
            frame = {K.STATE: q[t], K.ACTION: actions[t], K.TASK: task}
            if kp is not None:
                frame[K.KEYPOINTS] = kp[t]
            self._ds.add_frame(frame)
        with skip_image_embedding_without_images(self._features):  # no images: lerobot's per-row pass is a no-op
            self._ds.save_episode()
        info = EpisodeInfo(source=source, task=task, frames=int(q.shape[0]), extra=dict(extra or {}))
        self.episodes.append(info)
        log.info("episode %d: %d frames, task %r", len(self.episodes) - 1, info.frames, task)
        return info

    def close(self) -> Path:
        """Finalise lerobot's files and write ``meta/vqace.json``. Returns the dataset root."""
        if self._closed:
            return self.root
        self._ds.finalize()
        self._closed = True
        if not self.episodes:
            raise InputError(f"{self.root}: no episodes were written")
        record = J.compat_record(self.fps, self.hand_model_hash)
        record["ctrlrange"] = self.ctrlrange.tolist()
        record.update(
            {
                "hand_model": self.hand_model,
                "state_key": K.STATE,
                "action_key": K.ACTION,
                "action": "next_state",
                "keypoints": self.keypoints,
                "total_episodes": len(self.episodes),
                "total_frames": self.total_frames,
                "episodes": [e.to_json() for e in self.episodes],
            }
        )
        path = self.root / K.COMPAT_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=2) + "\n")
        return self.root

    def abort(self) -> None:
        """Close lerobot's writers without writing the record (the caller removes the folder)."""
        if not self._closed:
            self._closed = True
            try:
                self._ds.finalize()
            except Exception:  # noqa: BLE001 - best effort on an already failing path
                log.debug("finalize() failed while aborting", exc_info=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


read_compat_record = compat.read_compat_record  # the record's one home is vqace.hand.compat


def check_dataset_compat(
    root: str | Path,
    *,
    fps: float | None = None,
    hand_model_hash: str | None = None,
    check_ctrlrange: bool = True,
) -> dict:
    """Check a dataset against the joint table (and optionally an expected fps / hand model) before using it.

    Checks the record's format version, convention, joint names and order, ctrl ranges, and that lerobot's
    ``meta/info.json`` feature names of ``observation.state`` and ``action`` agree with it.

    Args:
        root: the dataset folder.
        fps: the fps the caller expects (e.g. a tokenizer trained at 50 Hz), or None to accept any.
        hand_model_hash: the hand model the caller uses, or None to accept any.
        check_ctrlrange: compare the record's ctrl ranges with the joint table's.

    Returns:
        The record (dict).

    Raises:
        InputError: not a vqace dataset.
        CompatibilityError: naming the field that disagrees and both values.
    """
    root = Path(root)
    record = read_compat_record(root)
    where = str(root / K.COMPAT_FILE)
    version = record.get("format_version")
    if version != J.FORMAT_VERSION:
        raise CompatibilityError(f"{where}: format_version {version!r}, this vqace reads {J.FORMAT_VERSION}")
    if record.get("convention") != J.CONVENTION:
        raise CompatibilityError(f"{where}: convention {record.get('convention')!r}, expected {J.CONVENTION!r}")
    J.check_joint_names(record.get("joint_names", []), f"{where}: joint_names")
    if check_ctrlrange:
        try:
            rng = np.asarray(record.get("ctrlrange"), dtype=np.float64)
        except (TypeError, ValueError):
            rng = np.zeros(0)
        if rng.shape != J.CTRL_RANGE.shape or not np.allclose(rng, J.CTRL_RANGE, atol=1e-9):
            raise CompatibilityError(f"{where}: ctrlrange {record.get('ctrlrange')} differs from the joint table's")
    if fps is not None and not math.isclose(float(record.get("fps", -1)), float(fps)):
        raise CompatibilityError(f"{where}: fps {record.get('fps')}, expected {fps}")
    if hand_model_hash is not None and record.get("hand_model_hash") != hand_model_hash:
        raise CompatibilityError(
            f"{where}: hand_model_hash {record.get('hand_model_hash')!r} (model {record.get('hand_model')!r}), "
            f"expected {hand_model_hash!r}"
        )
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{info_path}: cannot read lerobot's dataset info ({exc})") from None
    features = info.get("features", {})
    for key in (K.STATE, K.ACTION):
        if key not in features:
            raise CompatibilityError(f"{info_path}: no feature {key!r}")
        J.check_joint_names(features[key].get("names") or [], f"{info_path}: {key} names")
    if not math.isclose(float(info.get("fps", -1)), float(record.get("fps", -2))):
        raise CompatibilityError(f"{info_path}: fps {info.get('fps')} differs from {where}'s {record.get('fps')}")
    return record


class HubPushError(VQACEError):
    """Pushing a dataset to the Hugging Face hub failed (network, auth, offline mode)."""


def push_dataset_to_hub(root: str | Path, repo_id: str, *, private: bool = False) -> None:
    """Upload a finished dataset folder with lerobot's ``LeRobotDataset.push_to_hub``.

    Raises:
        HubPushError: one line naming the repo and what went wrong (e.g. ``HF_HUB_OFFLINE`` is set, no token).
    """
    ds = lerobot_dataset_cls()(repo_id, root=Path(root))
    try:
        ds.push_to_hub(private=private, license="apache-2.0", tags=["vqace", "faive-hand", "dexterous-manipulation"])
    except VQACEError:
        raise
    except Exception as exc:  # noqa: BLE001 - the hub client raises many types; the user needs one line
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise HubPushError(f"{repo_id}: push to the hub failed ({type(exc).__name__}: {msg}); "
                           f"the dataset is kept at {root}") from None
    log.info("pushed %s to https://huggingface.co/datasets/%s", root, repo_id)
