"""Action transforms for RL on the hand tasks: the plain baseline arm and the paper's chunk selection.

Both are TorchRL :class:`~torchrl.envs.transforms.Transform` s appended to a :class:`~vqace.envs.base.HandEnv` in a
:class:`~torchrl.envs.TransformedEnv`. The two arms of the comparison differ only in how the hand's 11 actuators are
driven; everything else (the task, its reward, the non-hand DoF) is the same::

    from torchrl.envs import TransformedEnv
    from vqace.envs import make_env, PlainActionTransform, ChunkedActionTransform
    from vqace.policies.vqace import REFERENCE, VQACETokenizer

    plain = TransformedEnv(make_env("cube_reorientation", num_envs=16), PlainActionTransform())
    tokenizer = VQACETokenizer.from_pretrained(REFERENCE)
    chunked = TransformedEnv(make_env("cube_reorientation", num_envs=16), ChunkedActionTransform(tokenizer))

Plain arm (:class:`PlainActionTransform`)
    The policy outputs ``a`` in [-1, 1] per actuator (``nu`` values: the hand's 11, then the wrist / arm's). Each is
    mapped to an absolute position target within its ctrlrange, as faive_gym and IsaacGymEnvs do:
    ``target = low + (a + 1) / 2 * (high - low)``, then their moving average
    ``u = ma * target + (1 - ma) * u_prev`` (``u_prev``: the previous step's ``u``, the env's ctrl after a reset),
    clipped to the ctrlrange. ``moving_average=1.0`` (the default, as faive_gym and IsaacGymEnvs' ShadowHand /
    AllegroHand configs) plays the target directly.

Chunked arm (:class:`ChunkedActionTransform`, the paper's section "RL with Action Chunks")
    The system is augmented to the state ``[x; a_t; x_s]`` and the action ``[delta; u_s]``, with ``x_s, u_s`` in
    R^K, K the tokenizer's codebook size. The policy's action is one flat vector of ``nu + K`` values: ``nu`` in
    [-1, 1] (the hand's 11, then the non-hand DoF), then ``u_s`` in ``[-u_max, u_max]^K``. At each step ``t``:

    - the hand plays ``u_hand(t) = clip(a_t + delta_max * a_hand, ctrlrange)``, where ``a_t`` is the current
      step of the chunk and, once the chunk is played out, its last step (``A_t = a_{t_a : t_a + n}``);
    - the non-hand DoF (the FR3 arm in cube_stacking, actuators 11..nu-1) act exactly as in the plain arm;
    - ``trigger_t = max(x_s + u_s) > 1``. On trigger the chunk becomes the one-token short chunk
      ``tokenizer.decode_short(q_t, argmax(x_s + u_s))`` (that code first, the other tokens code 0, the first
      ``config.short_chunk_steps`` steps; ``q_t`` = the ``hand_qpos`` the policy observed when it chose the action;
      with ``anchor="target"``, the hand target this step plays instead) and ``x_s`` is redrawn from U(0, 1)^K;
      otherwise ``x_s <- x_s + u_s`` (no floor: a policy that keeps pushing a code down keeps it down). The new
      chunk is played from the next step on.
    - after a reset (also a partial one, TorchRL's ``_reset`` mask) the chunk holds the reset targets (the env's
      ctrl after the reset, every step) and ``x_s`` is drawn from U(0, 1)^K.

    Observation keys it adds (:mod:`vqace.keys`): ``chunk_action`` (N, 11), the nominal ``a_t`` that the *next*
    action's ``delta`` is added to (the feedforward action to be executed at the step the policy is about to
    choose, as the paper's actor observes it); ``chunk_select`` (N, K), ``x_s``; ``chunk_trigger`` (N, 1) bool,
    whether the step that produced this observation decoded a new chunk (False after a reset; for logging).
    Concatenate what the actor should read with :class:`~torchrl.envs.transforms.CatTensors`::

        chunked.append_transform(CatTensors([K.OBSERVATION, K.CHUNK_ACTION, K.CHUNK_SELECT], "policy_obs",
                                            del_keys=False))

    Decoding is batched: at each step the envs that triggered are decoded together in one call, under
    ``torch.no_grad()``, by the frozen tokenizer (eval mode, moved to the transform's ``device``). A tokenizer whose
    joints or fps differ from the env's is refused when the transform is attached (``env.check_compatible``).

Where the transforms go
    Append them to a :class:`~vqace.envs.base.HandEnv` itself (they read the env's ctrl after a reset and its
    ctrlranges). Under :class:`~torchrl.envs.ParallelEnv`, build the transformed env inside each worker::

        ParallelEnv(2, lambda: TransformedEnv(make_env("cube_stacking", num_envs=32), ChunkedActionTransform(tok)))

Saving and restoring (exact resume)
    The transforms' dynamic state is part of their ``state_dict()`` (through ``get_extra_state``), hence of
    ``TransformedEnv.state_dict()`` and of a ParallelEnv's: the chunk, the step in it, ``x_s``, the previous
    targets, the last observed ``q_t`` and the random generator's state. :meth:`ChunkedActionTransform.get_state` /
    :meth:`~ChunkedActionTransform.set_state` give the same state as a dict directly. The tokenizer's weights are
    not part of it (the tokenizer is an argument, not a submodule). Restore the env's physics too
    (:meth:`HandEnv.get_state` / :meth:`HandEnv.set_state`) and the next steps continue exactly.
"""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform, VecNormV2

from vqace import keys as K
from vqace.envs.base import HandEnv
from vqace.errors import InputError
from vqace.hand import joints as J

log = logging.getLogger(__name__)

ANCHORS = ("qpos", "target")  # what a chunk decode is conditioned on (ChunkedActionTransform's ``anchor``)


def scale_to_range(action: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """``[-1, 1] -> [low, high]`` per entry (IsaacGym's ``scale``): ``low + (action + 1) / 2 * (high - low)``."""
    return low + 0.5 * (action + 1.0) * (high - low)


class StableVecNorm(VecNormV2):
    """TorchRL's ``VecNormV2`` with a variance that cannot go negative.

    ``VecNormV2`` keeps running ``loc`` = E[x] and ``var`` = E[x^2] in float32. When it normalises, it takes
    ``sqrt(E[x^2] - E[x]^2)`` and only then clamps at ``eps``. For an input that hardly varies (entry 53 of a
    stacking run's observation: E[x^2] - E[x]^2 about 1e-6 against E[x^2] about 0.18), rounding in the running
    averages can push the difference below 0 after about 1M frames. Then ``sqrt`` is NaN, the clamp keeps the NaN,
    and every env's normalised observation and action turns NaN at once. A chunked cube-stacking run died this way
    at 923,648 frames (docs/rl.md). This class clamps ``E[x^2]`` at ``E[x]^2`` first, so such an input gets the
    ``eps`` scale: in the normalisation itself and in what reads the scale (``scale``, ``denorm``,
    ``to_observation_norm``). When the difference is positive, the output is bit for bit ``VecNormV2``'s, so runs
    and checkpoints are unchanged.
    """

    @staticmethod
    def _clamped(var, loc):
        return var.apply(lambda v, m: torch.maximum(v, m * m), loc)  # E[x^2] >= E[x]^2

    def _norm(self, data, loc, var, count):
        return super()._norm(data, loc, self._clamped(var, loc), count)

    def _get_loc_scale(self, loc_only: bool = False) -> tuple:
        if loc_only or not self.stateful:
            return super()._get_loc_scale(loc_only)
        live = self._var
        self._var = self._clamped(live, self._loc)  # what VecNormV2 reads, for this call only
        try:
            return super()._get_loc_scale()
        finally:
            self._var = live


class _HandActionTransform(Transform):
    """What both arms share: the env's ctrlranges, the plain mapping with its moving average, the reset targets."""

    invertible = True

    def __init__(self, moving_average: float = 1.0) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[K.ACTION], out_keys_inv=[K.ACTION])
        if not 0.0 < float(moving_average) <= 1.0:
            raise InputError(f"moving_average: expected a value in (0, 1], got {moving_average}")
        self.moving_average = float(moving_average)
        self._ready = False

    # ------------------------------------------------------------------ the env underneath
    def _base(self):
        parent = self.parent
        base = getattr(parent, "base_env", parent)
        if not isinstance(base, HandEnv):
            raise InputError(
                f"{type(self).__name__}: append it to a vqace HandEnv (got {type(base).__name__}); under a "
                "ParallelEnv, build TransformedEnv(make_env(...), transform) inside each worker"
            )
        return base

    def _setup(self) -> None:
        """Read the env's sizes and ranges once (the parent exists from the first reset on)."""
        if self._ready:
            return
        base = self._base()
        self._device = base.device
        self._dtype = base.dtype
        self.num_envs = int(base.num_envs)
        self.nu = int(base.nu)
        self._low = torch.as_tensor(base.ctrl_low, dtype=self._dtype, device=self._device)  # (nu,)
        self._high = torch.as_tensor(base.ctrl_high, dtype=self._dtype, device=self._device)
        self._u_prev = torch.zeros(self.num_envs, self.nu, dtype=self._dtype, device=self._device)  # (N, nu)
        self._init_state(base)
        self._ready = True

    def _init_state(self, base) -> None:
        """Allocate the subclass's state (called once by :meth:`_setup`)."""

    def _env_ctrl(self) -> torch.Tensor:
        """The env's current ctrl ``(N, nu)`` (after a reset: the reset targets)."""
        return torch.as_tensor(self._base().ctrl, device=self._device).to(self._dtype)

    @staticmethod
    def _reset_mask(tensordict: TensorDictBase | None, n: int, device) -> torch.Tensor:
        if tensordict is None or "_reset" not in tensordict.keys():
            return torch.ones(n, dtype=torch.bool, device=device)
        return tensordict.get("_reset").reshape(n).to(device)

    @staticmethod
    def _step_mask(tensordict: TensorDictBase, n: int, device) -> torch.Tensor | None:
        mask = tensordict.get("_step", None)
        return None if mask is None else mask.reshape(n).to(device)

    def _plain(self, action: torch.Tensor, cols: slice) -> torch.Tensor:
        """The plain mapping of ``action`` (N, c) in [-1, 1] for actuators ``cols``, with the moving average."""
        target = scale_to_range(action.clamp(-1.0, 1.0), self._low[cols], self._high[cols])
        if self.moving_average < 1.0:
            target = self.moving_average * target + (1.0 - self.moving_average) * self._u_prev[:, cols]
        return torch.minimum(torch.maximum(target, self._low[cols]), self._high[cols])

    def clone(self):
        """A copy with no parent and no dynamic state (set up again on its first reset)."""
        out = super().clone()
        out._ready = False
        return out

    # ------------------------------------------------------------------ specs
    def _policy_action_spec(self, env_spec: TensorSpec) -> Bounded:
        n, nu = env_spec.shape[:-1], env_spec.shape[-1]
        low = torch.full((*n, nu), -1.0, dtype=env_spec.dtype, device=env_spec.device)
        return Bounded(low=low, high=-low, shape=low.shape, dtype=env_spec.dtype, device=env_spec.device)

    def transform_action_spec(self, action_spec: TensorSpec) -> TensorSpec:
        if not isinstance(action_spec, Composite):
            return self._policy_action_spec(action_spec)
        action_spec = action_spec.clone()
        action_spec[K.ACTION] = self._policy_action_spec(action_spec[K.ACTION])
        return action_spec


class PlainActionTransform(_HandActionTransform):
    """The baseline arm: actions in [-1, 1] per actuator -> absolute targets within the ctrlranges.

    ``u = clip(ma * scale(a, low, high) + (1 - ma) * u_prev, low, high)`` for every actuator (hand and arm); see
    the module docstring.

    Args:
        moving_average: ``ma`` in (0, 1]; 1.0 (default) plays the targets directly.

    The action spec becomes Bounded [-1, 1] of the env's shape ``(N, nu)``. With ``moving_average < 1`` its state
    (``u_prev``) is saved in ``state_dict()`` / :meth:`get_state`.
    """

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._setup()
        action = tensordict.get(K.ACTION).to(self._device, self._dtype)
        u = self._plain(action, slice(None))
        mask = self._step_mask(tensordict, self.num_envs, self._device)
        self._u_prev = u if mask is None else torch.where(mask[:, None], u, self._u_prev)
        tensordict.set(K.ACTION, u)
        return tensordict

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._setup()
        mask = self._reset_mask(tensordict, self.num_envs, self._device)
        self._u_prev = torch.where(mask[:, None], self._env_ctrl(), self._u_prev)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def get_state(self) -> dict:
        """The dynamic state (``u_prev`` (N, nu)); empty before the first reset."""
        return {"u_prev": self._u_prev.clone()} if self._ready else {}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state` output."""
        if not state:
            return
        self._setup()
        self._u_prev = state["u_prev"].to(self._device, self._dtype).clone()

    def get_extra_state(self) -> dict:
        return self.get_state()

    def set_extra_state(self, state: dict) -> None:
        self.set_state(state)


class ChunkedActionTransform(_HandActionTransform):
    """The paper's action-chunked system: the policy picks which action chunk plays and adds a residual.

    See the module docstring for the equations, the observation keys and where to append it.

    Args:
        tokenizer: a discrete VQ-ACE tokenizer (``decode_short``, ``config.codebook_size`` = K,
            ``config.short_chunk_steps``); frozen and put in eval mode here. It must match the env's joints and fps.
        delta_max: the hand residual's range (rad): ``delta = delta_max * a_hand``.
        u_max: the chunk-selection action's range: ``u_s`` in ``[-u_max, u_max]^K``.
        moving_average: the plain mapping's ``ma`` for the non-hand DoF (as :class:`PlainActionTransform`).
        seed: seed of the transform's own generator for the U(0, 1) draws of ``x_s`` (``None``: from
            ``torch.initial_seed()``); TorchRL's ``env.set_seed`` seeds the base env only, so pass it here.
        device: where the tokenizer decodes (``None``: the env's device).
        anchor: the ``q_t`` a trigger decodes from: ``"qpos"`` (the paper's equations: the ``hand_qpos`` the policy
            observed) or ``"target"`` (the hand target this step executes, ``a_t + delta`` clamped to the range).
            Under contact the fingers sit short of their targets, so a ``qpos`` decode starts the new chunk at
            the measured pose and drops the offset that was pressing on the object; ``"target"`` keeps it. The
            tokenizer was trained on glove frames, where ``q_t`` is the commanded pose, not a measured one.
        min_chunk_steps: the steps a chunk plays before a trigger may replace it (0 or 1: the paper's equations,
            a trigger at any step; ``short_chunk_steps``: every chunk plays to its end). A suppressed trigger is a
            step without one (``x_s <- x_s + u_s``), so it fires at the first step allowed. Not in the paper: an
            ablation for policies that re-trigger every few steps, which plays only the first steps of each
            chunk (docs/rl.md).

    The paper gives no values for ``delta_max`` and ``u_max``. The defaults: ``delta_max = 0.1`` rad (about a
    tenth of a finger joint's range); ``u_max = 0.25``, so that a policy whose ``u_s`` is uniformly random
    triggers about once per short chunk: every 9.7 steps at K = 4 in the steady state (simulated; 40 steps at
    ``u_max = 0.1``, 3.8 at 0.5). With ``u_max >= 1`` a policy can pick any code at any step.
    """

    def __init__(self, tokenizer, delta_max: float = 0.1, u_max: float = 0.25, moving_average: float = 1.0,
                 seed: int | None = None, device: str | torch.device | None = None, anchor: str = "qpos",
                 min_chunk_steps: int = 0) -> None:
        super().__init__(moving_average=moving_average)
        cfg = getattr(tokenizer, "config", None)
        if cfg is None or not hasattr(tokenizer, "decode_short"):
            raise InputError(f"tokenizer: expected a VQACETokenizer, got {type(tokenizer).__name__}")
        if not getattr(cfg, "is_discrete", True) or int(getattr(cfg, "codebook_size", 0)) < 2:
            raise InputError("tokenizer: chunk selection needs a discrete tokenizer (a codebook), not a VAE")
        if not delta_max >= 0:
            raise InputError(f"delta_max: expected a non-negative residual range, got {delta_max}")
        if not u_max > 0:
            raise InputError(f"u_max: expected a positive range, got {u_max}")
        if anchor not in ANCHORS:
            raise InputError(f"anchor: expected one of {list(ANCHORS)}, got {anchor!r}")
        if (isinstance(min_chunk_steps, bool) or not isinstance(min_chunk_steps, (int, float))
                or not 0 <= min_chunk_steps <= int(cfg.short_chunk_steps) or int(min_chunk_steps) != min_chunk_steps):
            raise InputError(f"min_chunk_steps: expected an integer from 0 to the chunk's {cfg.short_chunk_steps} "
                             f"steps, got {min_chunk_steps}")
        tokenizer.eval()
        tokenizer.requires_grad_(False)
        # not a submodule: the transform's state_dict holds its dynamic state only, never the tokenizer's weights
        object.__setattr__(self, "_tokenizer", tokenizer)
        self.codebook_size = int(cfg.codebook_size)
        self.chunk_steps = int(cfg.short_chunk_steps)
        self.delta_max = float(delta_max)
        self.u_max = float(u_max)
        self.anchor = anchor
        self.min_chunk_steps = int(min_chunk_steps)
        self._decode_device = None if device is None else torch.device(device)
        self._gen = torch.Generator()
        self._gen.manual_seed(torch.initial_seed() if seed is None else int(seed))

    def clone(self) -> ChunkedActionTransform:
        """A copy with no parent and no dynamic state (set up again on its first reset), its own generator."""
        out = super().clone()
        out._ready = False
        out._gen = torch.Generator()
        out._gen.set_state(self._gen.get_state())
        return out

    @property
    def tokenizer(self):
        """The frozen tokenizer that decodes the chunks."""
        return self._tokenizer

    # ------------------------------------------------------------------ attaching
    def set_container(self, container) -> None:
        super().set_container(container)
        base = getattr(self.parent, "base_env", None)
        if base is not None and hasattr(base, "check_compatible"):
            base.check_compatible(self._tokenizer, where="tokenizer")

    def _init_state(self, base) -> None:
        if base.nu < J.NUM_JOINTS:
            raise InputError(f"{base.NAME}: the env drives {base.nu} actuators, fewer than the hand's {J.NUM_JOINTS}")
        base.check_compatible(self._tokenizer, where="tokenizer")
        self._decode_device = self._decode_device or self._device
        self._tokenizer.to(self._decode_device)
        self._decode_dtype = next(self._tokenizer.parameters()).dtype
        log.debug("%s: chunk selection over K=%d codes, %d-step chunks, decoding on %s", base.NAME,
                  self.codebook_size, self.chunk_steps, self._decode_device)
        n, k, s, h = self.num_envs, self.codebook_size, self.chunk_steps, J.NUM_JOINTS
        dev, dt = self._device, self._dtype
        self._x = torch.zeros(n, k, dtype=dt, device=dev)  # x_s
        self._chunk = torch.zeros(n, s, h, dtype=dt, device=dev)  # A_t
        self._pos = torch.zeros(n, dtype=torch.long, device=dev)  # step of a_t in A_t
        self._q = torch.zeros(n, h, dtype=dt, device=dev)  # the last observed hand_qpos
        self._trigger = torch.zeros(n, 1, dtype=torch.bool, device=dev)

    def _draw(self, n: int) -> torch.Tensor:
        """``n`` fresh ``x_s`` rows from U(0, 1)^K (CPU generator, so a seed gives the same draws on any device)."""
        return torch.rand(n, self.codebook_size, generator=self._gen).to(self._device, self._dtype)

    def nominal(self) -> torch.Tensor:
        """``a_t`` (N, 11): the chunk's step the next action's residual is added to."""
        return self._chunk[torch.arange(self.num_envs, device=self._device), self._pos]

    # ------------------------------------------------------------------ specs
    def _policy_action_spec(self, env_spec: TensorSpec) -> Bounded:
        n, nu, k = env_spec.shape[:-1], env_spec.shape[-1], self.codebook_size
        low = torch.cat([torch.full((*n, nu), -1.0), torch.full((*n, k), -self.u_max)], dim=-1)
        low = low.to(device=env_spec.device, dtype=env_spec.dtype)
        return Bounded(low=low, high=-low, shape=low.shape, dtype=env_spec.dtype, device=env_spec.device)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        shape, dev = observation_spec.shape, observation_spec.device
        dtype = observation_spec[K.HAND_QPOS].dtype
        observation_spec[K.CHUNK_ACTION] = Unbounded(shape=(*shape, J.NUM_JOINTS), dtype=dtype, device=dev)
        observation_spec[K.CHUNK_SELECT] = Unbounded(shape=(*shape, self.codebook_size), dtype=dtype, device=dev)
        observation_spec[K.CHUNK_TRIGGER] = Binary(n=1, shape=(*shape, 1), dtype=torch.bool, device=dev)
        return observation_spec

    # ------------------------------------------------------------------ dynamics
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._setup()
        h, nu = J.NUM_JOINTS, self.nu
        action = tensordict.get(K.ACTION).to(self._device, self._dtype)  # (N, nu + K)
        a_hand = action[:, :h].clamp(-1.0, 1.0)
        u_s = action[:, nu:].clamp(-self.u_max, self.u_max)
        hand = self.nominal() + self.delta_max * a_hand
        hand = torch.minimum(torch.maximum(hand, self._low[:h]), self._high[:h])
        u = torch.cat([hand, self._plain(action[:, h:nu], slice(h, nu))], dim=1) if nu > h else hand

        active = self._step_mask(tensordict, self.num_envs, self._device)
        select = self._x + u_s  # (N, K)
        trigger = select.max(dim=1).values > 1.0
        if self.min_chunk_steps > 1:  # the chunk has played pos + 1 steps, this one included
            trigger &= self._pos + 1 >= self.min_chunk_steps
        if active is not None:
            trigger &= active
            u_prev = torch.where(active[:, None], u, self._u_prev)
            x = torch.where(active[:, None], select, self._x)
            pos = torch.where(active, (self._pos + 1).clamp(max=self.chunk_steps - 1), self._pos)
        else:
            u_prev, x, pos = u, select, (self._pos + 1).clamp(max=self.chunk_steps - 1)
        ids = trigger.nonzero().squeeze(1)
        if ids.numel():
            codes = select[ids].argmax(dim=1)
            q = self._q[ids] if self.anchor == "qpos" else hand[ids]
            with torch.no_grad():
                chunk = self._tokenizer.decode_short(q.to(self._decode_device, self._decode_dtype),
                                                     codes.to(self._decode_device))  # (n, S, 11)
            self._chunk[ids] = chunk.to(self._device, self._dtype)
            x[ids] = self._draw(ids.numel())
            pos[ids] = 0
        self._u_prev, self._x, self._pos, self._trigger = u_prev, x, pos, trigger[:, None]
        tensordict.set(K.ACTION, u)
        return tensordict

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        self._q = td.get(K.HAND_QPOS).to(self._device, self._dtype).clone()
        td.set(K.CHUNK_ACTION, self.nominal().to(td.device))
        td.set(K.CHUNK_SELECT, self._x.clone().to(td.device))
        td.set(K.CHUNK_TRIGGER, self._trigger.clone().to(td.device))
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._setup()
        mask = self._reset_mask(tensordict, self.num_envs, self._device)
        ids = mask.nonzero().squeeze(1)
        if ids.numel():
            ctrl = self._env_ctrl()[ids]  # (n, nu) the reset targets
            self._u_prev[ids] = ctrl
            self._chunk[ids] = ctrl[:, None, : J.NUM_JOINTS].expand(-1, self.chunk_steps, -1)
            self._pos[ids] = 0
            self._x[ids] = self._draw(ids.numel())
            self._trigger[ids] = False
        return self._write(tensordict_reset)

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """The dynamic state, enough for an exact resume (empty before the first reset).

        Returns:
            ``x_s`` (N, K), ``chunk`` (N, S, 11), ``pos`` (N,) int64 (step of ``a_t`` in the chunk), ``u_prev``
            (N, nu) (previous targets), ``q`` (N, 11) (the last observed ``hand_qpos``, the next decode's
            condition), ``trigger`` (N, 1) bool, ``rng`` (the generator's state, uint8).
        """
        if not self._ready:
            return {}
        return {"x_s": self._x.clone(), "chunk": self._chunk.clone(), "pos": self._pos.clone(),
                "u_prev": self._u_prev.clone(), "q": self._q.clone(), "trigger": self._trigger.clone(),
                "rng": self._gen.get_state()}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state` output (shapes must match this env's)."""
        if not state:
            return
        self._setup()
        for name, attr in (("x_s", "_x"), ("chunk", "_chunk"), ("pos", "_pos"), ("u_prev", "_u_prev"),
                           ("q", "_q"), ("trigger", "_trigger")):
            value, current = state[name], getattr(self, attr)
            if tuple(value.shape) != tuple(current.shape):
                raise InputError(f"state[{name!r}]: expected shape {tuple(current.shape)}, got {tuple(value.shape)}")
            setattr(self, attr, value.to(current.device, current.dtype).clone())
        self._gen.set_state(state["rng"].clone())

    def get_extra_state(self) -> dict:
        return self.get_state()

    def set_extra_state(self, state: dict) -> None:
        self.set_state(state)
