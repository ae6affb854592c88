"""The joint/fps compatibility record: the one place where datasets, tokenizers and envs are checked against each other.

A dataset written by ``vqace-convert-glove`` carries a record in ``meta/vqace.json``; a tokenizer carries the same
facts in its config (``joint_names``, ``fps``); an env knows its actuators and its control rate. Every stage that
combines two of them calls :func:`check_compatible`, so a mismatch always reads the same way::

    CompatibilityError: outputs/ds/meta/vqace.json: fps 30.0 does not match the ball_rolling env's 50.0

What may be checked (:func:`facts`): a list of joint names, a record dict (:func:`compat_record`), a dataset folder
(its record is read), a tokenizer or its config (``config.joint_names`` / ``config.fps``), or an env
(``joint_names`` / ``control_hz``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vqace.errors import CompatibilityError, InputError

COMPAT_FILE = "meta/vqace.json"
_FPS_TOL = 1e-6


def compat_record(fps: float, hand_model_hash: str | None = None) -> dict:
    """The compatibility record a dataset / checkpoint carries so later stages can check it."""
    from vqace.hand import joints as J

    return {
        "format_version": J.FORMAT_VERSION,
        "convention": J.CONVENTION,
        "joint_names": list(J.JOINT_NAMES),
        "ctrlrange": J.CTRL_RANGE.tolist(),
        "fps": float(fps),
        "hand_model_hash": hand_model_hash,
    }


def read_compat_record(root: str | Path) -> dict:
    """Read a dataset's ``meta/vqace.json``.

    Raises:
        InputError: the folder is not a vqace dataset (no record) or the record is not valid JSON.
    """
    path = Path(root) / COMPAT_FILE
    if not path.is_file():
        raise InputError(f"{root}: not a vqace dataset (no {COMPAT_FILE}); write it with vqace-convert-glove")
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read the compatibility record ({exc})") from None
    if not isinstance(record, dict):
        raise InputError(f"{path}: the compatibility record is not a JSON object")
    return record


def facts(artefact: Any, where: str | None = None) -> tuple[list[str], float | None, str]:
    """The joint names, fps (None when it carries none) and a name for messages of anything that has them.

    Raises:
        CompatibilityError: ``artefact`` carries no joint names.
        InputError: a dataset folder without a readable record.
    """
    if isinstance(artefact, (str, Path)):
        where = where or str(Path(artefact) / COMPAT_FILE)
        artefact = read_compat_record(artefact)
    where = where or type(artefact).__name__
    fps = None
    if isinstance(artefact, dict):
        names, fps = artefact.get("joint_names"), artefact.get("fps")
    elif hasattr(artefact, "joint_names") and not isinstance(artefact, (list, tuple)):
        names = artefact.joint_names
        fps = getattr(artefact, "control_hz", None) or getattr(artefact, "fps", None)
    elif hasattr(getattr(artefact, "config", None), "joint_names"):
        names, fps = artefact.config.joint_names, getattr(artefact.config, "fps", None)
    else:
        names = artefact
    if names is None or isinstance(names, str) or not hasattr(names, "__iter__"):
        raise CompatibilityError(f"{where}: carries no joint names to check")
    return [str(n) for n in names], (None if fps is None else float(fps)), where


def check_compatible(artefact: Any, *, joint_names=None, fps: float | None = None, where: str | None = None,
                     against: str = "the hand's") -> None:
    """Raise one :class:`CompatibilityError` line unless ``artefact``'s joints (and fps) are the expected ones.

    Args:
        artefact: what to check (see :func:`facts`).
        joint_names: the expected names, in order (default: the joint table's).
        fps: the expected rate; checked when both it and the artefact's are known.
        where: the artefact's name in the message (default: its folder or type).
        against: the expected side's name in the message ("the tokenizer's", "the ball_rolling env's").
    """
    from vqace.hand import joints as J

    names, have_fps, where = facts(artefact, where)
    expected = list(J.JOINT_NAMES if joint_names is None else joint_names)
    if names != expected:
        raise CompatibilityError(f"{where}: joint names/order {names} do not match {against} {expected}")
    if fps is not None and have_fps is not None and abs(have_fps - float(fps)) > _FPS_TOL:
        raise CompatibilityError(f"{where}: fps {have_fps} does not match {against} {float(fps)}")


def check_joint_names(names, where: str) -> None:
    """Raise :class:`CompatibilityError` if ``names`` differ from the joint table (order included)."""
    check_compatible(list(names), where=where)
