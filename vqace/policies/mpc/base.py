"""What every sampling planner shares: the planning model, the per-env plan bookkeeping, the TorchRL interface.

A planner is a :class:`tensordict.nn.TensorDictModuleBase` that reads an env's tensordict and writes ``action``, as
TorchRL's planners (``torchrl.modules.planners``) do, so ``env.rollout(policy=planner)`` and
``torchrl.collectors.Collector(env, planner, ...)`` run MPC unchanged. It holds no reference to the env it drives
(that breaks under multi-process collectors): it builds its own planning model of the task from its config, and
reads everything it plans from through the tensordict:

- ``sim_state`` (``vqace.keys.SIM_STATE``, ``(N, nstate)``): the full simulator state; the env must be built with
  ``make_env(..., emit_state=True)``. Its first column is the simulation time, which the plan follows.
- ``goal`` ``(N, G)``.
- ``is_init`` ``(N, 1)`` (optional, TorchRL's :class:`~torchrl.envs.transforms.InitTracker`): True on the first
  step of an episode.

Plans are kept per env (row of the batch) and start over when that env resets. Reset detection: ``is_init``
when the tensordict carries it; otherwise the simulation time of a row that did not advance since the previous
call (a reset sets it back to 0). A batch of a new size starts every plan over.

Protocols: by default one planning iteration per control step (the paper's fixed rate). With
``compute_penalty=R`` an iteration that took ``t_plan`` seconds is followed by
``max(1, round(R * t_plan / control period))`` env steps that execute its plan before the next iteration.

Outputs, besides ``action`` ``(N, nu)``: ``("mpc", "cost")`` (the chosen plan's mean per-step cost over the
horizon, as predicted by the planning model), ``("mpc", "planning_ms")`` (the wall time of the iteration that
made the plan), ``("mpc", "replanned")`` (whether this step ran one); the latent planners add the chosen tokens.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from vqace import keys as K
from vqace.envs import make_env
from vqace.envs.evaluator import Evaluation, OpenLoopEvaluator
from vqace.errors import InputError
from vqace.policies.mpc.config import PlannerConfig

log = logging.getLogger(__name__)

#: TorchRL's InitTracker key.
IS_INIT = "is_init"


def build_planning_env(config: PlannerConfig):
    """The planner's own model of ``config.task``: one env, its own timestep, no reference to the driven env."""
    kwargs = dict(config.env_kwargs)
    if config.planning_timestep is not None:
        kwargs["timestep"] = config.planning_timestep
    try:
        return make_env(config.task, num_envs=1, seed=0, control_hz=config.control_hz, **kwargs)
    except TypeError as exc:
        raise InputError(f"{type(config).__name__}: the planning model does not take these options: {exc}") from None


class SamplingPlanner(TensorDictModuleBase):
    """Base class of the sampling planners; subclasses implement :meth:`_start`, :meth:`_iterate`, :meth:`_control`.

    Args:
        config: the planner's configuration.
    """

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__()
        self.config = config
        self._planning: dict | None = None  # the planning model and its evaluator, built in each process
        self.nu = self.env.nu
        self.horizon_steps = config.horizon_steps  # H
        self.dt = 1.0 / config.control_hz
        if abs(self.env.dt - self.dt) > 1e-9:
            raise InputError(f"{type(config).__name__}.planning_timestep: {self.env.model.opt.timestep} s does not "
                             f"divide the {self.dt} s control period")
        self.ctrl_low = self.env.ctrl_low.copy()
        self.ctrl_high = self.env.ctrl_high.copy()
        self.ctrl_half_range = 0.5 * (self.ctrl_high - self.ctrl_low)
        self.rng = np.random.default_rng(config.seed)
        self.in_keys = [K.SIM_STATE, K.GOAL]
        self.out_keys = [K.ACTION, K.MPC_COST, K.MPC_PLANNING_MS, K.MPC_REPLANNED]
        self.num_envs = 0
        self.iterations = 0  # planning iterations run (all envs of one call count once)
        self.evaluations = 0  # candidate rollouts run
        self.episode_starts = 0  # plans started over (first call and every detected reset)

    # ------------------------------------------------------------------ the planning model
    def _planning_model(self) -> dict:
        if self._planning is None:
            env = build_planning_env(self.config)
            self._planning = {"env": env, "evaluator": OpenLoopEvaluator(env, nthread=self.config.nthread)}
        return self._planning

    @property
    def env(self):
        """The planner's own model of the task (one env; never the env it drives)."""
        return self._planning_model()["env"]

    @property
    def evaluator(self) -> OpenLoopEvaluator:
        """The batched open-loop evaluator on :attr:`env`."""
        return self._planning_model()["evaluator"]

    def __getstate__(self) -> dict:
        # MuJoCo's batch and thread pool do not pickle: a copy sent to another process (a multi-process collector's
        # worker) builds its own planning model from the config on first use
        state = self.__dict__.copy()
        state["_planning"] = None
        return state

    # ------------------------------------------------------------------ subclass hooks
    def _allocate(self, n: int) -> None:
        """Make room for the plans of ``n`` envs."""

    def _start(self, ids: np.ndarray, state: np.ndarray, goal: np.ndarray) -> None:
        """Start the plans of envs ``ids`` over from their states ``(n, nstate)`` (after a reset)."""
        raise NotImplementedError

    def _iterate(self, ids: np.ndarray, state: np.ndarray, goal: np.ndarray, elapsed: np.ndarray) -> np.ndarray:
        """One planning iteration for envs ``ids``: shift their plans ``elapsed`` ``(n,)`` control steps to now,
        sample, evaluate and keep the best. Returns the chosen plans' mean per-step costs ``(n,)``."""
        raise NotImplementedError

    def _control(self, ids: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """The plans' controls ``(n, nu)`` at ``offset`` ``(n,)`` control steps after their start."""
        raise NotImplementedError

    def _extra_outputs(self, td: TensorDictBase) -> None:
        """Write subclass outputs (the chosen tokens) into ``td``."""

    # ------------------------------------------------------------------ shared helpers
    def clip(self, controls: np.ndarray) -> np.ndarray:
        """Clamp controls ``(..., nu)`` to the ctrl ranges."""
        return np.clip(controls, self.ctrl_low, self.ctrl_high)

    def evaluate(self, state: np.ndarray, controls: np.ndarray, goal: np.ndarray) -> Evaluation:
        """Roll out the candidates of several envs in one batch.

        Args:
            state: ``(n, nstate)`` start states.
            controls: ``(n, K, H, nu)`` candidate controls.
            goal: ``(n, G)``.

        Returns:
            The :class:`Evaluation` of the ``n * K`` rollouts (env-major rows).
        """
        n, k = controls.shape[:2]
        states = np.repeat(state, k, axis=0)
        goals = np.repeat(goal, k, axis=0)
        self.evaluations += n * k
        ev = self.evaluator.evaluate(states, controls.reshape(n * k, *controls.shape[2:]), goals)
        self.last_controls, self.last_evaluation = controls, ev  # the latest iteration, for tests and plots
        return ev

    # ------------------------------------------------------------------ TorchRL interface
    def reset_plans(self) -> None:
        """Forget every plan (the next call starts them all over)."""
        self.num_envs = 0

    def _resize(self, n: int) -> None:
        self.num_envs = n
        self.last_time = np.full(n, -np.inf)
        self.plan_time = np.zeros(n)
        self.hold_left = np.zeros(n, dtype=np.int64)
        self.best_cost = np.zeros(n)
        self.planning_ms = np.zeros(n)
        self._allocate(n)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Plan for every env of ``tensordict`` (batch ``[N]``) and write ``action`` ``(N, nu)`` and the outputs."""
        if K.SIM_STATE not in tensordict.keys():
            raise InputError(f"{type(self).__name__}: the tensordict has no {K.SIM_STATE!r}: build the env with "
                             "make_env(..., emit_state=True)")
        sim = tensordict.get(K.SIM_STATE)
        state = sim.detach().to("cpu", torch.float64).numpy().reshape(-1, sim.shape[-1])
        if state.shape[1] != self.env.nstate:
            raise InputError(f"{K.SIM_STATE}: expected (N, {self.env.nstate}) {self.config.task} states, got "
                             f"{tuple(sim.shape)}: is the env the planner's task?")
        goal = tensordict.get(K.GOAL).detach().to("cpu", torch.float64).numpy().reshape(state.shape[0], -1)
        n = state.shape[0]
        now = state[:, 0]
        if n != self.num_envs:
            self._resize(n)
        if IS_INIT in tensordict.keys():
            reset = tensordict.get(IS_INIT).reshape(n).cpu().numpy().astype(bool)
        else:
            reset = now <= self.last_time + 1e-9
        reset |= ~np.isfinite(self.last_time)
        self.last_time = now.copy()
        if reset.any():
            ids = np.flatnonzero(reset)
            self._start(ids, state[ids], goal[ids])
            self.episode_starts += len(ids)
            self.plan_time[ids] = now[ids]
            self.hold_left[ids] = 0
        due = self.hold_left <= 0
        if due.any():
            ids = np.flatnonzero(due)
            elapsed = np.rint((now[ids] - self.plan_time[ids]) / self.dt).astype(np.int64)
            start = time.perf_counter()
            cost = self._iterate(ids, state[ids], goal[ids], elapsed)
            ms = (time.perf_counter() - start) * 1e3
            self.iterations += 1
            self.best_cost[ids] = cost
            self.planning_ms[ids] = ms
            self.plan_time[ids] = now[ids]
            r = self.config.compute_penalty
            self.hold_left[ids] = 1 if r is None else max(1, int(round(r * ms * 1e-3 / self.dt)))
        offset = np.rint((now - self.plan_time) / self.dt).astype(np.int64)
        action = self.clip(self._control(np.arange(n), offset))
        self.hold_left -= 1
        ref = tensordict.get(K.GOAL)
        dev, dtype = ref.device, ref.dtype
        tensordict.set(K.ACTION, torch.as_tensor(action, dtype=dtype).to(dev))
        tensordict.set(K.MPC_COST, torch.as_tensor(self.best_cost[:, None], dtype=dtype).to(dev))
        tensordict.set(K.MPC_PLANNING_MS, torch.as_tensor(self.planning_ms[:, None], dtype=dtype).to(dev))
        tensordict.set(K.MPC_REPLANNED, torch.as_tensor(due[:, None]).to(dev))
        self._extra_outputs(tensordict)
        return tensordict

    def close(self) -> None:
        """Stop the rollout threads and close the planning model (a later call builds them again)."""
        if self._planning is not None:
            self._planning["evaluator"].close()
            self._planning["env"].close(raise_if_closed=False)
            self._planning = None
