"""MCAP (ROS 2 bag) input and output, without a ROS install (``mcap`` + ``mcap-ros2-support``).

Reading (:func:`read_mcap`) accepts either of

- MANO keypoints as ``std_msgs/msg/Float32MultiArray`` (63 numbers = 21 x 3, metres, MANO order) on a topic
  (default ``/ingress/mano``, as in ETH's glove pipeline); times from the messages' log times; the result needs
  retargeting;
- ``sensor_msgs/msg/JointState`` whose names include the 11 hand joints (joint-table names), already in joint
  space: actuator space unless the convention is ``"total"`` (the real hand's total angle, halved on the nine
  rolling joints); times from the header stamps (the log times if any stamp is zero); no retargeting.

The keypoint topic wins when present; otherwise the first JointState topic carrying the 11 hand joints is used
(name it with ``topic=`` to pick one).

Writing (:func:`write_mcap`) stores a retargeted trajectory as JointState (actuator space) plus, optionally, the
keypoints it came from, so a user can inspect it in Foxglove or read it back with ``mcap_ros2``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import struct
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from vqace.data.recording import NUM_KEYPOINTS, Recording, check_fingers_move
from vqace.errors import InputError
from vqace.hand import joints as J

log = logging.getLogger(__name__)

DEFAULT_TOPIC = "/ingress/mano"
DEFAULT_JOINT_TOPIC = "/joint_states"
FLOAT32_MULTI_ARRAY = "std_msgs/msg/Float32MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"
JOINTSTATE_CONVENTIONS = ("actuator", "total")
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}

# Full ROS 2 message definitions in the concatenated form rosbag2 writes (what mcap-ros2-support parses).
_SEP = "\n" + "=" * 80 + "\n"
FLOAT32_MULTI_ARRAY_DEF = _SEP.join(
    [
        "# Please look at the MultiArrayLayout message definition for\n"
        "# documentation on all multiarrays.\n\n"
        "MultiArrayLayout  layout        # specification of data layout\n"
        "float32[]         data          # array of data\n",
        "MSG: std_msgs/MultiArrayLayout\n"
        "MultiArrayDimension[] dim # Array of dimension properties\n"
        "uint32 data_offset        # padding elements at front of data\n",
        "MSG: std_msgs/MultiArrayDimension\n"
        "string label   # label of given dimension\n"
        "uint32 size    # size of given dimension (in type units)\n"
        "uint32 stride  # stride of given dimension\n",
    ]
)
JOINT_STATE_DEF = _SEP.join(
    [
        "# This is a message that holds data to describe the state of a set of torque controlled joints.\n"
        "std_msgs/Header header\n\n"
        "string[] name\n"
        "float64[] position\n"
        "float64[] velocity\n"
        "float64[] effort\n",
        "MSG: std_msgs/Header\n"
        "# Standard metadata for higher-level stamped data types.\n"
        "builtin_interfaces/Time stamp\n"
        "string frame_id\n",
        "MSG: builtin_interfaces/Time\n"
        "# This message communicates ROS Time defined here:\n"
        "int32 sec\n"
        "uint32 nanosec\n",
    ]
)


def _norm_type(name: str) -> str:
    """``std_msgs/Float32MultiArray`` and ``std_msgs/msg/Float32MultiArray`` -> the latter."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def _mcap_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError

    # A corrupt file surfaces from the parser and its decompressors as any of these (found by fuzzing,
    # tests/test_mcap.py), besides McapError itself. lz4 raises RuntimeError on a corrupt frame.
    errors: tuple[type[BaseException], ...] = (
        McapError, OSError, struct.error, ValueError, KeyError, IndexError, EOFError, UnicodeDecodeError,
        AssertionError, OverflowError, TypeError, AttributeError, NameError, MemoryError, RuntimeError,
    )  # fmt: skip
    try:
        from zstandard import ZstdError

        errors += (ZstdError,)
    except ImportError:  # zstandard is optional for mcap (uncompressed files)
        pass
    return errors


def list_topics(path: str | Path) -> dict[str, str]:
    """Topics of an MCAP file and their message types (``{topic: "pkg/msg/Type"}``).

    Raises:
        InputError: the file cannot be opened or is not a valid MCAP file.
    """
    path = Path(path)
    with _open(path) as f:
        return {topic: typ for topic, (typ, _) in _topics(path, f).items()}


class _PastEndOfFile(ValueError):
    """A record length in a corrupt file points past the end of the file."""


class _BoundedFile:
    """A read-only binary file whose ``read(n)`` refuses an ``n`` past the end of the file.

    A corrupt length field would otherwise make the mcap reader allocate that many bytes (MemoryError, or gigabytes
    of memory) before finding out the data is not there.
    """

    def __init__(self, raw, size: int) -> None:
        self._raw, self._size = raw, size

    def read(self, n: int = -1) -> bytes:
        if n is not None and n > self._size - self._raw.tell():
            raise _PastEndOfFile(f"a record of {n} bytes runs past the end of the file")
        return self._raw.read(n)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def close(self) -> None:
        self._raw.close()

    def __enter__(self) -> _BoundedFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open(path: Path) -> _BoundedFile:
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected an .mcap file")
    try:
        return _BoundedFile(open(path, "rb"), path.stat().st_size)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None


def _reader(f):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    return make_reader(f, decoder_factories=[DecoderFactory()])


MCAP_MAGIC = b"\x89MCAP0\r\n"


def _check_magic(path: Path, f) -> None:
    try:
        head = f.read(len(MCAP_MAGIC))
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - len(MCAP_MAGIC)))
        tail = f.read(len(MCAP_MAGIC))
        f.seek(0)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if head != MCAP_MAGIC:
        raise InputError(f"{path}: not an MCAP file (no MCAP magic bytes at the start)")
    if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        raise InputError(f"{path}: truncated MCAP file (no closing magic bytes: was the recording cut short?)")


def _topics(path: Path, f) -> dict[str, tuple[str, object]]:
    """``{topic: (message type, mcap Schema or None)}``."""
    _check_magic(path, f)
    try:
        reader = _reader(f)
        summary = reader.get_summary()
        topics: dict[str, tuple[str, object]] = {}
        if summary is not None and summary.channels:
            for ch in summary.channels.values():
                schema = summary.schemas.get(ch.schema_id)
                topics[ch.topic] = (_norm_type(schema.name) if schema is not None else "", schema)
        else:  # a file written without a summary section: scan it
            f.seek(0)
            for schema, channel, _ in _reader(f).iter_messages(log_time_order=False):
                topics.setdefault(channel.topic, (_norm_type(schema.name) if schema is not None else "", schema))
    except _mcap_errors() as exc:
        raise InputError(f"{path}: not a valid MCAP file ({type(exc).__name__}: {_one_line(exc)})") from None
    return topics


def _check_schema(path: Path, topic: str, schema) -> None:
    """Parse a topic's ROS 2 message definition up front, so a corrupt one is one clear line.

    The vendored rosidl parser raises assorted types (NameError included) and prints its complaints to stderr;
    both are caught here.
    """
    from mcap_ros2._dynamic import generate_dynamic

    if schema is None:
        raise InputError(f"{path}: topic {topic!r} has no schema (message definition)")
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            generate_dynamic(schema.name, schema.data.decode())
    except Exception as exc:  # noqa: BLE001 - third-party parser, arbitrary error types
        raise InputError(f"{path}: the message definition of topic {topic!r} ({schema.name}) cannot be parsed "
                         f"({type(exc).__name__}: {_one_line(exc)})") from None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def _decoded(path: Path, f, topic: str):
    f.seek(0)
    try:
        yield from _reader(f).iter_decoded_messages(topics=[topic], log_time_order=True)
    except _mcap_errors() as exc:
        raise InputError(f"{path}: cannot decode topic {topic!r} ({type(exc).__name__}: {_one_line(exc)})") from None


def check_reader_args(jointstate_convention: str, units: str | None, hand: str | None) -> None:
    """Validate the options every topic reader (MCAP, ROS 2 bag) takes; InputError naming the flag."""
    if jointstate_convention not in JOINTSTATE_CONVENTIONS:
        raise InputError(
            f"--jointstate-convention: expected one of {JOINTSTATE_CONVENTIONS}, got {jointstate_convention!r}"
        )
    if units is not None and units not in UNIT_SCALE:
        raise InputError(f"--units: expected one of {tuple(UNIT_SCALE)} for MCAP keypoints, got {units!r}")
    if hand not in (None, "right", "left"):
        raise InputError(f"--hand: expected right or left, got {hand!r}")


def select_topic(
    path: Path, topic: str, topics: dict[str, str], has_hand_joints: Callable[[str], bool]
) -> str:
    """The topic to read: ``topic`` when the file has it, else the first JointState topic with the 11 hand joints.

    Args:
        path: the file, for messages.
        topic: the asked-for topic (``--topic``).
        topics: ``{topic: message type}`` of the file, in file order (types normalised, ``pkg/msg/Type``).
        has_hand_joints: whether a JointState topic's first message names the 11 hand joints.

    Raises:
        InputError: no such topic and no usable JointState (the message lists the topics found).
    """
    if topic in topics:
        return topic
    for name, typ in topics.items():
        if typ == JOINT_STATE and has_hand_joints(name):
            return name
    found = ", ".join(f"{t} ({ty or 'no schema'})" for t, ty in topics.items()) or "none"
    raise InputError(
        f"{path}: no topic {topic!r} ({FLOAT32_MULTI_ARRAY}, 63 numbers) and no {JOINT_STATE} with the "
        f"11 hand joints; topics found: {found}"
    )


def names_hand_joints(msg: Any) -> bool:
    """Whether a decoded JointState message names all 11 hand joints."""
    return set(J.JOINT_NAMES) <= set(msg.name)


def recording_from_messages(
    path: Path,
    topic: str,
    typ: str,
    messages: Iterable[tuple[int, Any]],
    *,
    jointstate_convention: str = "actuator",
    hand: str | None = None,
    units: str | None = None,
    allow_static: bool = False,
    source_kind: str = "mcap",
) -> Recording:
    """A :class:`Recording` from one topic's decoded messages, whatever container they came from.

    Args:
        path: the file, for messages and the Recording.
        topic: the topic read.
        typ: its message type (``std_msgs/msg/Float32MultiArray`` keypoints or ``sensor_msgs/msg/JointState``).
        messages: ``(log time ns, decoded message)`` pairs in file order; a message is anything with the ROS
            fields as attributes (``data``, ``layout.data_offset``; ``name``, ``position``, ``header.stamp``).
        jointstate_convention, hand, units, allow_static: as for :func:`read_mcap`.
        source_kind: the ``convention`` prefix (``"mcap"`` gives ``mcap_mano`` / ``mcap_jointstate``).

    Raises:
        InputError: wrong type, sizes, NaN, too few messages, static fingers.
    """
    if typ == FLOAT32_MULTI_ARRAY:
        times, kp, notes = keypoints_from_messages(path, topic, messages)
        kp = kp * UNIT_SCALE[units or "m"]
        check_fingers_move(kp, str(path), allow_static=allow_static, notes=notes)
        if hand == "left":
            kp = kp * np.array([-1.0, 1.0, 1.0])
            notes.append("left hand mirrored into the right-hand frame (x -> -x)")
        return Recording(path, times, keypoints=kp, hand=hand or "right", convention=f"{source_kind}_mano",
                         notes=notes)
    if typ == JOINT_STATE:
        times, q, notes = joint_states_from_messages(path, topic, messages, jointstate_convention)
        return Recording(path, times, joints=q, hand=hand or "right", convention=f"{source_kind}_jointstate",
                         notes=notes)
    raise InputError(f"{path}: topic {topic!r} has type {typ or 'unknown'}, expected {FLOAT32_MULTI_ARRAY} "
                     f"(MANO keypoints) or {JOINT_STATE}")


def read_mcap(
    path: str | Path,
    *,
    topic: str = DEFAULT_TOPIC,
    jointstate_convention: str = "actuator",
    hand: str | None = None,
    units: str | None = None,
    allow_static: bool = False,
) -> Recording:
    """Read hand keypoints or hand joint states from an MCAP file.

    Args:
        path: the ``.mcap`` file.
        topic: the keypoint topic (Float32MultiArray, 63 numbers) or a JointState topic.
        jointstate_convention: ``"actuator"`` (values are MuJoCo ctrl of the P0-convention hand) or ``"total"``
            (the real hand's total angle: halved on the nine rolling joints).
        hand: ``"left"`` mirrors keypoints into the right-hand frame (x -> -x); None or ``"right"`` keeps them.
        units: length unit of the keypoints, ``"m"`` (default), ``"cm"`` or ``"mm"``.
        allow_static: accept keypoints whose fingers do not move relative to the wrist (otherwise refused, as
            for BVH files).

    Returns:
        A :class:`Recording` with ``keypoints`` (T, 21, 3) or ``joints`` (T, 11); ``times`` (T,) from 0.

    Raises:
        InputError: one line naming the file and the problem (not MCAP, no usable topic, wrong sizes, NaN, ...).
    """
    path = Path(path)
    check_reader_args(jointstate_convention, units, hand)
    with _open(path) as f:
        topics = _topics(path, f)

        def has_hand_joints(name: str) -> bool:
            _check_schema(path, name, topics[name][1])
            return _has_hand_joints(path, f, name)

        chosen = select_topic(path, topic, {t: ty for t, (ty, _) in topics.items()}, has_hand_joints)
        typ, schema = topics[chosen]
        if typ in (FLOAT32_MULTI_ARRAY, JOINT_STATE):
            _check_schema(path, chosen, schema)
        messages = ((item.message.log_time, item.decoded_message) for item in _decoded(path, f, chosen))
        rec = recording_from_messages(path, chosen, typ, messages, jointstate_convention=jointstate_convention,
                                      hand=hand, units=units, allow_static=allow_static, source_kind="mcap")
    log.info("%s: %d frames over %.2f s from %s (%s)", path, rec.num_frames, rec.duration, chosen, typ)
    return rec


def _has_hand_joints(path: Path, f, topic: str) -> bool:
    for item in _decoded(path, f, topic):
        return names_hand_joints(item.decoded_message)
    return False


def _finish_times(
    path: Path, stamps_ns: np.ndarray, values: np.ndarray, topic: str
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Sort by time, drop repeated stamps, check there is something to resample."""
    notes: list[str] = []
    order = np.argsort(stamps_ns, kind="stable")
    stamps_ns, values = stamps_ns[order], values[order]
    keep = np.concatenate([[True], np.diff(stamps_ns) > 0])
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} messages on {topic} with a repeated timestamp")
        stamps_ns, values = stamps_ns[keep], values[keep]
    if stamps_ns.shape[0] < 2:
        raise InputError(
            f"{path}: topic {topic!r} has {stamps_ns.shape[0]} message(s) with distinct times; need at least 2"
        )
    times = (stamps_ns - stamps_ns[0]).astype(np.float64) * 1e-9
    return times, values, notes


def keypoints_from_messages(
    path: Path, topic: str, messages: Iterable[tuple[int, Any]]
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Float32MultiArray keypoint messages -> times (T,) s from 0, keypoints (T, 21, 3) file units, notes.

    Args:
        messages: ``(log time ns, decoded message)`` pairs; times are the log times.
    """
    stamps, rows = [], []
    n = NUM_KEYPOINTS * 3
    for k, (log_time, msg) in enumerate(messages):
        data = np.asarray(msg.data, dtype=np.float64)
        offset = int(getattr(getattr(msg, "layout", None), "data_offset", 0) or 0)
        data = data[offset:]  # MultiArrayLayout: padding elements at the front
        if data.shape != (n,):
            raise InputError(f"{path}: message {k} on {topic!r} has {data.size} numbers, expected {n} "
                             f"({NUM_KEYPOINTS} MANO keypoints x 3)")
        if not np.isfinite(data).all():
            raise InputError(f"{path}: message {k} on {topic!r} contains NaN or inf")
        stamps.append(log_time)
        rows.append(data)
    if not rows:
        raise InputError(f"{path}: topic {topic!r} has no messages")
    times, values, notes = _finish_times(path, np.asarray(stamps, dtype=np.int64), np.stack(rows), topic)
    return times, values.reshape(-1, NUM_KEYPOINTS, 3), notes


def joint_states_from_messages(
    path: Path, topic: str, messages: Iterable[tuple[int, Any]], convention: str
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """JointState messages -> times (T,) s from 0, q (T, 11) actuator space (clipped, noted), notes.

    Args:
        messages: ``(log time ns, decoded message)`` pairs; times are the header stamps (the log times when any
            message lacks a stamp).
        convention: ``"actuator"`` or ``"total"`` (halved on the nine rolling joints).
    """
    stamps, log_times, rows = [], [], []
    for k, (log_time, msg) in enumerate(messages):
        names = list(msg.name)
        missing = [n for n in J.JOINT_NAMES if n not in names]
        if missing:
            raise InputError(f"{path}: JointState message {k} on {topic!r} lacks the hand joints {', '.join(missing)}")
        pos = np.asarray(msg.position, dtype=np.float64)
        if pos.shape[0] != len(names):
            raise InputError(f"{path}: JointState message {k} on {topic!r} has {pos.shape[0]} positions "
                             f"for {len(names)} names")
        q = pos[[names.index(n) for n in J.JOINT_NAMES]]
        if not np.isfinite(q).all():
            raise InputError(f"{path}: JointState message {k} on {topic!r} contains NaN or inf")
        stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
        log_times.append(log_time)
        rows.append(q)
    if not rows:
        raise InputError(f"{path}: topic {topic!r} has no messages")
    # Header stamps when every message has one; mixing them with log times would misplace frames.
    stamped = all(s > 0 for s in stamps)
    times, q, notes = _finish_times(path, np.asarray(stamps if stamped else log_times, dtype=np.int64),
                                    np.stack(rows), topic)
    if not stamped:
        notes.append(f"{topic}: times from the log times (not every message has a header stamp)")
    if convention == "total":
        q = J.from_total_angle(q)
    outside = (q < J.CTRL_LOW - 1e-6) | (q > J.CTRL_HIGH + 1e-6)
    if outside.any():
        frac = float(outside.mean())
        hint = ""
        if convention == "actuator" and np.any(q > J.CTRL_HIGH * 1.2 + 1e-3):
            hint = (" (values far above the ctrl ranges: is it the real hand's total angle? "
                    "try --jointstate-convention total)")
        notes.append(f"clipped {frac:.1%} of joint values to the ctrl ranges{hint}")
        log.warning("%s: %s", path, notes[-1])
        q = J.clip_to_range(q)
    return times, q, notes


def write_mcap(
    path: str | Path,
    times: np.ndarray,
    q: np.ndarray,
    *,
    keypoints: np.ndarray | None = None,
    joint_topic: str = DEFAULT_JOINT_TOPIC,
    keypoint_topic: str = DEFAULT_TOPIC,
    start_ns: int = 0,
    metadata: dict[str, str] | None = None,
) -> Path:
    """Write a hand trajectory as ROS 2 messages: JointState (actuator space) and optionally the keypoints.

    Args:
        path: the ``.mcap`` file to write (its folder must exist).
        times: (T,) seconds, increasing.
        q: (T, 11) joint positions in actuator space, joint-table order.
        keypoints: (T, 21, 3) MANO keypoints in metres, or None.
        joint_topic: topic of the ``sensor_msgs/msg/JointState`` messages.
        keypoint_topic: topic of the ``std_msgs/msg/Float32MultiArray`` keypoint messages.
        start_ns: log time (ns since the UNIX epoch) of frame 0.
        metadata: extra string key/values for the file's ``vqace`` metadata record.

    Returns:
        ``path``.
    """
    from mcap_ros2.writer import Writer

    path = Path(path)
    times = np.asarray(times, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != J.NUM_JOINTS or times.shape != (q.shape[0],):
        raise ValueError(f"q: expected (T, {J.NUM_JOINTS}) with times (T,), got {q.shape} and {times.shape}")
    if keypoints is not None:
        keypoints = np.asarray(keypoints, dtype=np.float32)
        if keypoints.shape != (q.shape[0], NUM_KEYPOINTS, 3):
            raise ValueError(f"keypoints: expected ({q.shape[0]}, {NUM_KEYPOINTS}, 3), got {keypoints.shape}")
    stamps = start_ns + np.round(times * 1e9).astype(np.int64)
    names = list(J.JOINT_NAMES)
    layout = {
        "dim": [
            {"label": "keypoint", "size": NUM_KEYPOINTS, "stride": NUM_KEYPOINTS * 3},
            {"label": "xyz", "size": 3, "stride": 3},
        ],
        "data_offset": 0,
    }
    with open(path, "wb") as f, Writer(f) as writer:
        js_schema = writer.register_msgdef(JOINT_STATE, JOINT_STATE_DEF)
        kp_schema = None
        if keypoints is not None:
            kp_schema = writer.register_msgdef(FLOAT32_MULTI_ARRAY, FLOAT32_MULTI_ARRAY_DEF)
        record = {"convention": J.CONVENTION, "joint_names": ",".join(names), "format_version": str(J.FORMAT_VERSION)}
        record.update(metadata or {})
        writer.add_metadata("vqace", record)
        for t in range(q.shape[0]):
            ns = int(stamps[t])
            sec, nanosec = divmod(ns, 1_000_000_000)
            msg = {
                "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": "hand"},
                "name": names,
                "position": q[t].tolist(),
                "velocity": [],
                "effort": [],
            }
            writer.write_message(joint_topic, js_schema, msg, log_time=ns, publish_time=ns, sequence=t)
            if kp_schema is not None:
                kp_msg = {"layout": layout, "data": keypoints[t].ravel().tolist()}
                writer.write_message(keypoint_topic, kp_schema, kp_msg, log_time=ns, publish_time=ns, sequence=t)
    log.info("wrote %s: %d frames on %s%s", path, q.shape[0], joint_topic,
             f" and {keypoint_topic}" if keypoints is not None else "")
    return path
