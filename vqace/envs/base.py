"""The base class of every vqace task: a batch of N MuJoCo simulations stepped in C threads, as a TorchRL env.

:class:`HandEnv` owns the physics (:class:`mujoco.batch.Batch`), the specs, reset / step, the cost-to-reward
plumbing, state get/set and rendering. A task is a small subclass that describes its scene, costs and resets.

Task hook interface (what a subclass implements)
------------------------------------------------

Class attributes:
    ``NAME`` (str): the registry name.
    ``OBJECT_BODY`` (str): the free-jointed body whose pose / velocity are observed (``object_pos``,
        ``object_quat`` wxyz, ``object_vel`` = linear then angular velocity, both in the world frame).
    ``GOAL_DIM`` (int): length of the per-env goal vector (observed as ``goal``).
    ``COST_TERMS`` (tuple of :class:`vqace.envs.costs.CostTerm`): the cost as MuJoCo MPC writes it,
        ``cost = sum_i w_i * n_i(r_i)``: each term's name, norm (with its parameters) and default weight. An instance
        may override weights (``cost_weights={name: w}``; :attr:`HandEnv.cost_weights` holds the ones in use). Every
        unweighted term ``n_i(r_i)`` is also observed under ``("cost_terms", name)``.
    ``SUCCESS_BONUS`` (float): the default reward's bonus, ``reward = -cost + SUCCESS_BONUS * success``.
    ``REWARD_TERMS`` (tuple of str): the names of :meth:`HandEnv.reward_terms`' terms, in summing order (default
        ``("neg_cost", "success_bonus")``); each is observed under ``("reward_terms", name)``.
    ``CAMERA`` (dict): keyword arguments of :func:`vqace.envs.scene.add_stage` (where the ``main`` camera looks).

Methods:
    ``build_scene(spec, hand)``: add everything to ``spec`` (an :class:`mujoco.MjSpec` that already holds the
        stage: timestep, floor, lights, the ``main`` camera). Attach the hand spec with
        :func:`vqace.envs.scene.attach_hand` *before* adding any other actuator, so the hand's 11 actuators come
        first in joint-table order, then the wrist / arm actuators. Add any sensors the costs need (position /
        velocity stage sensors only: acceleration-stage values are not current after a step).
        ``self.hand_geometry`` (:func:`vqace.envs.scene.hand_frames` of the hand: palm centre, palm normal, finger
        direction, the palm-up rotation) is available here, to place the hand whatever model it is.
    ``setup()``: called once after compiling (``self.model`` exists): look up ids / addresses the hooks need.
    ``sample_reset(n)``: the reset distribution. Return a :class:`ResetSample` of ``n`` initial ``qpos``
        ``(n, nq)``, ``qvel`` ``(n, nv)``, ``ctrl`` ``(n, nu)`` and ``goal`` ``(n, GOAL_DIM)``, drawn with
        ``self.np_random``; :meth:`HandEnv.default_qpos` gives ``qpos0`` with the hand at an actuator vector.
    ``residuals(phys, goal)``: one residual ``(..., dim)`` per cost term (a dict keyed by term name) from a
        :class:`Physics` view whose arrays have any leading shape ``(...)`` (``(N,)`` when stepping, ``(K, H)`` in
        the open-loop evaluator) and the goal ``(..., GOAL_DIM)``. Must be vectorised numpy: no loop over the
        leading dims. The base turns them into terms (:meth:`HandEnv.cost_terms`) and the cost
        (:meth:`HandEnv.total_cost`).
    ``advance_goal(goal, steps)`` (optional): the goal ``steps`` control steps later, for a goal that moves with
        time (ball rolling's reference orientation). The env advances ``self.goal`` by one step before it scores
        each step; the open-loop evaluator does the same over its horizon. The default keeps the goal.
    ``success(phys, goal)``: bool ``(...,)``.
    ``terminated(phys, goal)``: bool ``(...,)``: the episode ends (e.g. the object was dropped).
    ``reward_terms(phys, goal, action, success, terminated)`` (optional): the reward of a step as named terms
        ``(N,)`` (keys :attr:`REWARD_TERMS`), the reward being their sum: the RL way of scoring the task, beside the
        MPC cost. ``action`` is the applied control normalised to [-1, 1] of each ctrl range
        (:meth:`HandEnv.normalized_action`), ``success`` / ``terminated`` the step's flags (``terminated``: the
        task's test or a MuJoCo instability). ``phys.cache["cost"]`` holds the step's cost. The default is
        ``neg_cost = -cost`` and ``success_bonus = SUCCESS_BONUS * success`` (the MPC tasks').
    ``ends_episode(success)`` (optional): bool ``(N,)``: the episode ends after this step's success counting
        (e.g. after enough consecutive successes); ``terminated`` fires, the reward is not changed. Default: never.
    ``extra_observation_layout()`` / ``extra_observations(phys)`` (optional): more observation keys, ``[(key,
        size)]`` and a dict of ``(N, size)`` float arrays, appended after ``goal`` in ``observation`` (the RL tasks:
        previous action, goal relative to the object, fingertip positions). Default: none.
    ``on_success(ids)`` (optional): goal handling after the envs ``ids`` (int array) succeeded, e.g. draw a new goal
        into ``self.goal[ids]`` or re-randomise the object through ``self.qpos`` / ``self.qvel`` (live views of
        the batch state). The default keeps the goal. The base counts successes per episode (``success_count``).

Observation keys (``vqace.keys``): ``hand_qpos`` / ``hand_qvel`` (11, actuator space, joint-table order),
``arm_qpos`` / ``arm_qvel`` (the joints driven by the actuators after the hand's: wrist or arm; absent when there
are none), ``object_pos`` (3), ``object_quat`` (4, wxyz), ``object_vel`` (6), ``goal``, ``observation`` (all of these
concatenated, for policies that want one vector; a task's extra observations follow ``goal``), ``success`` (bool),
``success_count`` (int64), ``episode_success`` (bool, ``success_count > 0``: latched until the episode ends),
``cost``, ``cost_terms`` and ``reward_terms`` (zero in reset outputs). The action is one flat
:class:`~torchrl.data.Bounded` vector of absolute targets within the ctrlranges, in model actuator order.
"""

from __future__ import annotations

import logging
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import mujoco
import mujoco.batch
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from vqace import keys as K
from vqace.errors import CompatibilityError, InputError
from vqace.hand import joints as J
from vqace.hand import model as hand_model
from vqace.hand.compat import check_compatible
from vqace.envs import costs, scene

log = logging.getLogger(__name__)

#: MuJoCo warnings that mean the simulation went unstable (the env terminates those envs and logs it).
UNSTABLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)


@dataclass
class Physics:
    """Physics quantities with any leading shape ``(...)``, as the cost hooks see them.

    Attributes:
        qpos: ``(..., nq)``.
        qvel: ``(..., nv)``.
        ctrl: ``(..., nu)``, the controls applied during the step that ended here.
        sensordata: ``(..., nsensordata)``, current with qpos / qvel (position and velocity stage sensors).
        cache: derived quantities (object pose / velocity) computed once per view by the helpers of
            :class:`HandEnv`; tasks may store their own (the view lives for one evaluation).
    """

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    sensordata: np.ndarray
    cache: dict = field(default_factory=dict)


@dataclass
class ResetSample:
    """Initial states for ``n`` envs: qpos ``(n, nq)``, qvel ``(n, nv)``, ctrl ``(n, nu)``, goal ``(n, G)``."""

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    goal: np.ndarray


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ~10 us of Python per call on small arrays; this is the same product
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_rotate(quat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate vectors ``(..., 3)`` by unit quaternions ``(..., 4)`` (wxyz)."""
    w = quat[..., :1]
    u = quat[..., 1:]
    t = 2.0 * _cross(u, vec)
    return vec + w * t + _cross(u, t)


def quat_conj(quat: np.ndarray) -> np.ndarray:
    """Conjugate of quaternions ``(..., 4)`` (wxyz)."""
    return quat * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions ``(..., 4)`` (wxyz)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def rotation_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between unit quaternions ``(..., 4)`` (wxyz), in [0, pi]."""
    dot = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Rotations about world z ``(..., 4)`` (wxyz) of angles ``(...,)``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def random_quat(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniformly random unit quaternions ``(n, 4)`` (wxyz), canonicalised to w >= 0."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


class HandEnv(EnvBase):
    """N simulations of one task scene, stepped together in C threads; see the module docstring for the hooks.

    Args:
        num_envs: N, the batch size.
        seed: seed of the reset / goal distribution (``None``: random).
        hand_model: a hand MJCF path (``None``: the project's model); it must carry the joint table's names.
        device: torch device of the tensors (the physics runs on the CPU).
        control_hz: control rate; the frame skip is ``1 / (control_hz * timestep)`` physics steps.
        frame_skip: overrides ``control_hz`` when given.
        max_episode_steps: ``truncated`` fires after this many steps.
        nthread: C threads stepping the batch (``None``: ``min(N, os.cpu_count())``).
        dtype: float dtype of observations, actions, rewards.
        cost_weights: weights of this instance, ``{term: w}``, overriding the task's defaults for those terms
            (see :attr:`COST_TERMS`); an unknown term name is an :class:`~vqace.errors.InputError`.
        timestep: physics timestep (s) of this instance's model (default: the scenes' 0.002). A planning model
            with ``timestep=0.01`` and the default ``control_hz=50`` steps 2 physics steps per control step: the
            same 20 ms control period at a fifth of the work (MuJoCo MPC plans at 5-10 ms). Its state rows have
            the same layout as the 2 ms env's, so an :class:`~vqace.envs.evaluator.OpenLoopEvaluator` built on it
            scores candidates from the 2 ms env's states.
        emit_state: also write the full simulator state, :meth:`get_state`'s ``physics`` row ``(N, nstate)``
            float64, into every reset and step output under ``sim_state`` (``vqace.keys.SIM_STATE``), so that a
            policy (a planner) sees the state through the tensordict, also under multi-process collectors;
            :meth:`hand_q_from_state` reads the hand's joint positions from it.
    """

    NAME: ClassVar[str] = ""
    OBJECT_BODY: ClassVar[str] = "object"
    GOAL_DIM: ClassVar[int] = 0
    COST_TERMS: ClassVar[tuple[costs.CostTerm, ...]] = ()
    SUCCESS_BONUS: ClassVar[float] = 0.0
    REWARD_TERMS: ClassVar[tuple[str, ...]] = ("neg_cost", "success_bonus")
    CAMERA: ClassVar[dict] = {}

    batch_locked = True
    _has_frame_skip = True  # the physics substeps are ours: TorchRL must not wrap the env in a FrameSkipTransform

    def __init__(
        self,
        num_envs: int = 1,
        seed: int | None = None,
        hand_model: str | Path | None = None,
        device: str | torch.device = "cpu",
        control_hz: float = 50.0,
        frame_skip: int | None = None,
        max_episode_steps: int = 500,
        nthread: int | None = None,
        dtype: torch.dtype = torch.float32,
        cost_weights: dict[str, float] | None = None,
        timestep: float | None = None,
        emit_state: bool = False,
    ) -> None:
        if num_envs < 1:
            raise InputError(f"num_envs: expected a positive integer, got {num_envs}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs = int(num_envs)
        self.dtype = dtype
        self.emit_state = bool(emit_state)
        self.cost_weights: dict[str, float] = costs.resolve_weights(self.COST_TERMS, cost_weights, self.NAME)
        if timestep is not None and not (np.isfinite(timestep) and 0 < timestep <= 0.05):
            raise InputError(f"timestep: expected a physics timestep in (0, 0.05] s, got {timestep}")
        self._timestep = None if timestep is None else float(timestep)
        self.max_episode_steps = int(max_episode_steps)
        self.hand_model_path = None if hand_model is None else Path(hand_model)

        self.spec = self._build_spec(hand_model)
        self.model = self._compile(self.spec)
        scene.check_actuator_order(self.model, f"{self.NAME} scene")
        timestep = self.model.opt.timestep
        if frame_skip is None:
            ratio = 1.0 / (control_hz * timestep)
            frame_skip = int(round(ratio))
            if frame_skip < 1 or abs(ratio - frame_skip) > 1e-6:
                raise InputError(
                    f"control_hz: {control_hz} Hz is not a whole number of {timestep} s physics steps"
                )
        if int(frame_skip) < 1:
            raise InputError(f"frame_skip: expected a positive integer, got {frame_skip}")
        self.frame_skip = int(frame_skip)
        self.nthread = int(nthread) if nthread is not None else max(1, min(self.num_envs, os.cpu_count() or 1))
        self.batch = mujoco.batch.Batch(self.model, self.num_envs, self.nthread)
        self.qpos = self.batch.bind("qpos")  # (N, nq) live views of the state rows
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self.sensordata = self.batch.bind("sensordata") if self.model.nsensordata else np.zeros((self.num_envs, 0))
        self._data = mujoco.MjData(self.model)  # scratch, for kinematics helpers and rendering

        self._index_model()
        self.setup()
        self.goal = np.zeros((self.num_envs, self.GOAL_DIM))
        self.step_count = np.zeros(self.num_envs, dtype=np.int64)
        self.success_count = np.zeros(self.num_envs, dtype=np.int64)
        self._renderer = None
        self.np_random = np.random.default_rng(seed)
        self._make_specs()

    # ------------------------------------------------------------------ task hooks
    def build_scene(self, spec: mujoco.MjSpec, hand: mujoco.MjSpec) -> None:
        """Add the task's bodies, actuators and sensors to ``spec``; see the module docstring."""
        raise NotImplementedError

    def setup(self) -> None:
        """Look up what the hooks need in ``self.model`` (called once after compiling)."""

    def sample_reset(self, n: int) -> ResetSample:
        """Draw ``n`` initial states and goals with ``self.np_random``."""
        raise NotImplementedError

    def residuals(self, phys: Physics, goal: np.ndarray) -> dict[str, np.ndarray]:
        """One residual ``(..., dim)`` per term of :attr:`COST_TERMS`, keyed by term name."""
        raise NotImplementedError

    def advance_goal(self, goal: np.ndarray, steps: int | np.ndarray = 1) -> np.ndarray:
        """The goal ``(..., GOAL_DIM)`` ``steps`` control steps later (``steps`` broadcasts against ``goal[..., 0]``).

        The default: the goal does not move.
        """
        return np.broadcast_to(goal, np.broadcast_shapes(goal.shape, np.shape(steps) + (goal.shape[-1],))).copy()

    def goal_sequence(self, goal: np.ndarray, horizon: int) -> np.ndarray:
        """The goals ``(..., horizon, GOAL_DIM)`` at the end of each of the next ``horizon`` control steps, from the
        goal ``(..., GOAL_DIM)`` of the current state (what the env would score those steps against)."""
        goal = np.asarray(goal, dtype=np.float64)
        steps = np.arange(1, horizon + 1)
        return self.advance_goal(goal[..., None, :], steps.reshape((1,) * (goal.ndim - 1) + (horizon,)))

    def success(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        """Bool ``(...,)``: the task is achieved in this state."""
        raise NotImplementedError

    def terminated(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        """Bool ``(...,)``: the episode must end in this state."""
        raise NotImplementedError

    def on_success(self, ids: np.ndarray) -> None:
        """Goal handling after envs ``ids`` succeeded (default: keep the goal)."""

    def on_goal_change(self, ids: np.ndarray) -> None:
        """Called after ``self.goal[ids]`` moved (:meth:`advance_goal`): e.g. move a goal marker (default: none)."""

    def reward_terms(
        self, phys: Physics, goal: np.ndarray, action: np.ndarray, success: np.ndarray, terminated: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The step's reward as terms ``(N,)`` keyed by :attr:`REWARD_TERMS` (the reward is their sum).

        Args:
            phys: the step's end state (``phys.cache["cost"]`` holds its cost ``(N,)``).
            goal: ``(N, GOAL_DIM)``, the goal the step is scored against (before :meth:`on_success`).
            action: ``(N, nu)``, the applied control normalised to [-1, 1] of each ctrl range.
            success: bool ``(N,)``.
            terminated: bool ``(N,)``: the task's termination test or a MuJoCo instability.

        The default (the MPC tasks): ``neg_cost = -cost``, ``success_bonus = SUCCESS_BONUS * success``.
        """
        cost = phys.cache["cost"] if "cost" in phys.cache else self.total_cost(self.cost_terms(phys, goal))
        return {"neg_cost": -cost, "success_bonus": self.SUCCESS_BONUS * success}

    def ends_episode(self, success: np.ndarray) -> np.ndarray:
        """Bool ``(N,)``: end the episode after this step (``success_count`` already counts it). Default: never."""
        return np.zeros(self.num_envs, dtype=bool)

    def extra_observation_layout(self) -> list[tuple[str, int]]:
        """``[(key, size)]`` of the task's extra observations, appended after ``goal`` (default: none)."""
        return []

    def extra_observations(self, phys: Physics) -> dict[str, np.ndarray]:
        """The extra observations ``{key: (N, size)}`` of :meth:`extra_observation_layout` in state ``phys``."""
        return {}

    # ------------------------------------------------------------------ construction
    def _build_spec(self, hand_model_path) -> mujoco.MjSpec:
        hand = scene.load_hand_spec(hand_model_path)
        spec = mujoco.MjSpec()
        spec.compiler.degree = False  # every angle the tasks give (joint ranges, orientations) is in radians
        spec.modelname = self.NAME or type(self).__name__
        scene.add_stage(spec, **self.CAMERA)
        if self._timestep is not None:
            spec.option.timestep = self._timestep
            hand.option.timestep = self._timestep  # (attaching keeps the parent's; the same value does not warn)
        self.hand_geometry = scene.hand_frames(hand)
        self.build_scene(spec, hand)
        return spec

    def _compile(self, spec: mujoco.MjSpec) -> mujoco.MjModel:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*empty prefix.*")
            try:
                return spec.compile()
            except ValueError as exc:
                where = self.hand_model_path or hand_model.DEFAULT_MODEL
                raise InputError(f"{where}: the {self.NAME} scene does not compile: {' '.join(str(exc).split())}")

    def _index_model(self) -> None:
        m = self.model
        self.nu = m.nu
        trn_joint = m.actuator_trnid[:, 0]
        if np.any(m.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT):
            raise CompatibilityError(f"{self.NAME}: every actuator must drive a joint (position control)")
        self._act_qposadr = m.jnt_qposadr[trn_joint]
        self._act_dofadr = m.jnt_dofadr[trn_joint]
        self.ctrl_low = m.actuator_ctrlrange[:, 0].copy()
        self.ctrl_high = m.actuator_ctrlrange[:, 1].copy()
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self.OBJECT_BODY)
        if body < 0 or m.body_jntnum[body] != 1 or m.jnt_type[m.body_jntadr[body]] != mujoco.mjtJoint.mjJNT_FREE:
            raise CompatibilityError(f"{self.NAME}: OBJECT_BODY {self.OBJECT_BODY!r} must be a body with a free joint")
        jnt = m.body_jntadr[body]
        self._obj_qadr = int(m.jnt_qposadr[jnt])
        self._obj_dadr = int(m.jnt_dofadr[jnt])
        # mjSTATE_FULLPHYSICS columns inside the batch's mjSTATE_INTEGRATION rows (state components in bit order).
        full, integ = mujoco.mjtState.mjSTATE_FULLPHYSICS.value, mujoco.mjtState.mjSTATE_INTEGRATION.value
        cols, offset, component = [], 0, {}
        for bit in range(mujoco.mjtState.mjNSTATE.value):
            comp = 1 << bit
            if not comp & integ:
                continue
            size = mujoco.mj_stateSize(m, comp)
            component[comp] = np.arange(offset, offset + size)
            if comp & full:
                cols.extend(range(offset, offset + size))
            offset += size
        self.nstate = self.batch.nstate
        if offset != self.nstate:  # the batch's rows are mjSTATE_INTEGRATION, components in bit order
            raise RuntimeError(f"unexpected mujoco.batch state layout: {offset} != {self.nstate} columns")
        self.full_state_columns = np.asarray(cols, dtype=np.int64)
        self.ctrl_columns = component[mujoco.mjtState.mjSTATE_CTRL.value]
        self.qpos_columns = component[mujoco.mjtState.mjSTATE_QPOS.value]
        self.qvel_columns = component[mujoco.mjtState.mjSTATE_QVEL.value]
        self.warmstart_columns = component[mujoco.mjtState.mjSTATE_WARMSTART.value]

    def _obs_layout(self) -> list[tuple[str, int]]:
        layout = [(K.HAND_QPOS, J.NUM_JOINTS), (K.HAND_QVEL, J.NUM_JOINTS)]
        if self.nu > J.NUM_JOINTS:
            layout += [(K.ARM_QPOS, self.nu - J.NUM_JOINTS), (K.ARM_QVEL, self.nu - J.NUM_JOINTS)]
        layout += [(K.OBJECT_POS, 3), (K.OBJECT_QUAT, 4), (K.OBJECT_VEL, 6), (K.GOAL, self.GOAL_DIM)]
        return layout + self.extra_observation_layout()

    def _make_specs(self) -> None:
        n, dev = self.num_envs, self.device
        layout = self._obs_layout()
        self._layout = layout
        self._n_extra = len(self.extra_observation_layout())
        self.obs_dim = sum(size for _, size in layout)
        obs = {key: Unbounded(shape=(n, size), dtype=self.dtype, device=dev) for key, size in layout}
        obs[K.OBSERVATION] = Unbounded(shape=(n, self.obs_dim), dtype=self.dtype, device=dev)
        obs[K.SUCCESS] = Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev)
        obs[K.SUCCESS_COUNT] = Unbounded(shape=(n, 1), dtype=torch.int64, device=dev)
        obs[K.EPISODE_SUCCESS] = Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev)
        obs[K.COST] = Unbounded(shape=(n, 1), dtype=self.dtype, device=dev)
        if self.emit_state:
            obs[K.SIM_STATE] = Unbounded(shape=(n, self.nstate), dtype=torch.float64, device=dev)
        obs[K.COST_TERMS] = Composite(
            {t.name: Unbounded(shape=(n, 1), dtype=self.dtype, device=dev) for t in self.COST_TERMS},
            shape=(n,), device=dev,
        )
        obs[K.REWARD_TERMS] = Composite(
            {name: Unbounded(shape=(n, 1), dtype=self.dtype, device=dev) for name in self.REWARD_TERMS},
            shape=(n,), device=dev,
        )
        self.observation_spec = Composite(obs, shape=(n,), device=dev)
        low = torch.as_tensor(self.ctrl_low, dtype=self.dtype).expand(n, self.nu).clone()
        high = torch.as_tensor(self.ctrl_high, dtype=self.dtype).expand(n, self.nu).clone()
        self.action_spec = Bounded(low=low, high=high, shape=(n, self.nu), dtype=self.dtype, device=dev)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=self.dtype, device=dev)
        self.full_done_spec = Composite(
            {
                K.DONE: Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev),
                K.TERMINATED: Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev),
                K.TRUNCATED: Binary(n=1, shape=(n, 1), dtype=torch.bool, device=dev),
            },
            shape=(n,), device=dev,
        )

    # ------------------------------------------------------------------ helpers for tasks
    @property
    def moving_goal(self) -> bool:
        """Whether the task's goal moves with time (it overrides :meth:`advance_goal`)."""
        return type(self).advance_goal is not HandEnv.advance_goal

    @property
    def dt(self) -> float:
        """Seconds of simulated time per env step."""
        return self.frame_skip * self.model.opt.timestep

    @property
    def hand_ctrl_ids(self) -> np.ndarray:
        """Actuator indices of the hand (the first 11)."""
        return np.arange(J.NUM_JOINTS)

    def normalized_action(self, ctrl: np.ndarray) -> np.ndarray:
        """Controls ``(..., nu)`` mapped to [-1, 1] of each ctrl range (-1 at the low end), clipped as MuJoCo clamps
        them: the env-side action of an RL policy, whatever parametrisation it acts through."""
        return np.clip(2.0 * (ctrl - self.ctrl_low) / (self.ctrl_high - self.ctrl_low) - 1.0, -1.0, 1.0)

    def dof_reset_noise(self, n: int, center: np.ndarray, interval: float, ids: np.ndarray) -> np.ndarray:
        """IsaacGymEnvs' ``resetDofPosRandomInterval``: ``n`` draws ``(n, len(ids))`` of the actuated joints ``ids``
        uniform in ``[center + interval * (low - center), center + interval * (high - center)]`` of their ctrl
        ranges (``interval`` 0: ``center``), drawn with ``self.np_random``."""
        low, high = self.ctrl_low[ids], self.ctrl_high[ids]
        u = self.np_random.uniform(0.0, 1.0, size=(n, len(ids)))
        return center + interval * (low - center + (high - low) * u)

    def set_hand_qpos(self, qpos: np.ndarray, hand_ctrl: np.ndarray, add: bool = False) -> None:
        """Write the hand's joints of ``qpos`` ``(n, nq)`` in place for actuator vectors ``hand_ctrl`` ``(n, 11)``:
        :meth:`default_qpos`'s P0 convention (coupled distal joints, ``_virt`` twins), vectorised over rows. With
        ``add``, ``hand_ctrl`` is an offset added to the joints as they are."""
        if getattr(self, "_hand_qpos_map", None) is None:
            zero = self.default_qpos(np.zeros(J.NUM_JOINTS))
            rows = np.stack([self.default_qpos(np.eye(J.NUM_JOINTS)[i]) - zero for i in range(J.NUM_JOINTS)])
            cols = np.flatnonzero(np.any(rows != 0.0, axis=0))
            self._hand_qpos_map = (cols, rows[:, cols])  # the map is linear: qpos[cols] = c @ rows[:, cols]
        cols, rows = self._hand_qpos_map
        joints = np.asarray(hand_ctrl, dtype=np.float64) @ rows
        if add:
            qpos[:, cols] += joints
        else:
            qpos[:, cols] = joints

    def default_qpos(self, hand_ctrl: np.ndarray | None = None) -> np.ndarray:
        """``qpos0`` ``(nq,)`` with the hand at actuator vector ``hand_ctrl`` (11,) in the P0 convention."""
        data = self._data
        data.qpos[:] = self.model.qpos0
        if hand_ctrl is not None:
            hand_model.set_actuator_configuration(self.model, data, hand_ctrl)
        return data.qpos.copy()

    def physics(self) -> Physics:
        """The current physics of the N envs as a :class:`Physics` view (arrays (N, ...))."""
        return Physics(self.qpos, self.qvel, self.ctrl, self.sensordata)

    def object_pose(self, phys: Physics) -> tuple[np.ndarray, np.ndarray]:
        """Object position ``(..., 3)`` and orientation ``(..., 4)`` (wxyz) from a :class:`Physics` view."""
        if "object_pose" not in phys.cache:
            q = phys.qpos[..., self._obj_qadr : self._obj_qadr + 7]
            phys.cache["object_pose"] = (q[..., :3], q[..., 3:7])
        return phys.cache["object_pose"]

    def object_velocity(self, phys: Physics) -> tuple[np.ndarray, np.ndarray]:
        """Object linear and angular velocity ``(..., 3)`` each, world frame."""
        if "object_velocity" not in phys.cache:
            v = phys.qvel[..., self._obj_dadr : self._obj_dadr + 6]
            _, quat = self.object_pose(phys)
            # free-joint angular velocity is in the body frame
            phys.cache["object_velocity"] = (v[..., :3], quat_rotate(quat, v[..., 3:6]))
        return phys.cache["object_velocity"]

    def sensor_slice(self, name: str) -> slice:
        """Columns of sensor ``name`` in ``sensordata``."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, name)
        if sid < 0:
            raise KeyError(f"{self.NAME}: no sensor named {name!r}")
        adr = int(self.model.sensor_adr[sid])
        return slice(adr, adr + int(self.model.sensor_dim[sid]))

    def cost_terms(self, phys: Physics, goal: np.ndarray) -> dict[str, np.ndarray]:
        """The unweighted terms ``n_i(r_i)`` ``(...,)`` of :attr:`COST_TERMS`, keyed by name, from the task's
        :meth:`residuals` (any leading shape)."""
        res = self.residuals(phys, goal)
        return {t.name: t(res[t.name]) for t in self.COST_TERMS}

    def total_cost(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        """``sum_i w_i * term_i`` ``(...,)`` with this instance's :attr:`cost_weights`."""
        total = 0.0
        for name, weight in self.cost_weights.items():
            total = total + weight * terms[name]
        return np.asarray(total)

    def actuator_force(self, phys: Physics) -> np.ndarray:
        """Actuator forces ``(..., nu)`` (MuJoCo's ``actuator_force``) of the position actuators, from ``qpos``,
        ``qvel`` and ``ctrl``: ``gain * ctrl + b0 + b1 * q + b2 * qdot`` with the joint's gear, clamped to the
        force ranges."""
        m = self.model
        gear = m.actuator_gear[:, 0]
        length = gear * phys.qpos[..., self._act_qposadr]
        velocity = gear * phys.qvel[..., self._act_dofadr]
        ctrl = np.clip(phys.ctrl, self.ctrl_low, self.ctrl_high)
        force = m.actuator_gainprm[:, 0] * ctrl + m.actuator_biasprm[:, 0] + m.actuator_biasprm[:, 1] * length
        force = force + m.actuator_biasprm[:, 2] * velocity
        limited = m.actuator_forcelimited.astype(bool)
        if limited.any():
            lo = np.where(limited, m.actuator_forcerange[:, 0], -np.inf)
            hi = np.where(limited, m.actuator_forcerange[:, 1], np.inf)
            force = np.clip(force, lo, hi)
        return force

    def effort_residual(self, phys: Physics) -> np.ndarray:
        """``actuator_force / kp`` ``(..., nu)``: MuJoCo MPC's control residual (``ComputeControlCost`` of its
        manipulation tasks); for a position actuator ``(ctrl - q) - (kv / kp) qdot`` (rad) until the force clamps."""
        return self.actuator_force(phys) / self.model.actuator_gainprm[:, 0]

    @property
    def joint_names(self) -> list[str]:
        """The hand's actuator names, in ``ctrl`` order."""
        return [self.model.actuator(i).name for i in range(J.NUM_JOINTS)]

    @property
    def control_hz(self) -> float:
        """Control steps per second of simulated time (``1 / dt``)."""
        return 1.0 / self.dt

    def check_compatible(self, artefact, where: str | None = None) -> None:
        """Refuse a tokenizer / dataset whose joint names, their order or fps differ from this env's hand and rate.

        Args:
            artefact: a list of joint names; a compatibility record (``vqace.hand.compat.compat_record``, a dict
                with ``joint_names`` and ``fps``); an object with ``config.joint_names`` / ``config.fps`` (a
                tokenizer or its config); or a dataset folder (its ``meta/vqace.json`` is read). See
                :func:`vqace.hand.compat.check_compatible`.
            where: what it is, for the message (default: the record's path, or the object's type).

        Raises:
            CompatibilityError: the names, their order or the fps differ, or ``artefact`` carries no joint names.
            InputError: a dataset folder without a readable compatibility record.
        """
        check_compatible(artefact, joint_names=self.joint_names, fps=self.control_hz, where=where,
                         against=f"the {self.NAME} env's")

    # ------------------------------------------------------------------ TorchRL plumbing
    def _set_seed(self, seed: int | None) -> None:
        self.np_random = np.random.default_rng(seed)

    def _observe(
        self,
        success: np.ndarray,
        terms: dict[str, np.ndarray],
        cost: np.ndarray,
        phys: Physics,
        rewards: dict[str, np.ndarray] | None = None,
    ) -> dict:
        pos, quat = self.object_pose(phys)
        lin, ang = self.object_velocity(phys)
        parts = [self.qpos[:, self._act_qposadr[: J.NUM_JOINTS]], self.qvel[:, self._act_dofadr[: J.NUM_JOINTS]]]
        if self.nu > J.NUM_JOINTS:
            parts += [self.qpos[:, self._act_qposadr[J.NUM_JOINTS :]], self.qvel[:, self._act_dofadr[J.NUM_JOINTS :]]]
        parts += [pos, quat, lin, ang, self.goal]
        if self._n_extra:
            extra = self.extra_observations(phys)
            parts += [extra[key] for key, _ in self._layout[-self._n_extra :]]
        names = [t.name for t in self.COST_TERMS]
        zero = np.zeros((self.num_envs, 1))
        reward_cols = [zero if rewards is None else rewards[name][:, None] for name in self.REWARD_TERMS]
        # one float array -> one tensor, the keys are views of it
        flat = np.concatenate(parts + [cost[:, None]] + [terms[name][:, None] for name in names] + reward_cols, axis=1)
        t = torch.from_numpy(flat).to(device=self.device, dtype=self.dtype)
        out, col = {}, 0
        for key, size in self._layout:
            out[key] = t[:, col : col + size]
            col += size
        out[K.OBSERVATION] = t[:, : self.obs_dim]
        out[K.COST] = t[:, col : col + 1]
        col += 1
        out[K.COST_TERMS] = {name: t[:, col + i : col + i + 1] for i, name in enumerate(names)}
        col += len(names)
        out[K.REWARD_TERMS] = {name: t[:, col + i : col + i + 1] for i, name in enumerate(self.REWARD_TERMS)}
        out[K.SUCCESS] = torch.from_numpy(success[:, None].copy()).to(self.device)
        out[K.SUCCESS_COUNT] = torch.from_numpy(self.success_count[:, None].copy()).to(self.device)
        out[K.EPISODE_SUCCESS] = torch.from_numpy(self.success_count[:, None] > 0).to(self.device)
        if self.emit_state:
            out[K.SIM_STATE] = torch.from_numpy(self.batch.state.copy()).to(self.device)
        return out

    def _evaluate(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, Physics]:
        phys = self.physics()
        terms = self.cost_terms(phys, self.goal)
        cost = self.total_cost(terms)
        phys.cache["cost"] = cost
        success = np.asarray(self.success(phys, self.goal), dtype=bool)
        terminated = np.asarray(self.terminated(phys, self.goal), dtype=bool)
        return terms, cost, success, terminated, phys

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        ids = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy()
            ids = np.flatnonzero(mask)
        self.reset_envs(ids)
        terms, cost, success, _, phys = self._evaluate()
        out = self._observe(success, terms, cost, phys)
        zero = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        out.update({K.DONE: zero, K.TERMINATED: zero.clone(), K.TRUNCATED: zero.clone()})
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def reset_envs(self, ids: np.ndarray | None = None) -> None:
        """Reset envs ``ids`` (``None``: all) to a draw from the task's reset distribution."""
        ids = np.arange(self.num_envs) if ids is None else np.asarray(ids, dtype=np.int64)
        if len(ids) == 0:
            return
        sample = self.sample_reset(len(ids))
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self.qpos[ids] = sample.qpos
        self.qvel[ids] = sample.qvel
        self.ctrl[ids] = sample.ctrl
        self.goal[ids] = sample.goal
        self.step_count[ids] = 0
        self.success_count[ids] = 0
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(K.ACTION).detach().to("cpu", torch.float64).numpy()
        if not np.isfinite(action).all():
            bad = np.flatnonzero(~np.isfinite(action).all(axis=-1))
            raise InputError(f"action: non-finite values in envs {bad.tolist()} (MuJoCo would zero them silently)")
        # a partial step (TorchRL's "_step" mask, e.g. MultiAction after a done inside a chunk) steps only those envs
        partial = tensordict.get("_step", None)
        ids = None if partial is None else np.flatnonzero(partial.reshape(self.num_envs).cpu().numpy())
        stepped = np.ones(self.num_envs, dtype=bool) if ids is None else np.isin(np.arange(self.num_envs), ids)
        before = self.batch.warning[:, :, 0].copy()
        if ids is None:
            self.ctrl[:] = action
        else:
            self.ctrl[ids] = action[ids]
        self.batch.step(ids, nstep=self.frame_skip, stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.step_count += stepped
        if self.moving_goal:
            self.goal[stepped] = self.advance_goal(self.goal[stepped], 1)
            self.on_goal_change(np.flatnonzero(stepped))
        terms, cost, success, terminated, phys = self._evaluate()
        success &= stepped
        unstable = np.zeros(self.num_envs, dtype=bool)
        for w in UNSTABLE_WARNINGS:
            unstable |= self.batch.warning[:, w, 0] > before[:, w]
        if unstable.any():
            log.warning("%s: MuJoCo instability in envs %s; terminating them", self.NAME, np.flatnonzero(unstable))
            terminated = terminated | unstable
        self.success_count += success
        scored = self.reward_terms(phys, self.goal, self.normalized_action(self.ctrl), success, terminated)
        rewards, reward = {}, 0.0
        for name in self.REWARD_TERMS:
            rewards[name] = np.where(stepped, np.broadcast_to(scored[name], (self.num_envs,)), 0.0)
            reward = reward + rewards[name]
        terminated = terminated | (np.asarray(self.ends_episode(success), dtype=bool) & stepped)
        if success.any():
            self.on_success(np.flatnonzero(success))
            phys = self.physics()  # on_success may have moved the object or changed the goal
        out = self._observe(success, terms, cost, phys, rewards)
        term = torch.from_numpy(terminated[:, None].copy()).to(self.device)
        trunc = torch.from_numpy((self.step_count >= self.max_episode_steps)[:, None]).to(self.device)
        out[K.REWARD] = torch.from_numpy(reward[:, None]).to(device=self.device, dtype=self.dtype)
        out.update({K.TERMINATED: term, K.TRUNCATED: trunc, K.DONE: term | trunc})
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ planner interface
    def get_state(self, env_ids: np.ndarray | None = None) -> TensorDict:
        """Snapshot of the full state of envs ``env_ids`` (``None``: all).

        Returns:
            A TensorDict with ``physics`` ``(n, nstate)`` float64, the mjSTATE_INTEGRATION rows (time, qpos, qvel,
            act, warmstart, ctrl, applied forces, mocap, ...: everything the next step depends on), ``goal``
            ``(n, GOAL_DIM)``, ``step_count`` and ``success_count`` ``(n,)``.
        """
        ids = slice(None) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        state = {
            "physics": torch.from_numpy(self.batch.state[ids].copy()),
            K.GOAL: torch.from_numpy(self.goal[ids].copy()),
            "step_count": torch.from_numpy(self.step_count[ids].copy()),
            K.SUCCESS_COUNT: torch.from_numpy(self.success_count[ids].copy()),
        }
        n = state["physics"].shape[0]
        return TensorDict(state, batch_size=[n])

    def hand_q_from_state(self, state: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """The hand's 11 joint positions (actuator space, joint-table order: ``hand_qpos``, the dataset's
        ``observation.state``, the tokenizer's condition q_t) from full simulator states.

        Args:
            state: ``(..., nstate)`` rows in :meth:`get_state` ``physics`` layout (e.g. ``td["sim_state"]`` of an
                env built with ``emit_state=True``, or :attr:`Evaluation.final_state`).

        Returns:
            ``(..., 11)``, a tensor for a tensor input (same dtype / device), else a numpy array.
        """
        if state.shape[-1] != self.nstate:
            raise InputError(f"state: expected (..., {self.nstate}) {self.NAME} states, got {tuple(state.shape)}")
        cols = self.qpos_columns[self._act_qposadr[: J.NUM_JOINTS]]
        if isinstance(state, torch.Tensor):
            return state[..., torch.as_tensor(cols, device=state.device)]
        return np.asarray(state)[..., cols]

    def set_state(self, state: TensorDictBase, env_ids: np.ndarray | None = None) -> None:
        """Restore envs ``env_ids`` (``None``: all) from :meth:`get_state` output; the next step continues exactly."""
        ids = np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        phys = np.asarray(state["physics"], dtype=np.float64).reshape(len(ids), self.nstate)
        self.batch.state[ids] = phys
        if K.GOAL in state.keys():
            self.goal[ids] = np.asarray(state[K.GOAL]).reshape(len(ids), self.GOAL_DIM)
        if "step_count" in state.keys():
            self.step_count[ids] = np.asarray(state["step_count"]).reshape(len(ids))
        if K.SUCCESS_COUNT in state.keys():
            self.success_count[ids] = np.asarray(state[K.SUCCESS_COUNT]).reshape(len(ids))
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    def current_observation(self) -> TensorDict:
        """The observation of the current state (e.g. after :meth:`set_state`), without stepping."""
        terms, cost, success, _, phys = self._evaluate()
        return TensorDict(self._observe(success, terms, cost, phys), batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ rendering
    def render(self, env_id: int = 0, width: int = 320, height: int = 240, camera: str | int = "main") -> np.ndarray:
        """An RGB frame ``(height, width, 3)`` uint8 of env ``env_id`` (offscreen; OSMesa on CPU machines)."""
        from vqace.envs.render import render_frame

        return render_frame(self, env_id=env_id, width=width, height=height, camera=camera)

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._renderer is not None:
            from vqace.envs.render import close_renderer

            close_renderer(self._renderer)
            self._renderer = None
        super().close(raise_if_closed=raise_if_closed)
