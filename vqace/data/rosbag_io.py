"""ROS 2 bags in sqlite3 storage (``.db3``, rosbag2's default before Iron), read with ``rosbags`` (pure Python).

A bag folder (``metadata.yaml`` + ``.db3`` files) or a bare ``.db3`` file. Topics are handled exactly as for MCAP
(:mod:`vqace.data.mcap_io`: topic choice, keypoint and JointState decoding, time stamps, units, mirroring, the
static-finger check are the same functions): MANO keypoints as ``std_msgs/msg/Float32MultiArray`` (63 numbers) on
``--topic`` (default ``/ingress/mano``), else the first ``sensor_msgs/msg/JointState`` topic with the 11 hand joints.
Messages are decoded with rosbags' type store of the bag's ROS distribution (Humble when the bag does not say): sqlite3
bags before Iron store no message definitions, so only the standard types can be read, which are the two used here.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vqace.data import mcap_io
from vqace.data.recording import Recording
from vqace.errors import InputError

log = logging.getLogger(__name__)

SQLITE_MAGIC = b"SQLite format 3\x00"


def is_bag_folder(path: str | Path) -> bool:
    """A rosbag2 folder: ``metadata.yaml`` beside ``.db3`` storage files."""
    p = Path(path)
    return p.is_dir() and (p / "metadata.yaml").is_file() and any(p.glob("*.db3"))


def _errors() -> tuple[type[BaseException], ...]:
    import sqlite3

    from rosbags.rosbag2 import ReaderError

    # rosbags surfaces a corrupt bag from sqlite (apsw where installed), its yaml parser and its CDR deserialiser
    # in assorted types.
    errors: tuple[type[BaseException], ...] = (
        ReaderError, sqlite3.Error, OSError, ValueError, KeyError, IndexError, TypeError, AttributeError,
        AssertionError, EOFError, UnicodeDecodeError, OverflowError, RuntimeError,
    )  # fmt: skip
    try:
        import apsw

        errors += (apsw.Error,)
    except ImportError:
        pass
    return errors


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def _check_file(path: Path) -> None:
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise InputError(f"{path}: a folder without metadata.yaml, not a ROS 2 bag")
        return
    try:
        with open(path, "rb") as f:
            head = f.read(len(SQLITE_MAGIC))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if head != SQLITE_MAGIC:
        raise InputError(f"{path}: not an SQLite database (no 'SQLite format 3' header), so not a ROS 2 .db3 bag")


def _typestore(reader: Any):
    from rosbags.typesys import Stores, get_typestore

    distro = (getattr(reader, "ros_distro", None) or "humble").upper()
    store = getattr(Stores, f"ROS2_{distro}", Stores.ROS2_HUMBLE)
    return get_typestore(store)


def read_rosbag(
    path: str | Path,
    *,
    topic: str = mcap_io.DEFAULT_TOPIC,
    jointstate_convention: str = "actuator",
    hand: str | None = None,
    units: str | None = None,
    allow_static: bool = False,
) -> Recording:
    """Read hand keypoints or hand joint states from a ROS 2 sqlite3 bag (folder or ``.db3`` file).

    Arguments and result as for :func:`vqace.data.mcap_io.read_mcap` (``convention`` ``db3_mano`` or
    ``db3_jointstate``).

    Raises:
        InputError: one line naming the bag and the problem.
    """
    from rosbags.rosbag2 import Reader

    path = Path(path)
    mcap_io.check_reader_args(jointstate_convention, units, hand)
    _check_file(path)
    errors = _errors()
    try:
        reader = Reader(path)
        reader.open()
    except errors as exc:
        raise InputError(f"{path}: not a readable ROS 2 bag ({type(exc).__name__}: {_one_line(exc)})") from None
    try:
        store = _typestore(reader)
        conns: dict[str, list] = {}
        for c in reader.connections:
            conns.setdefault(c.topic, []).append(c)
        topics = {t: mcap_io._norm_type(cs[0].msgtype) for t, cs in conns.items()}

        def decoded(name: str) -> Iterator[tuple[int, Any]]:
            try:
                for conn, stamp, raw in reader.messages(connections=conns[name]):
                    yield stamp, store.deserialize_cdr(raw, conn.msgtype)
            except errors as exc:
                raise InputError(f"{path}: cannot decode topic {name!r} ({type(exc).__name__}: "
                                 f"{_one_line(exc)})") from None

        def has_hand_joints(name: str) -> bool:
            return any(mcap_io.names_hand_joints(msg) for _, msg in _first(decoded(name)))

        chosen = mcap_io.select_topic(path, topic, topics, has_hand_joints)
        rec = mcap_io.recording_from_messages(
            path, chosen, topics[chosen], decoded(chosen), jointstate_convention=jointstate_convention, hand=hand,
            units=units, allow_static=allow_static, source_kind="db3",
        )  # fmt: skip
    finally:
        reader.close()
    log.info("%s: %d frames over %.2f s from %s (%s)", path, rec.num_frames, rec.duration, chosen, topics[chosen])
    return rec


def _first(items: Iterator[tuple[int, Any]]) -> list[tuple[int, Any]]:
    for item in items:
        return [item]
    return []


def list_bag_topics(path: str | Path) -> dict[str, str]:
    """``{topic: "pkg/msg/Type"}`` of a ROS 2 sqlite3 bag (folder or ``.db3``)."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    _check_file(path)
    try:
        with Reader(path) as reader:
            return {c.topic: mcap_io._norm_type(c.msgtype) for c in reader.connections}
    except _errors() as exc:
        raise InputError(f"{path}: not a readable ROS 2 bag ({type(exc).__name__}: {_one_line(exc)})") from None
