"""`vqace-convert-glove` end to end: real console script, real readers/retargeter/lerobot; bad inputs exit 2 cleanly."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vqace import keys as K
from vqace.data import convert as C
from vqace.data import lerobot_writer as W
from vqace.data import mcap_io as M
from vqace.hand import joints as J

REPO = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).parent / "vqace-convert-glove"
BAD = REPO / "tests" / "bad_inputs"
BAD_BVH = ["truncated", "garbage", "no_motion", "nan", "zero_frametime", "negative_frametime", "no_hand_joints",
           "static_fingers"]  # fmt: skip
FPS = 50


def run_cli(*args, env=None):
    """Run the installed console script (what a user runs); returns CompletedProcess."""
    cmd = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "vqace.data.convert"]
    full_env = {**os.environ, "HF_HUB_OFFLINE": "1", **(env or {})}
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, env=full_env, timeout=300)


def synthetic(path: Path, seconds: float, seed: int, fps: float = 60.0) -> Path:
    from vqace.data.synthetic import write_synthetic_bvh

    return write_synthetic_bvh(path, seconds=seconds, fps=fps, seed=seed)


def joint_state_mcap(path: Path, T: int = 90, rate: float = 30.0, total: bool = False) -> tuple[Path, np.ndarray]:
    """A JointState-only MCAP of a smooth trajectory inside the ctrl ranges (actuator space)."""
    t = np.arange(T) / rate
    phase = np.linspace(0, 2 * np.pi, J.NUM_JOINTS, endpoint=False)
    q = J.CTRL_LOW + (J.CTRL_HIGH - J.CTRL_LOW) * (0.5 + 0.4 * np.sin(2 * np.pi * 0.5 * t[:, None] + phase))
    M.write_mcap(path, t, J.to_total_angle(q) if total else q)
    return path, q


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    a = synthetic(d / "grasp_a.bvh", 2.0, seed=1)
    (d / "sub").mkdir()
    b = synthetic(d / "sub" / "wave_b.bvh", 1.5, seed=2)
    js, q = joint_state_mcap(d / "js.mcap")
    return d, a, b, js, q


@pytest.fixture(scope="module")
def converted(recordings, tmp_path_factory):
    """One conversion of a file + a folder (2 BVH in all), with keypoints, via the real console script."""
    d, a, b, js, q = recordings
    out = tmp_path_factory.mktemp("out") / "ds"
    r = run_cli(d / "grasp_a.bvh", d / "sub", "--out", out, "--keypoints")
    assert r.returncode == 0, r.stderr
    return out, r


def test_help_documents_every_flag():
    r = run_cli("--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    parser = C.build_parser()
    for action in parser._actions:
        for opt in action.option_strings:
            assert opt in text, opt
        assert action.help and len(action.help) > 10, action.dest
    for flag in ("--out", "--fps", "--hand", "--units", "--convention", "--allow-static", "--scale", "--hand-model",
                 "--topic", "--jointstate-convention", "--task", "--repo-id", "--push-to-hub", "--export-mcap",
                 "--keypoints", "--overwrite"):  # fmt: skip
        assert flag in text


def test_convert_reloads_with_lerobot(converted, recordings):
    out, r = converted
    d, a, b, _, _ = recordings
    assert "wrote 2 episodes" in r.stdout and str(out) in r.stdout and "retarget error" in r.stdout
    from vqace.data.bvh import read_bvh

    LeRobotDataset = W.lerobot_dataset_cls()
    ds = LeRobotDataset("local/ds", root=out, delta_timestamps={K.ACTION: [k / FPS for k in range(1, 51)]})
    assert ds.num_episodes == 2 and ds.fps == FPS
    lengths = []
    for path in (a, b):  # Output frames = floor((rows - 1) * frame_time * fps) + 1
        rec = read_bvh(path)
        lengths.append(math.floor((rec.num_frames - 1) * (rec.times[1] - rec.times[0]) * FPS + 1e-9) + 1)
    assert len(ds) == sum(lengths)
    item = ds[0]
    assert item[K.ACTION].shape == (50, 11) and item[K.KEYPOINTS].shape == (21, 3)
    assert item[K.TASK] == "grasp_a" and ds[lengths[0]][K.TASK] == "wave_b"
    states = np.stack([ds.hf_dataset[i][K.STATE].numpy() for i in range(lengths[0])])
    assert (states >= J.CTRL_LOW - 1e-6).all() and (states <= J.CTRL_HIGH + 1e-6).all()
    assert np.ptp(states, axis=0).max() > 0.1  # the synthetic hand moves, so the retargeted joints do
    rec = W.check_dataset_compat(out, fps=FPS)
    from vqace.hand.model import hand_model_hash

    assert rec["hand_model_hash"] == hand_model_hash() and rec["keypoints"] is True
    assert [e["task"] for e in rec["episodes"]] == ["grasp_a", "wave_b"]
    assert all(e["retarget_err_mean_mm"] >= 0 for e in rec["episodes"])
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # the temporary folder is gone


def test_joint_state_mcap_no_retargeting(tmp_path):
    path, q = joint_state_mcap(tmp_path / "total.mcap", total=True)
    out = tmp_path / "ds"
    assert C.main([str(path), "--out", str(out), "--jointstate-convention", "total", "--task", "pour"]) == 0
    ds = W.lerobot_dataset_cls()("local/ds", root=out)
    states = np.stack([ds.hf_dataset[i][K.STATE].numpy() for i in range(len(ds))])
    # 90 rows at 30 Hz -> floor(89 / 30 * 50) + 1 frames, linear interpolation of the joint values
    assert states.shape == (math.floor(89 / 30 * 50) + 1, 11)
    t = np.arange(len(states)) / 50
    expect = np.stack([np.interp(t, np.arange(90) / 30, q[:, j]) for j in range(11)], axis=1)
    np.testing.assert_allclose(states, expect, atol=1e-5)
    assert ds[0][K.TASK] == "pour"


def test_export_mcap_round_trip(tmp_path, recordings):
    _, a, _, _, _ = recordings
    out, export = tmp_path / "ds", tmp_path / "traj.mcap"
    assert C.main([str(a), "--out", str(out), "--export-mcap", str(export)]) == 0
    ds = W.lerobot_dataset_cls()("local/ds", root=out)
    states = np.stack([ds.hf_dataset[i][K.STATE].numpy() for i in range(len(ds))])
    back = M.read_mcap(export, topic=M.DEFAULT_JOINT_TOPIC)
    np.testing.assert_allclose(back.joints, states, atol=1e-6)
    np.testing.assert_allclose(back.times, np.arange(len(states)) / FPS, atol=1e-9)
    assert M.list_topics(export)[M.DEFAULT_TOPIC] == M.FLOAT32_MULTI_ARRAY  # the keypoints ride along
    # the export is itself an input: its keypoints (already at 50 fps) retarget to the same trajectory
    again = C.convert([export], tmp_path / "again")
    np.testing.assert_allclose(again.episodes[0].q, states, atol=1e-4)
    assert again.episodes[0].info["convention"] == "mcap_mano"


def test_existing_output_refused_then_overwritten(tmp_path):
    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    out = tmp_path / "ds"
    assert C.main([str(path), "--out", str(out)]) == 0
    first = (out / K.COMPAT_FILE).read_text()
    r = run_cli(path, "--out", out, "--task", "other")
    assert r.returncode == 2 and "--overwrite" in r.stderr and str(out) in r.stderr
    assert (out / K.COMPAT_FILE).read_text() == first
    assert C.main([str(path), "--out", str(out), "--task", "other", "--overwrite"]) == 0
    assert json.loads((out / K.COMPAT_FILE).read_text())["episodes"][0]["task"] == "other"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "js.mcap"]
    # --overwrite never deletes a folder this tool did not write
    stranger = tmp_path / "photos"
    stranger.mkdir()
    (stranger / "cat.jpg").write_bytes(b"meow")
    assert C.main([str(path), "--out", str(stranger), "--overwrite"]) == 2
    assert (stranger / "cat.jpg").exists()


def test_default_repo_id(tmp_path):
    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    out = tmp_path / "my_glove_set"
    summary = C.convert([path], out)
    assert summary.repo_id == "local/my_glove_set"
    assert json.loads((out / "meta" / "info.json").read_text())["fps"] == FPS


def test_push_to_hub_sends_nothing(tmp_path, monkeypatch):
    """--push-to-hub drives lerobot's real push path; every upload entry point it reaches is patched."""
    import importlib

    import huggingface_hub
    import huggingface_hub.repocard as repocard
    from huggingface_hub import HfApi

    calls: list[tuple[str, dict]] = []

    def recorder(name):
        def fake(*args, **kwargs):
            calls.append((name, kwargs))

        return fake

    for name in ("create_repo", "create_branch", "upload_folder", "upload_large_folder", "upload_file",
                 "create_commit", "create_tag", "delete_tag", "preupload_lfs_files"):  # fmt: skip
        if hasattr(HfApi, name):  # upload_large_folder is gone from huggingface_hub 2.x
            monkeypatch.setattr(HfApi, name, recorder(name))
        if hasattr(huggingface_hub, name):
            monkeypatch.setattr(huggingface_hub, name, recorder(f"module.{name}"))
    monkeypatch.setattr(repocard, "upload_file", recorder("repocard.upload_file"))
    # DatasetCard.push_to_hub first POSTs the card's YAML to the hub's validate-yaml endpoint
    monkeypatch.setattr(repocard.RepoCard, "validate", recorder("RepoCard.validate"))
    sent = []

    def no_network(self, request, *args, **kwargs):
        sent.append(str(getattr(request, "url", request)))
        raise OSError("network disabled in tests")

    # the HTTP clients huggingface_hub and lerobot use, whichever are installed
    for module, classes in (("httpx2", ("Client", "AsyncClient")), ("httpx", ("Client", "AsyncClient")),
                            ("requests", ("Session",))):  # fmt: skip
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        for cls in classes:
            monkeypatch.setattr(getattr(mod, cls), "send", no_network)

    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    out = tmp_path / "ds"
    assert C.main([str(path), "--out", str(out), "--push-to-hub", "--repo-id", "someone/glove-ds"]) == 0
    names = [n for n, _ in calls]
    assert "create_repo" in names and "upload_folder" in names and "repocard.upload_file" in names
    upload = dict(calls)["upload_folder"]
    assert upload["repo_id"] == "someone/glove-ds" and Path(upload["folder_path"]) == out
    assert upload["repo_type"] == "dataset"
    assert sent == []  # nothing reached the network
    # a local-only repo id cannot be pushed: refused before anything is written
    assert C.main([str(path), "--out", str(tmp_path / "ds2"), "--push-to-hub"]) == 2
    assert not (tmp_path / "ds2").exists()


def test_bad_hand_model_names_the_missing_names(tmp_path):
    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    xml = tmp_path / "arm.xml"
    xml.write_text('<mujoco><worldbody><body name="palm"><joint name="j" type="hinge"/><geom size="0.1"/></body>'
                   '</worldbody><actuator><position name="root2thumb_base" joint="j"/></actuator></mujoco>')
    r = run_cli(path, "--out", tmp_path / "ds", "--hand-model", xml)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert "\n" not in line and str(xml) in line and "thumb_base2pp" in line and "index_fingertip" in line
    assert not (tmp_path / "ds").exists()


@pytest.mark.slow
def test_real_p0_hand_model_and_glove_file(tmp_path, p0_xml, glove_dir):
    out = tmp_path / "ds"
    r = run_cli(glove_dir / "leapmotion_jaanga" / "clenching.bvh", "--out", out, "--hand-model", p0_xml)
    assert r.returncode == 0, r.stderr
    rec = W.read_compat_record(out)
    assert rec["hand_model"] == str(p0_xml)
    # 191 rows, first is a rest row: 190 rows at 0.025 s -> floor(189 * 0.025 * 50) + 1
    assert rec["total_frames"] == math.floor(189 * 0.025 * 50) + 1


def _assert_clean_failure(r, path, out):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"vqace-convert-glove: error: {path}"), lines[0]
    assert "Traceback" not in r.stderr
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]


def test_bad_corpus_is_complete():
    assert {p.stem for p in BAD.glob("*.bvh")} >= set(BAD_BVH)


def run_main(capsys, *args) -> subprocess.CompletedProcess:
    """main(argv) in this process (no interpreter start-up), shaped like :func:`run_cli`'s result."""
    capsys.readouterr()
    rc = C.main([str(a) for a in args])
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args, rc, captured.out, captured.err)


#: Corpus files also run through the installed console script (the rest through main(argv), to keep tests fast).
VIA_SCRIPT = {"garbage", "truncated", "static_fingers"}


@pytest.mark.parametrize("name", sorted(p.stem for p in BAD.glob("*.bvh")) or BAD_BVH)
def test_bad_bvh_corpus(tmp_path, capsys, name):
    path = BAD / f"{name}.bvh"
    out = tmp_path / "ds"
    _assert_clean_failure(run_main(capsys, path, "--out", out), path, out)
    if name in VIA_SCRIPT:
        _assert_clean_failure(run_cli(path, "--out", out), path, out)


def test_bad_inputs_stop_before_writing(tmp_path, recordings):
    """A bad file among good ones: nothing is written, not even the good episodes."""
    _, a, _, _, _ = recordings
    out = tmp_path / "ds"
    bad = tmp_path / "broken.bvh"
    bad.write_bytes(b"\x00\xff" * 100)
    r = run_cli(a, bad, "--out", out)
    _assert_clean_failure(r, bad, out)


def test_mcap_without_the_topic(tmp_path):
    path = tmp_path / "wrist_only.mcap"
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f, Writer(f) as w:
        schema = w.register_msgdef(M.FLOAT32_MULTI_ARRAY, M.FLOAT32_MULTI_ARRAY_DEF)
        for t in range(5):
            w.write_message("/ingress/wrist", schema, {"layout": {"dim": [], "data_offset": 0}, "data": [0.0] * 7},
                            log_time=t * 10**7)
    out = tmp_path / "ds"
    r = run_cli(path, "--out", out)
    _assert_clean_failure(r, path, out)
    assert "/ingress/mano" in r.stderr and "/ingress/wrist" in r.stderr


@pytest.mark.parametrize("case", ["missing", "empty_folder", "wrong_suffix", "unreadable"])
def test_unreadable_paths(tmp_path, capsys, case):
    path = tmp_path / "in"
    if case == "missing":
        path = tmp_path / "nope.bvh"
    elif case == "empty_folder":
        path.mkdir()
    elif case == "wrong_suffix":
        path = tmp_path / "notes.txt"
        path.write_text("hello")
    else:
        if os.geteuid() == 0:
            pytest.skip("root reads files regardless of permissions")
        path = tmp_path / "locked.bvh"
        path.write_text("HIERARCHY")
        path.chmod(0)
    out = tmp_path / "ds"
    _assert_clean_failure(run_main(capsys, path, "--out", out), path, out)
    if case == "missing":
        _assert_clean_failure(run_cli(path, "--out", out), path, out)


def test_bad_flags_exit_2(tmp_path):
    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    out = tmp_path / "ds"
    for flags in (["--fps", "29.97"], ["--fps", "0"], ["--scale", "-1"]):
        r = run_cli(path, "--out", out, *flags)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, flags
        assert not out.exists()


def test_demo_convert_stage(tmp_path, capsys):
    from vqace.demo import convert_stage

    dataset = convert_stage(tmp_path / "demo", n_recordings=2, seconds=1.0)
    assert dataset == tmp_path / "demo" / "dataset"
    assert sorted(p.name for p in (tmp_path / "demo" / "recordings").iterdir()) == ["sample_00.bvh", "sample_01.bvh"]
    rec = W.check_dataset_compat(dataset, fps=FPS)
    assert rec["total_episodes"] == 2 and [e["task"] for e in rec["episodes"]] == ["sample_00", "sample_01"]
    assert "wrote 2 episodes" in capsys.readouterr().out
    convert_stage(tmp_path / "demo", n_recordings=2, seconds=1.0)  # a rerun replaces the demo dataset


def test_overwrite_never_replaces_a_file(tmp_path):
    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    assert C.main([str(path), "--out", str(target), "--overwrite"]) == 2
    assert target.read_text() == "keep me"


def test_missing_lerobot_is_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "lerobot" else real(name, *a))
    path, _ = joint_state_mcap(tmp_path / "js.mcap")
    assert C.main([str(path), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "lerobot is not installed" in err and "--no-deps lerobot==0.4.4" in err
    assert not (tmp_path / "ds").exists()


def test_summary_lists_at_most_a_dozen_episodes():
    eps = [C.Episode(Path(f"f{i}.mcap"), "t", np.zeros((11, 11), np.float32), None, 11) for i in range(15)]
    lines = C.ConvertSummary(Path("o"), "local/o", FPS, eps).lines()
    assert lines[0].startswith("vqace-convert-glove: wrote 15 episodes, 165 frames, 3.0 s at 50 fps to o")
    assert sum(line.startswith("  f") for line in lines) == C.MAX_SUMMARY_EPISODES
    assert "and 3 more episodes" in lines[-1]


def _leap_doc(kp_m: np.ndarray, times: np.ndarray) -> dict:
    """A leapjs-playback format-1 document of one right hand (keypoints in metres -> Leap's millimetres)."""
    fields = ("mcpPosition", "pipPosition", "dipPosition", "tipPosition")
    frames = []
    for t, kp in zip(times, kp_m * 1000.0):
        hand = {"id": 1, "type": "right", "wrist": kp[0].tolist(), "palmPosition": kp[9].tolist(),
                "direction": [0.0, 0.0, -1.0], "palmNormal": [0.0, -1.0, 0.0]}
        pointables = [{"id": 10 + f, "handId": 1, "type": f, **{n: kp[1 + 4 * f + k].tolist() for k, n in
                                                                 enumerate(fields)}} for f in range(5)]
        frames.append({"id": len(frames), "timestamp": int(round(t * 1e6)), "hands": [hand], "pointables": pointables})
    return {"metadata": {"formatVersion": 1}, "frames": frames}


def test_new_inputs_leap_json_npz_and_ros2_bag_in_one_folder(tmp_path, recordings):
    """A folder of a Leap JSON (.json.lz), a keypoint .npz and a ROS 2 bag folder converts to three episodes; a JSON
    file that is no recording (a skeleton map) is passed over."""
    from lzstring import LZString
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from vqace.data.bvh import read_bvh

    d, a, _, _, _ = recordings
    rec = read_bvh(a)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "leap.json.lz").write_text(LZString().compressToBase64(json.dumps(_leap_doc(rec.keypoints, rec.times))))
    (mixed / "skeleton_map.json").write_text(json.dumps({"Hand": "wrist"}))
    np.savez(mixed / "tracker.npz", keypoints=rec.keypoints, timestamps=rec.times + 3.0)
    store = get_typestore(Stores.ROS2_HUMBLE)
    F, L = store.types["std_msgs/msg/Float32MultiArray"], store.types["std_msgs/msg/MultiArrayLayout"]
    with Writer(mixed / "bag", version=8) as w:
        conn = w.add_connection(M.DEFAULT_TOPIC, M.FLOAT32_MULTI_ARRAY, typestore=store)
        for t, kp in zip(rec.times, rec.keypoints):
            msg = F(layout=L(dim=[], data_offset=0), data=kp.ravel().astype(np.float32))
            w.write(conn, int(round(t * 1e9)) + 1, store.serialize_cdr(msg, M.FLOAT32_MULTI_ARRAY))
    r = run_cli(mixed, "--out", tmp_path / "ds")
    assert r.returncode == 0, r.stderr
    assert "wrote 3 episodes" in r.stdout, r.stdout
    record = W.read_compat_record(tmp_path / "ds")
    assert [Path(e["source"]).name for e in record["episodes"]] == ["bag", "leap.json.lz", "tracker.npz"]
    assert [e["convention"] for e in record["episodes"]] == ["db3_mano", "leap_json", "keypoints_npz"]
    frames = {e["frames"] for e in record["episodes"]}
    assert len(frames) == 1  # one recording, three containers: the same number of frames
    errs = [e["retarget_err_mean_mm"] for e in record["episodes"]]
    assert max(errs) - min(errs) < 0.1, errs


def test_skeleton_map_flag(tmp_path, recordings):
    from vqace.data.bvh import BVHData, BVHJoint, parse_bvh, write_bvh

    d, a, _, _, _ = recordings
    data = parse_bvh(a.read_bytes())
    names = {j.name: f"J{i}" for i, j in enumerate(data.joints) if not j.end_site}
    joints = [j if j.end_site else BVHJoint(names[j.name], j.parent, j.offset, j.channels, j.channel_start)
              for j in data.joints]  # fmt: skip
    odd = write_bvh(tmp_path / "odd.bvh", BVHData(joints, data.motion, data.frame_time, data.header_frames))
    r = run_cli(odd, "--out", tmp_path / "ds")
    assert r.returncode == 2 and "--skeleton-map FILE.json" in r.stderr and "Traceback" not in r.stderr
    from vqace.data import skeletons

    hmap = skeletons.find_hands(data.names, data.parents)["right"]
    mapping = {names[data.joints[i].name]: k for k, i in enumerate(hmap.keypoints) if not data.joints[i].end_site}
    (tmp_path / "map.json").write_text(json.dumps(mapping))
    r = run_cli(odd, "--out", tmp_path / "ds", "--skeleton-map", tmp_path / "map.json")
    assert r.returncode == 0, r.stderr
    assert "skeleton skeleton_map, right hand" in r.stdout
