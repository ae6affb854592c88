"""Chunk windows for the tokenizer, sliced on the fly from columns loaded once.

A LeRobot dataset (local root or hub repo id) is read **once** into three tensors: ``state`` (N, 11), ``action``
(N, 11) and ``episode_index`` (N,). A training window is one integer ``t`` (a global frame index):

* conditioning ``q_t = observation.state[t]``, shape (11,);
* target ``action[t : t + chunk_size]``, shape (chunk_size, 11) (``action[t]`` is the state at ``t + 1``).

Windows that would run past the end of their episode are **dropped**, not masked: ``t`` is a valid window start
only when ``t + chunk_size <= episode_end``, so every target step is real data of the same episode and no loss
mask is needed. An episode shorter than ``chunk_size`` frames gives no window (logged).

Train / validation split is **by episode** (:func:`split_episodes`), never by window: consecutive windows overlap
in 49 of 50 steps, so a random window split puts near-copies of validation windows into training.

Batches are index arithmetic on the loaded tensors (:meth:`ChunkWindows.gather`), so data loading costs a gather
of ``B * (chunk_size + 1)`` rows: no DataLoader, no workers. Augmentation (:class:`Augmentation`) is vectorised
over the batch and draws from an explicit :class:`torch.Generator`, so a resumed run replays it exactly.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from vqace import keys as K
from vqace.data.lerobot_writer import next_state_actions, read_compat_record
from vqace.errors import CompatibilityError, InputError
from vqace.hand import joints as J

log = logging.getLogger(__name__)


@dataclass
class FrameTable:
    """The columns of a LeRobot dataset that the tokenizer needs, as tensors.

    Attributes:
        state: (N, 11) float32 ``observation.state``, actuator space (rad).
        action: (N, 11) float32 ``action`` (the next state).
        episode_index: (N,) int64 episode of each frame.
        episodes: sorted episode indices present.
        ep_from: {episode: first global frame index}.
        ep_to: {episode: one past the last global frame index}.
        fps: frames per second of the dataset.
        source: the local root or hub repo id it came from.
        compat: the dataset's ``meta/vqace.json`` compatibility record, or None when it has none.
    """

    state: torch.Tensor
    action: torch.Tensor
    episode_index: torch.Tensor
    episodes: list[int]
    ep_from: dict[int, int]
    ep_to: dict[int, int]
    fps: float
    source: str
    compat: dict | None = None

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    def episode_length(self, ep: int) -> int:
        return self.ep_to[ep] - self.ep_from[ep]


def _is_local(dataset: str | Path) -> bool:
    return Path(dataset).expanduser().is_dir()


#: Where a window's target chunk comes from (:func:`load_frames`): ``"action"``, the dataset's ``action`` column (a
#: glove dataset's action is the next state); ``"state"``, the next states ``observation.state[t + 1 ...]``, for a
#: robot dataset whose ``action`` is a commanded target (LeRobot's convention; a planner's executed runs).
CHUNK_FROM = ("action", "state")


def load_frames(dataset: str | Path, chunk_from: str = "action") -> FrameTable:
    """Read ``observation.state``, ``action`` and ``episode_index`` of a LeRobot dataset into tensors, once.

    Args:
        dataset: a local dataset root (a folder holding ``meta/info.json``) or a hub repo id (``user/name``;
            downloaded, or taken from the LeRobot cache when ``HF_HUB_OFFLINE=1``).
        chunk_from: ``"action"``: the table's ``action`` is the dataset's; ``"state"``: it is the next state
            inside each episode (``action[t] = state[t + 1]``, the last frame's repeated), as a glove dataset
            writes it (:data:`CHUNK_FROM`).

    Returns:
        The :class:`FrameTable`, frames sorted by (episode, frame).

    Raises:
        InputError: no such dataset, a missing/ill-shaped feature, or frames out of episode order.
        CompatibilityError: the dataset's joint names or order differ from the joint table.
    """
    from vqace.data._lerobot import lerobot_dataset_cls

    if chunk_from not in CHUNK_FROM:
        raise InputError(f"chunk_from: expected one of {list(CHUNK_FROM)}, got {chunk_from!r}")
    LeRobotDataset = lerobot_dataset_cls()
    source = str(dataset)
    looks_local = source.startswith(("/", ".", "~")) or source.count("/") != 1 or Path(source).exists()
    if _is_local(dataset):
        root = Path(dataset).expanduser()
        if not (root / "meta" / "info.json").is_file():
            raise InputError(f"{root}: not a LeRobot dataset (no meta/info.json)")
        repo_id = f"local/{root.name}"
        kwargs = {"root": root}
    elif looks_local:
        raise InputError(f"{source}: no such dataset folder (and not a hub repo id of the form owner/name)")
    else:
        repo_id, kwargs = source, {}
    try:
        ds = LeRobotDataset(repo_id, **kwargs)
    except Exception as exc:  # lerobot raises many types (FileNotFound, hub errors, KeyError on bad meta)
        raise InputError(f"{source}: cannot open as a LeRobot dataset: {type(exc).__name__}: {exc}") from None

    features = ds.meta.info.get("features", {})
    for key in (K.STATE, K.ACTION):
        feat = features.get(key)
        if feat is None:
            raise InputError(f"{source}: feature {key!r} missing (has {sorted(features)})")
        if tuple(feat.get("shape", ())) != (J.NUM_JOINTS,):
            raise InputError(f"{source}: feature {key!r} has shape {feat.get('shape')}, expected ({J.NUM_JOINTS},)")
        names = feat.get("names")
        if isinstance(names, dict):  # lerobot also allows {"motors": [...]}
            names = next(iter(names.values()), None)
        if names is not None and list(names) == list(J.JOINT_NAMES):
            continue
        if names is not None and all(isinstance(n, str) for n in names) and not _generic_names(names):
            J.check_joint_names(names, f"{source}: feature {key!r}")

    compat = _read_compat(Path(ds.root), source)
    cols = ds.hf_dataset.with_format("numpy", columns=[K.STATE, K.ACTION, K.EPISODE_INDEX, K.FRAME_INDEX])[:]
    state = np.asarray(cols[K.STATE], dtype=np.float32).reshape(-1, J.NUM_JOINTS)
    action = np.asarray(cols[K.ACTION], dtype=np.float32).reshape(-1, J.NUM_JOINTS)
    ep = np.asarray(cols[K.EPISODE_INDEX], dtype=np.int64).reshape(-1)
    frame = np.asarray(cols[K.FRAME_INDEX], dtype=np.int64).reshape(-1)
    if len(ep) == 0:
        raise InputError(f"{source}: the dataset has no frames")
    order = np.lexsort((frame, ep))
    if not np.array_equal(order, np.arange(len(ep))):
        state, action, ep, frame = state[order], action[order], ep[order], frame[order]
    if not (np.isfinite(state).all() and np.isfinite(action).all()):
        raise InputError(f"{source}: observation.state/action contain NaN or inf")
    episodes, starts, counts = np.unique(ep, return_index=True, return_counts=True)
    ep_from = {int(e): int(s) for e, s in zip(episodes, starts)}
    ep_to = {int(e): int(s + c) for e, s, c in zip(episodes, starts, counts)}
    for e in episodes:
        f = frame[ep_from[int(e)] : ep_to[int(e)]]
        if not np.array_equal(f, np.arange(len(f))):
            raise InputError(f"{source}: episode {int(e)} has missing or repeated frame_index values")
    if chunk_from == "state":  # the glove writer's actions, episode by episode (frames are sorted by episode)
        action = np.concatenate([next_state_actions(state[ep_from[int(e)] : ep_to[int(e)]]) for e in episodes])
    table = FrameTable(
        state=torch.from_numpy(np.ascontiguousarray(state)),
        action=torch.from_numpy(np.ascontiguousarray(action)),
        episode_index=torch.from_numpy(ep),
        episodes=[int(e) for e in episodes],
        ep_from=ep_from,
        ep_to=ep_to,
        fps=float(ds.fps),
        source=source,
        compat=compat,
    )
    log.info("%s: %d frames in %d episodes at %g fps", source, table.num_frames, len(table.episodes), table.fps)
    return table


def _generic_names(names) -> bool:
    """LeRobot writes placeholder names (``motor_0``...) when a writer gave none: nothing to check then."""
    return all(re.fullmatch(r"(motor_|joint_|j)?\d+", n) for n in names)


def _read_compat(root: Path, source: str) -> dict | None:
    path = root / K.COMPAT_FILE
    if not path.is_file():  # a LeRobot dataset not written by vqace: its feature names are checked instead
        log.warning("%s: no %s compatibility record; assuming the joint table's order", source, K.COMPAT_FILE)
        return None
    record = read_compat_record(root)
    if "joint_names" in record:
        J.check_joint_names(record["joint_names"], str(path))
    if record.get("convention", J.CONVENTION) != J.CONVENTION:
        raise CompatibilityError(f"{path}: convention {record['convention']!r}, expected {J.CONVENTION!r}")
    return record


def split_episodes(episodes: list[int], val_fraction: float = 0.25, seed: int = 0) -> tuple[list[int], list[int]]:
    """Split episodes (never windows) into train and validation.

    Args:
        episodes: the episode indices to split.
        val_fraction: share of episodes held out; at least one episode is held out and one kept.
        seed: seed of the shuffle (the split is a pure function of ``episodes`` and ``seed``).

    Returns:
        (train, val): sorted episode index lists, disjoint, covering ``episodes``.

    Raises:
        InputError: fewer than two episodes (nothing can be held out without splitting a trajectory).
    """
    episodes = sorted(int(e) for e in episodes)
    if len(episodes) < 2:
        raise InputError(
            f"episodes: need at least 2 episodes for a train/validation split by episode, got {len(episodes)}"
        )
    if not 0.0 < val_fraction < 1.0:
        raise InputError(f"val_fraction: must be in (0, 1), got {val_fraction}")
    n_val = min(len(episodes) - 1, max(1, int(round(val_fraction * len(episodes)))))
    perm = np.random.default_rng(seed).permutation(len(episodes))
    val = sorted(episodes[i] for i in perm[:n_val])
    train = sorted(e for e in episodes if e not in set(val))
    return train, val


def dataset_stats(table: FrameTable, episodes: list[int]) -> dict[str, torch.Tensor]:
    """Per-joint min and max over the state and action of ``episodes`` (use the training episodes only).

    Returns:
        {"min": (11,), "max": (11,)} float32 tensors; a joint that never moves gets a +-1e-3 margin so the
        model's normalisation never divides by zero.
    """
    mask = torch.isin(table.episode_index, torch.tensor(episodes, dtype=torch.int64))
    both = torch.cat([table.state[mask], table.action[mask]], dim=0)
    lo, hi = both.min(dim=0).values, both.max(dim=0).values
    flat = (hi - lo) < 1e-3
    lo, hi = torch.where(flat, lo - 1e-3, lo), torch.where(flat, hi + 1e-3, hi)
    return {"min": lo.float(), "max": hi.float()}


class ChunkWindows:
    """All valid chunk windows of some episodes, gathered on demand from a :class:`FrameTable`.

    Args:
        table: the loaded columns.
        episodes: episodes whose windows to use.
        chunk_size: steps per target chunk (50 = 1 s at 50 Hz).
        stride: keep every ``stride``-th window start (1 for training; evaluation may thin them out).
    """

    def __init__(self, table: FrameTable, episodes: list[int], chunk_size: int = 50, stride: int = 1):
        if chunk_size < 1 or stride < 1:
            raise ValueError(f"chunk_size and stride must be >= 1, got {chunk_size}, {stride}")
        self.table = table
        self.episodes = sorted(int(e) for e in episodes)
        self.chunk_size = chunk_size
        missing = [e for e in self.episodes if e not in table.ep_from]
        if missing:
            raise InputError(f"{table.source}: episodes {missing} not in the dataset (has {table.episodes})")
        starts = []
        for e in self.episodes:
            lo, hi = table.ep_from[e], table.ep_to[e]
            n = hi - lo - chunk_size + 1  # t + chunk_size <= hi: windows past the episode end are dropped
            if n <= 0:
                log.warning("%s: episode %d has %d frames < chunk %d: no window", table.source, e, hi - lo, chunk_size)
                continue
            starts.append(torch.arange(lo, lo + n, stride, dtype=torch.int64))
        self.starts = torch.cat(starts) if starts else torch.zeros(0, dtype=torch.int64)  # (W,)
        self._offsets = torch.arange(chunk_size, dtype=torch.int64)  # (T,)

    def __len__(self) -> int:
        return int(self.starts.numel())

    def gather(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows ``idx`` (indices into this set) -> (q (B, 11), chunk (B, T, 11)), float32, radians."""
        t = self.starts[idx]  # (B,)
        q = self.table.state[t]  # (B, 11)
        chunk = self.table.action[t[:, None] + self._offsets]  # (B, T, 11)
        return q, chunk

    def batch(self, idx: torch.Tensor, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        """Windows ``idx`` as the tokenizer's batch dict ``{keys.Q: (B, 11), keys.ACTION_CHUNK: (B, T, 11)}``."""
        q, chunk = self.gather(idx)
        return {K.Q: q.to(device), K.ACTION_CHUNK: chunk.to(device)}


@dataclass
class Augmentation:
    """The paper's augmentation, vectorised over the batch (DESIGN.md, "augmentation").

    * slow-down: each chunk is played back at a random speed ``r`` in (0.5, 1]: the trajectory
      ``x_0 = q_t, x_k = chunk[k - 1]`` is resampled (linear interpolation) to a random length ``L`` in
      [T, 2T) and its first T steps after ``q_t`` are kept, i.e. ``chunk'[i] = x((i + 1) * T / L)``. The motion
      still starts at ``q_t`` and stays inside the window, so no extra frames are read.
    * noise: Gaussian noise of std ``q_noise_std`` (rad) on the conditioning ``q_t`` only; the target is clean.

    Attributes:
        slowdown: switch for the slow-down.
        q_noise_std: std of the q_t noise in radians; 0 switches it off.
    """

    slowdown: bool = True
    q_noise_std: float = 0.03

    def __call__(
        self, q: torch.Tensor, chunk: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Augment a batch.

        Args:
            q: (B, 11) conditioning joint positions.
            chunk: (B, T, 11) target actions.
            generator: the random stream (CPU generator); None uses torch's global one.

        Returns:
            (q', chunk') with the same shapes.
        """
        b, t_len, _ = chunk.shape
        if self.slowdown:
            length = torch.randint(t_len, 2 * t_len, (b,), generator=generator)  # (B,) L in [T, 2T)
            rate = (t_len / length.double()).to(chunk.device)  # (B,) speed in (0.5, 1]
            pos = (torch.arange(1, t_len + 1, device=chunk.device, dtype=torch.float64) * rate[:, None])  # (B, T)
            traj = torch.cat([q[:, None, :], chunk], dim=1)  # (B, T + 1, 11): x_0 = q_t
            lo = pos.floor().long().clamp(max=t_len)  # (B, T)
            hi = (lo + 1).clamp(max=t_len)
            w = (pos - lo).to(chunk.dtype)[..., None]  # (B, T, 1)
            d = traj.shape[-1]
            x_lo = torch.gather(traj, 1, lo[..., None].expand(b, t_len, d))
            x_hi = torch.gather(traj, 1, hi[..., None].expand(b, t_len, d))
            chunk = x_lo + w * (x_hi - x_lo)
        if self.q_noise_std > 0:
            noise = torch.randn(q.shape, generator=generator, dtype=q.dtype).to(q.device)
            q = q + self.q_noise_std * noise
        return q, chunk


@dataclass
class WindowSampler:
    """Epoch-wise shuffled batches of window indices; each DDP rank takes a disjoint share of every epoch.

    All ranks draw the same permutation (seeded by ``seed`` and the epoch) and rank ``r`` of ``w`` takes
    positions ``r, r + w, r + 2w, ...``, so ranks see different windows. The whole state is (epoch, position):
    :meth:`state_dict` / :meth:`load_state_dict` make a resumed run draw exactly the batches the
    uninterrupted run would have drawn.

    Attributes:
        num_windows: size of the window set.
        batch_size: windows per batch on this rank.
        seed: base seed of the permutations.
        rank: this process's rank.
        world_size: number of processes.
    """

    num_windows: int
    batch_size: int
    seed: int = 0
    rank: int = 0
    world_size: int = 1
    epoch: int = 0
    position: int = 0
    _perm: torch.Tensor | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.num_windows < 1:
            raise InputError("windows: no training window (episodes shorter than the chunk?)")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if not 0 <= self.rank < self.world_size:
            raise ValueError(f"rank {self.rank} not in [0, {self.world_size})")

    def _epoch_share(self) -> torch.Tensor:
        if self._perm is None:
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
            perm = torch.randperm(self.num_windows, generator=g)
            share = perm[self.rank :: self.world_size]
            if share.numel() == 0:  # fewer windows than ranks: this rank repeats one window
                share = perm[[self.rank % self.num_windows]]
            self._perm = share
        return self._perm

    def next(self) -> torch.Tensor:
        """The next batch: (batch_size,) int64 window indices (crosses epoch boundaries seamlessly)."""
        out = []
        need = self.batch_size
        while need > 0:
            share = self._epoch_share()
            take = share[self.position : self.position + need]
            out.append(take)
            need -= take.numel()
            self.position += take.numel()
            if self.position >= share.numel():
                self.epoch += 1
                self.position = 0
                self._perm = None
        return torch.cat(out)

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "position": self.position, "seed": self.seed, "num_windows": self.num_windows}

    def load_state_dict(self, state: dict) -> None:
        if state["num_windows"] != self.num_windows or state["seed"] != self.seed:
            raise InputError(
                f"resume: the checkpoint's sampler saw {state['num_windows']} windows (seed {state['seed']}), "
                f"this run has {self.num_windows} (seed {self.seed}): different dataset or split"
            )
        self.epoch, self.position, self._perm = int(state["epoch"]), int(state["position"]), None
