"""Keypoint arrays (.npz): schema checks with one-line errors, units, hands, and the --keypoints round trip."""

from __future__ import annotations

import numpy as np
import pytest

from vqace.data.keypoint_npz import read_keypoint_npz
from vqace.errors import InputError


def moving_hand(T: int = 40, seed: int = 0) -> np.ndarray:
    """(T, 21, 3) metres: a fixed hand shape whose fingertips move a few centimetres."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.04, size=(21, 3))
    base[0] = 0.0
    base[9] = [0.0, 0.09, 0.0]  # wrist -> middle MCP: a hand frame
    base[5], base[17] = [-0.02, 0.085, 0.0], [0.035, 0.075, 0.0]
    kp = np.repeat(base[None], T, axis=0)
    kp[:, [4, 8, 12, 16, 20], 2] += 0.03 * np.sin(np.linspace(0, 3, T))[:, None]
    return kp


def test_fps_and_timestamps(tmp_path):
    kp = moving_hand()
    np.savez(tmp_path / "a.npz", keypoints=kp, fps=30)
    rec = read_keypoint_npz(tmp_path / "a.npz")
    np.testing.assert_array_equal(rec.keypoints, kp)
    np.testing.assert_allclose(rec.times, np.arange(40) / 30)
    assert rec.hand == "right" and rec.convention == "keypoints_npz" and "units m (the default)" in rec.notes
    stamps = 100.0 + np.cumsum(np.random.default_rng(1).uniform(0.01, 0.05, 40))
    np.savez(tmp_path / "b.npz", keypoints=kp.astype(np.float32), timestamps=stamps)
    rec = read_keypoint_npz(tmp_path / "b.npz")
    np.testing.assert_allclose(rec.times, stamps - stamps[0])


def test_units_and_hand(tmp_path):
    kp = moving_hand()
    np.savez(tmp_path / "mm.npz", keypoints=kp * 1000, fps=30, units="mm")
    np.testing.assert_allclose(read_keypoint_npz(tmp_path / "mm.npz").keypoints, kp)
    rec = read_keypoint_npz(tmp_path / "mm.npz", units="cm")  # the flag overrides the file, with a note
    np.testing.assert_allclose(rec.keypoints, kp * 10)
    assert "units cm (given; the file says mm)" in rec.notes
    np.savez(tmp_path / "left.npz", keypoints=kp * np.array([-1.0, 1, 1]), fps=30, hand="left")
    rec = read_keypoint_npz(tmp_path / "left.npz")
    assert rec.hand == "left" and any("mirrored" in n for n in rec.notes)
    np.testing.assert_allclose(rec.keypoints, kp)
    with pytest.raises(InputError, match=r"left.npz: holds a left hand \('hand' entry\); --hand right asks for"):
        read_keypoint_npz(tmp_path / "left.npz", hand="right")
    np.savez(tmp_path / "plain.npz", keypoints=kp, fps=30)
    assert read_keypoint_npz(tmp_path / "plain.npz", hand="left").hand == "left"  # no entry: --hand says


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"fps": 30}, r"no 'keypoints' entry \(expected \(T, 21, 3\) MANO-order keypoints; found fps\)"),
        ({"keypoints": np.zeros((5, 20, 3)), "fps": 30}, r"'keypoints' has shape \(5, 20, 3\), expected \(T, 21, 3\)"),
        ({"keypoints": np.zeros((1, 21, 3)), "fps": 30}, r"'keypoints' has 1 frame\(s\); need at least 2"),
        ({"keypoints": "nan"}, r"'keypoints' must hold numbers, got dtype <U3"),
        ({"keypoints": "NAN_AT", "fps": 30}, r"'keypoints' has a NaN or infinite value \(first at index \(3, 7, 1\)\)"),
        ({"keypoints": None}, r"neither 'fps' nor 'timestamps'; give exactly one"),
        ({"keypoints": None, "fps": 30, "timestamps": np.arange(40.0)}, r"both 'fps' and 'timestamps'"),
        ({"keypoints": None, "fps": -5}, r"'fps' must be one positive number, got -5"),
        ({"keypoints": None, "fps": [30, 30]}, r"'fps' must be one positive number"),
        ({"keypoints": None, "timestamps": np.arange(39.0)}, r"'timestamps' has shape \(39,\), expected \(40,\)"),
        ({"keypoints": None, "timestamps": np.r_[0.0, 2.0, np.arange(2.0, 40)]},
         r"'timestamps' must increase strictly \(seconds\); frame 2 is at 2, after 2"),
        ({"keypoints": None, "fps": 30, "units": "inch"}, r"'units' is 'inch'; expected one of m, cm, mm"),
        ({"keypoints": None, "fps": 30, "units": 3}, r"'units' must be a string"),
        ({"keypoints": None, "fps": 30, "hand": "both"}, r"'hand' is 'both'; expected right or left"),
    ],
)
def test_schema_errors_one_line(tmp_path, arrays, message):
    arrays = dict(arrays)
    if arrays.get("keypoints") is None and "keypoints" in arrays:
        arrays["keypoints"] = moving_hand()
    elif isinstance(arrays.get("keypoints"), str) and arrays["keypoints"] == "NAN_AT":
        kp = moving_hand()
        kp[3, 7, 1] = np.nan
        arrays["keypoints"] = kp
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputError, match=message) as exc:
        read_keypoint_npz(tmp_path / "bad.npz")
    assert str(exc.value).startswith(str(tmp_path / "bad.npz") + ": ") and "\n" not in str(exc.value)


def test_not_an_npz_and_pickles_refused(tmp_path):
    (tmp_path / "x.npz").write_text("hello")
    with pytest.raises(InputError, match=r"x.npz: not a NumPy .npz archive"):
        read_keypoint_npz(tmp_path / "x.npz")
    np.savez(tmp_path / "obj.npz", keypoints=np.array([{"a": 1}], dtype=object), fps=30)
    with pytest.raises(InputError, match=r"obj.npz: cannot read the .npz \(.*allow_pickle"):
        read_keypoint_npz(tmp_path / "obj.npz")


def test_static_fingers_refused(tmp_path):
    kp = np.repeat(moving_hand(1), 30, axis=0) + np.linspace(0, 0.2, 30)[:, None, None]  # the hand moves, fingers not
    np.savez(tmp_path / "still.npz", keypoints=kp, fps=30)
    with pytest.raises(InputError, match=r"still.npz: the fingers do not move.*--allow-static"):
        read_keypoint_npz(tmp_path / "still.npz")
    assert read_keypoint_npz(tmp_path / "still.npz", allow_static=True).num_frames == 30


def test_round_trip_of_episode_keypoints_gives_the_same_joints(tmp_path):
    """The keypoints an episode stores (float32, at the output fps), saved as an .npz with that fps, convert back to
    the same joints (the converter's read + resample + retarget path, without lerobot; the full dataset round trip is
    the slow test below)."""
    from vqace.data.bvh import read_bvh
    from vqace.data.convert import ConvertOptions, convert_recording
    from vqace.data.retarget import Retargeter
    from vqace.data.synthetic import write_synthetic_bvh

    opts = ConvertOptions(fps=50, keypoints=True)
    rt = Retargeter()
    ep = convert_recording(read_bvh(write_synthetic_bvh(tmp_path / "take.bvh", seconds=2.0, fps=60.0, seed=3)),
                            opts, lambda: rt)
    np.savez(tmp_path / "take_kp.npz", keypoints=ep.keypoints, fps=50)
    back = convert_recording(read_keypoint_npz(tmp_path / "take_kp.npz"), opts, lambda: rt)
    np.testing.assert_allclose(back.keypoints, ep.keypoints, atol=1e-6)  # the same frames, not moved
    np.testing.assert_allclose(back.q, ep.q, atol=1e-4)


@pytest.mark.slow
def test_round_trip_of_stored_keypoints_gives_the_same_joints(tmp_path):
    """observation.keypoints that --keypoints stores, saved as an .npz with the dataset's fps, converts back to the
    same joint trajectory (measured 2026-12-17: max |dq| 1e-6 rad)."""
    import pandas as pd

    from vqace.data.convert import ConvertOptions, convert
    from vqace.data.synthetic import write_synthetic_bvh

    bvh = write_synthetic_bvh(tmp_path / "take.bvh", seconds=2.0, fps=60.0, seed=3)
    convert([bvh], tmp_path / "ds", ConvertOptions(fps=50, keypoints=True))
    frame = pd.read_parquet(tmp_path / "ds" / "data" / "chunk-000" / "file-000.parquet")
    kp = np.stack([np.stack(list(map(np.asarray, row))) for row in frame["observation.keypoints"]])  # (T, 21, 3)
    q = np.stack(frame["observation.state"].to_numpy())
    assert kp.shape == (q.shape[0], 21, 3)
    np.savez(tmp_path / "take_kp.npz", keypoints=kp, fps=50)
    convert([tmp_path / "take_kp.npz"], tmp_path / "ds2", ConvertOptions(fps=50, keypoints=True))
    frame2 = pd.read_parquet(tmp_path / "ds2" / "data" / "chunk-000" / "file-000.parquet")
    kp2 = np.stack([np.stack(list(map(np.asarray, row))) for row in frame2["observation.keypoints"]])
    q2 = np.stack(frame2["observation.state"].to_numpy())
    assert q2.shape == q.shape
    np.testing.assert_allclose(kp2, kp, atol=1e-6)  # the same frames, not resampled
    np.testing.assert_allclose(q2, q, atol=1e-4)  # the same joints
