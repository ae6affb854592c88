"""Chunk windows: loading, dropping windows at episode ends, split by episode, augmentation, resumable sampler."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from vqace import keys as K
from vqace.errors import CompatibilityError, InputError
from vqace.policies.vqace.data import (
    Augmentation,
    ChunkWindows,
    WindowSampler,
    dataset_stats,
    load_frames,
    split_episodes,
)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_load_frames_columns(table):
    assert table.episodes == [0, 1, 2, 3]
    assert [table.episode_length(e) for e in table.episodes] == [200, 210, 220, 230]
    assert table.state.shape == (860, 11) and table.action.shape == (860, 11)
    assert table.state.dtype == torch.float32
    assert table.fps == 50.0
    assert table.compat is not None and table.compat["fps"] == 50.0
    # action is the next state inside an episode (how the fixture and the converter write it)
    s, e = table.ep_from[1], table.ep_to[1]
    torch.testing.assert_close(table.action[s : e - 1], table.state[s + 1 : e])


def test_windows_past_episode_end_are_dropped(table):
    w = ChunkWindows(table, table.episodes, chunk_size=50)
    assert len(w) == sum(table.episode_length(e) - 50 + 1 for e in table.episodes)
    q, chunk = w.gather(torch.arange(len(w)))
    t = w.starts
    # every target step belongs to the window's own episode
    ep = table.episode_index
    assert torch.equal(ep[t], ep[t + 49])
    torch.testing.assert_close(q, table.state[t])
    torch.testing.assert_close(chunk[:, 7], table.action[t + 7])
    # the last window of each episode ends exactly at the episode's last frame
    for e in table.episodes:
        assert int(t[ep[t] == e].max()) + 50 == table.ep_to[e]
    batch = w.batch(torch.tensor([0, 5]))
    assert batch[K.Q].shape == (2, 11) and batch[K.ACTION_CHUNK].shape == (2, 50, 11)


def test_episode_shorter_than_chunk_gives_no_window(table):
    w = ChunkWindows(table, [0], chunk_size=201)  # episode 0 has 200 frames
    assert len(w) == 0
    assert len(ChunkWindows(table, [0], chunk_size=200)) == 1
    with pytest.raises(InputError, match="no training window"):
        WindowSampler(len(w), batch_size=4)


def test_split_is_by_episode_and_deterministic(table):
    train, val = split_episodes(table.episodes, val_fraction=0.25, seed=3)
    assert sorted(train + val) == table.episodes and not set(train) & set(val)
    assert len(val) == 1
    assert split_episodes(table.episodes, 0.25, seed=3) == (train, val)
    tw, vw = ChunkWindows(table, train), ChunkWindows(table, val)
    # no frame of any validation window is a frame of a training window
    tr_frames = set((tw.starts[:, None] + torch.arange(50)).flatten().tolist())
    va_frames = set((vw.starts[:, None] + torch.arange(50)).flatten().tolist())
    assert not tr_frames & va_frames
    with pytest.raises(InputError, match="at least 2 episodes"):
        split_episodes([4], 0.25)


def test_stats_cover_training_frames(table):
    stats = dataset_stats(table, [0, 1])
    s = torch.cat([table.state[: table.ep_to[1]], table.action[: table.ep_to[1]]])
    torch.testing.assert_close(stats["min"], s.min(0).values)
    torch.testing.assert_close(stats["max"], s.max(0).values)


def _slowdown_reference(q, chunk, length):
    """Per-sample loop with np.interp: resample [q, chunk] to ``length`` steps, keep the first T after q."""
    t_len = chunk.shape[0]
    traj = np.concatenate([q[None], chunk], axis=0)  # (T + 1, 11)
    pos = np.arange(1, t_len + 1) * t_len / length
    return np.stack([np.interp(pos, np.arange(t_len + 1), traj[:, j]) for j in range(traj.shape[1])], axis=1)


def test_slowdown_matches_reference_loop(table):
    w = ChunkWindows(table, table.episodes)
    q, chunk = w.gather(torch.arange(0, 600, 37))
    aug = Augmentation(slowdown=True, q_noise_std=0.0)
    g = torch.Generator().manual_seed(0)
    q2, chunk2 = aug(q, chunk, g)
    lengths = torch.randint(50, 100, (q.shape[0],), generator=torch.Generator().manual_seed(0))
    assert lengths.min() >= 50 and lengths.max() < 100
    for i in range(q.shape[0]):
        ref = _slowdown_reference(q[i].double().numpy(), chunk[i].double().numpy(), int(lengths[i]))
        np.testing.assert_allclose(chunk2[i].numpy(), ref, atol=1e-5)
    torch.testing.assert_close(q2, q)  # no noise asked for
    # slower playback covers only part of the window: its path (total variation from q_t) is never longer
    def path(c):
        return torch.cat([q[:, None], c], dim=1).diff(dim=1).abs().sum(dim=1)  # (B, 11)

    assert (path(chunk2) <= path(chunk) + 1e-5).all()
    assert path(chunk2).mean() < 0.9 * path(chunk).mean()


def test_augmentation_switches_and_noise(table):
    w = ChunkWindows(table, table.episodes)
    q, chunk = w.gather(torch.arange(512))
    q0, c0 = Augmentation(slowdown=False, q_noise_std=0.0)(q, chunk, torch.Generator().manual_seed(1))
    assert torch.equal(q0, q) and torch.equal(c0, chunk)
    q1, c1 = Augmentation(slowdown=False, q_noise_std=0.03)(q, chunk, torch.Generator().manual_seed(1))
    assert torch.equal(c1, chunk)  # the target stays clean
    std = float((q1 - q).std())
    assert 0.027 < std < 0.033
    # same generator seed, same augmentation: resumable
    q2, _ = Augmentation(slowdown=False, q_noise_std=0.03)(q, chunk, torch.Generator().manual_seed(1))
    assert torch.equal(q1, q2)


def test_sampler_epochs_ranks_and_resume():
    n = 103
    s0, s1 = WindowSampler(n, 10, seed=5, rank=0, world_size=2), WindowSampler(n, 10, seed=5, rank=1, world_size=2)
    # one epoch: 52 + 51 windows, ranks disjoint and together cover every window once
    a = torch.cat([s0.next() for _ in range(5)] + [s0.next()[:2]])
    b = torch.cat([s1.next() for _ in range(5)] + [s1.next()[:1]])
    assert not set(a.tolist()) & set(b.tolist())
    assert sorted(a.tolist() + b.tolist()) == list(range(n))
    # resume: a sampler restored from a state dict continues with the same batches
    s = WindowSampler(n, 16, seed=2)
    for _ in range(9):
        s.next()
    state = s.state_dict()
    expected = [s.next() for _ in range(10)]
    r = WindowSampler(n, 16, seed=2)
    r.load_state_dict(state)
    assert all(torch.equal(x, r.next()) for x in expected)
    with pytest.raises(InputError, match="different dataset or split"):
        WindowSampler(n + 1, 16, seed=2).load_state_dict(state)


def test_bad_datasets_fail_with_the_path(tmp_path, synthetic_dataset):
    with pytest.raises(InputError, match=str(tmp_path / "nope")):
        load_frames(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a LeRobot dataset"):
        load_frames(tmp_path / "empty")
    bad = tmp_path / "bad"
    shutil.copytree(synthetic_dataset, bad)
    rec = json.loads((bad / K.COMPAT_FILE).read_text())
    rec["joint_names"] = rec["joint_names"][::-1]
    (bad / K.COMPAT_FILE).write_text(json.dumps(rec))
    with pytest.raises(CompatibilityError, match="vqace.json"):
        load_frames(bad)


def test_hub_repo_id_loads_from_the_lerobot_cache(synthetic_dataset, tmp_path, monkeypatch):
    """A repo id (owner/name) goes through LeRobotDataset's hub path; offline it is served from HF_LEROBOT_HOME."""
    import lerobot.datasets.lerobot_dataset as lrd

    shutil.copytree(synthetic_dataset, tmp_path / "someone" / "glove_faive")
    monkeypatch.setattr(lrd, "HF_LEROBOT_HOME", tmp_path)
    table = load_frames("someone/glove_faive")
    assert table.source == "someone/glove_faive" and table.episodes == [0, 1, 2, 3]
    with pytest.raises(InputError, match="nobody/absent"):
        load_frames("nobody/absent")


def test_chunks_from_the_next_states_of_a_robot_dataset(tmp_path, synthetic_dataset, table):
    """``chunk_from="state"``: a dataset whose action is a commanded target (not the next state) trains on its
    next states, the glove convention; the stored action column is used otherwise."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    robot = tmp_path / "robot"
    shutil.copytree(synthetic_dataset, robot)
    files = sorted((robot / "data").rglob("*.parquet"))
    assert files
    for f in files:  # commanded targets 0.2 rad past the next state, as a hand pressing on an object
        t = pq.read_table(f)
        col = t.column(K.ACTION).to_pylist()
        field = t.schema.field(K.ACTION)
        t = t.set_column(t.schema.get_field_index(K.ACTION), field,
                         pa.array([[v + 0.2 for v in row] for row in col], type=field.type))
        pq.write_table(t, f)
    stored = load_frames(robot)
    torch.testing.assert_close(stored.action, table.action + 0.2)
    nxt = load_frames(robot, chunk_from="state")
    torch.testing.assert_close(nxt.state, table.state)
    inner = torch.ones(nxt.num_frames, dtype=torch.bool)
    inner[[nxt.ep_to[e] - 1 for e in nxt.episodes]] = False
    torch.testing.assert_close(nxt.action[inner], table.action[inner])  # the synthetic writer's: the next state
    for e in nxt.episodes:
        s, end = nxt.ep_from[e], nxt.ep_to[e]
        torch.testing.assert_close(nxt.action[s : end - 1], nxt.state[s + 1 : end])
        torch.testing.assert_close(nxt.action[end - 1], nxt.state[end - 1])
    with pytest.raises(InputError, match="chunk_from"):
        load_frames(robot, chunk_from="ctrl")
