"""ROS 2 sqlite3 bags (.db3) through rosbags: the MCAP reader's topic handling, bag folders and bare .db3 files."""

from __future__ import annotations

import numpy as np
import pytest

from vqace.data import mcap_io as M
from vqace.data.rosbag_io import is_bag_folder, list_bag_topics, read_rosbag
from vqace.errors import InputError
from vqace.hand import joints as J

pytest.importorskip("rosbags")


def _store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def write_bag(path, topics: dict[str, tuple[str, list[tuple[int, object]]]]):
    """topics: {topic: (msgtype, [(log time ns, message), ...])}; a rosbag2 folder with sqlite3 storage."""
    from rosbags.rosbag2 import Writer

    store = _store()
    with Writer(path, version=8) as w:
        conns = {t: w.add_connection(t, typ, typestore=store) for t, (typ, _) in topics.items()}
        rows = sorted((ns, t, msg) for t, (_, msgs) in topics.items() for ns, msg in msgs)
        for ns, t, msg in rows:
            w.write(conns[t], ns, store.serialize_cdr(msg, topics[t][0]))
    return path


def kp_msgs(kp: np.ndarray, times_ns: np.ndarray):
    store = _store()
    F, L = store.types["std_msgs/msg/Float32MultiArray"], store.types["std_msgs/msg/MultiArrayLayout"]
    return [(int(t), F(layout=L(dim=[], data_offset=0), data=k.ravel().astype(np.float32)))
            for t, k in zip(times_ns, kp)]  # fmt: skip


def js_msgs(q: np.ndarray, stamps_ns: np.ndarray, names=J.JOINT_NAMES):
    store = _store()
    JS, H, T = (store.types[n] for n in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header",
                                         "builtin_interfaces/msg/Time"))  # fmt: skip
    out = []
    for row, ns in zip(q, stamps_ns):
        sec, nsec = divmod(int(ns), 10**9)
        out.append((int(ns), JS(header=H(stamp=T(sec=sec, nanosec=nsec), frame_id=""), name=list(names),
                                position=np.asarray(row, float), velocity=np.zeros(0), effort=np.zeros(0))))
    return out


def moving_keypoints(T: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.04, size=(21, 3))
    base[0], base[9], base[5], base[17] = 0.0, [0, 0.09, 0], [-0.02, 0.085, 0], [0.035, 0.075, 0]
    kp = np.repeat(base[None], T, axis=0)
    kp[:, [4, 8, 12, 16, 20], 2] += 0.03 * np.sin(np.linspace(0, 3, T))[:, None]
    return kp


def test_keypoints_from_a_bag_folder_and_a_bare_db3(tmp_path):
    kp = moving_keypoints(30)
    t = 1_700_000_000 * 10**9 + np.arange(30) * 33_000_000
    bag = write_bag(tmp_path / "session", {M.DEFAULT_TOPIC: (M.FLOAT32_MULTI_ARRAY, kp_msgs(kp, t))})
    assert is_bag_folder(bag) and list_bag_topics(bag) == {M.DEFAULT_TOPIC: M.FLOAT32_MULTI_ARRAY}
    for path in (bag, next(bag.glob("*.db3"))):
        rec = read_rosbag(path)
        assert rec.convention == "db3_mano" and rec.joints is None
        np.testing.assert_allclose(rec.keypoints, kp, atol=1e-7)  # float32 on the wire
        np.testing.assert_allclose(rec.times, (t - t[0]) * 1e-9, atol=1e-12)
    rec = read_rosbag(bag, units="cm", hand="left", allow_static=True)  # 3 cm of motion in cm units is 0.3 mm
    np.testing.assert_allclose(rec.keypoints, kp * 0.01 * np.array([-1.0, 1, 1]), atol=1e-8)


def test_jointstate_chosen_without_the_keypoint_topic_and_named_with_topic(tmp_path):
    rng = np.random.default_rng(1)
    q = J.CTRL_LOW + (J.CTRL_HIGH - J.CTRL_LOW) * rng.uniform(size=(20, J.NUM_JOINTS))
    stamps = 5 * 10**9 + np.arange(20) * 20_000_000
    arm = ["shoulder", *J.JOINT_NAMES[::-1]]  # other joints and another order
    q_arm = np.concatenate([np.zeros((20, 1)), q[:, ::-1]], axis=1)
    bag = write_bag(tmp_path / "js", {
        "/arm/joint_states": ("sensor_msgs/msg/JointState", js_msgs(np.zeros((20, 1)), stamps, ["shoulder"])),
        "/hand/joint_states": ("sensor_msgs/msg/JointState", js_msgs(q_arm, stamps + 7, arm)),
    })  # fmt: skip
    rec = read_rosbag(bag)
    assert rec.convention == "db3_jointstate" and rec.keypoints is None
    np.testing.assert_allclose(rec.joints, q, atol=1e-12)
    np.testing.assert_allclose(rec.times, np.arange(20) * 0.02, atol=1e-12)  # header stamps
    assert read_rosbag(bag, topic="/hand/joint_states").num_frames == 20
    with pytest.raises(InputError, match=r"message 0 .*lacks the hand joints"):
        read_rosbag(bag, topic="/arm/joint_states")


def test_errors_match_the_mcap_reader(tmp_path):
    kp = moving_keypoints(5)
    bag = write_bag(tmp_path / "other", {"/ingress/wrist": (M.FLOAT32_MULTI_ARRAY, kp_msgs(kp, np.arange(5) + 1))})
    with pytest.raises(InputError, match=r"other: no topic '/ingress/mano' \(std_msgs/msg/Float32MultiArray, 63 "
                                         r"numbers\) and no sensor_msgs/msg/JointState with the 11 hand joints; "
                                         r"topics found: /ingress/wrist \(std_msgs/msg/Float32MultiArray\)"):
        read_rosbag(bag)
    short = write_bag(tmp_path / "short", {M.DEFAULT_TOPIC: (M.FLOAT32_MULTI_ARRAY, kp_msgs(kp[:, :20], [1, 2, 3, 4, 5]))})
    with pytest.raises(InputError, match=r"message 0 on '/ingress/mano' has 60 numbers, expected 63"):
        read_rosbag(short)
    (tmp_path / "x.db3").write_text("not sqlite")
    with pytest.raises(InputError, match=r"x.db3: not an SQLite database"):
        read_rosbag(tmp_path / "x.db3")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: a folder without metadata.yaml, not a ROS 2 bag"):
        read_rosbag(tmp_path / "empty")
    still = write_bag(tmp_path / "still", {M.DEFAULT_TOPIC: (M.FLOAT32_MULTI_ARRAY,
                                                              kp_msgs(np.repeat(kp[:1], 5, 0), np.arange(5) + 1))})
    with pytest.raises(InputError, match=r"still: the fingers do not move.*--allow-static"):
        read_rosbag(still)


def test_repeated_samples_in_a_200hz_bag_are_noted_by_the_converter(tmp_path):
    """Messages at 200 Hz whose keypoints change at about 26 Hz (tracker slower than the publisher)."""
    from vqace.data.convert import ConvertOptions, convert_recording
    from vqace.data.retarget import Retargeter

    fresh = moving_keypoints(27, seed=2)
    t = np.arange(200) * 5_000_000
    kp = fresh[np.minimum((np.arange(200) * 26) // 200, 26)]  # each sample repeated 7 or 8 times
    bag = write_bag(tmp_path / "fast", {M.DEFAULT_TOPIC: (M.FLOAT32_MULTI_ARRAY, kp_msgs(kp, t))})
    rec = read_rosbag(bag)
    assert rec.num_frames == 200
    ep = convert_recording(rec, ConvertOptions(fps=50), lambda: Retargeter())
    assert any("of 200 messages repeat the previous sample" in n for n in ep.info["notes"]), ep.info["notes"]
