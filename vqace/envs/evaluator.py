"""Batched open-loop evaluation of control sequences: the building block of sampling MPC.

Given a start state (one env's :meth:`~vqace.envs.base.HandEnv.get_state` row) and ``K`` control sequences
``(K, H, nu)`` with ``H`` counted in control steps, :class:`OpenLoopEvaluator` rolls all of them out in C threads
(``mujoco.rollout``), each control held for ``frame_skip`` physics steps as the env does, and returns the task's
per-step costs ``(K, H)`` sampled at the end of each control step (against the goal of that step: a moving goal,
such as ball rolling's reference orientation, is advanced with the task's own
:meth:`~vqace.envs.base.HandEnv.advance_goal`, or given per step), the cost terms, success / termination flags and
the final states. Costs are computed vectorised in numpy from the rollout's state and sensor arrays, with the same
task hooks the env uses, so an env stepped with the same controls reports the same costs.

Sampling detail: ``mujoco.rollout`` records the state after each physics step, but the sensor values it records
in step ``j`` were computed at the state *before* that step. The evaluator therefore runs one extra physics step
(holding the last control) when the model has sensors, and reads sensors one row later than states.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np

from vqace.envs.base import HandEnv, Physics
from vqace.errors import InputError


@dataclass
class Evaluation:
    """What :meth:`OpenLoopEvaluator.evaluate` returns.

    Attributes:
        costs: ``(K, H)`` weighted cost at the end of each control step.
        terms: cost term name -> ``(K, H)`` unweighted term.
        success: ``(K, H)`` bool.
        terminated: ``(K, H)`` bool.
        final_state: ``(K, nstate)``, rows in :meth:`HandEnv.get_state` ``physics`` layout (mjSTATE_INTEGRATION);
            ctrl holds the last control; the solver warm start is not recorded by ``mujoco.rollout`` and is zero.
        qpos: ``(K, H, nq)`` and ``qvel``: ``(K, H, nv)`` at the end of each control step.
    """

    costs: np.ndarray
    terms: dict[str, np.ndarray]
    success: np.ndarray
    terminated: np.ndarray
    final_state: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray


class OpenLoopEvaluator:
    """Roll out K control sequences from one state of ``env``'s task, on a persistent C thread pool.

    Args:
        env: the env whose model, frame skip and cost hooks are used (its own simulations are not touched).
        nthread: rollout threads (``None``: ``os.cpu_count()``; a planner usually drives an env with N = 1, whose
            own stepping needs one thread, but scores its K candidates on every core).
    """

    def __init__(self, env: HandEnv, nthread: int | None = None) -> None:
        import os

        self.env = env
        self.model = env.model
        self.frame_skip = env.frame_skip
        self.nthread = (os.cpu_count() or 1) if nthread is None else int(nthread)
        self._pool = mujoco.rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        self._datas = [mujoco.MjData(self.model) for _ in range(max(1, self.nthread))]
        m = self.model
        self.nfull = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS.value)
        self._extra = 1 if m.nsensordata else 0
        self._buffers: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def close(self) -> None:
        """Stop the thread pool."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self) -> "OpenLoopEvaluator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _buffers_for(self, k: int, h: int):
        key = (k, h)
        if key not in self._buffers:
            nstep = h * self.frame_skip + self._extra
            self._buffers = {
                key: (
                    np.empty((k, nstep, self.model.nu)),
                    np.empty((k, nstep, self.nfull)),
                    np.empty((k, nstep, self.model.nsensordata)),
                )
            }
        return self._buffers[key]

    def evaluate(
        self, state, controls: np.ndarray, goal: np.ndarray | None = None, *, goals: np.ndarray | None = None
    ) -> Evaluation:
        """Roll out ``controls`` from ``state`` and score every control step.

        Args:
            state: ``(nstate,)`` or ``(K, nstate)`` start state(s) in :meth:`HandEnv.get_state` ``physics`` layout,
                or a one-env :meth:`HandEnv.get_state` TensorDict (its goal is used when ``goal`` is None).
            controls: ``(K, H, nu)`` absolute actuator targets, one per control step (clipped to the ctrlranges
                by MuJoCo, as in the env).
            goal: ``(GOAL_DIM,)`` or ``(K, GOAL_DIM)``, the goal of the start state (the env's ``goal``); step ``t``
                is scored against it advanced by ``t`` control steps, as the env does (a fixed goal for every task
                but ball rolling). May be omitted when ``state`` is a TensorDict or ``goals`` is given.
            goals: ``(H, GOAL_DIM)`` or ``(K, H, GOAL_DIM)``: explicit per-step goals instead (step ``t`` of the
                horizon is scored against ``goals[..., t, :]``).

        Returns:
            An :class:`Evaluation`.

        Raises:
            InputError: an argument has the wrong shape.
        """
        env, fs = self.env, self.frame_skip
        if hasattr(state, "keys"):  # a get_state() TensorDict
            if state.batch_size and state.batch_size[0] != 1:
                raise InputError(f"state: expected the state of one env, got {state.batch_size[0]}")
            if goal is None and goals is None:
                goal = state["goal"].numpy().reshape(-1)
            state = state["physics"].numpy().reshape(-1)
        if goal is None and goals is None:
            raise InputError("goal: required when state is an array (or give per-step goals)")
        controls = np.asarray(controls, dtype=np.float64)
        if controls.ndim != 3 or controls.shape[2] != self.model.nu or controls.shape[1] < 1:
            raise InputError(f"controls: expected (K, H, {self.model.nu}), got {controls.shape}")
        k, h, _ = controls.shape
        state = np.asarray(state, dtype=np.float64)
        if state.ndim == 1:
            state = state[None]
        if state.shape[-1] != env.nstate or state.shape[0] not in (1, k):
            raise InputError(f"state: expected ({env.nstate},) or ({k}, {env.nstate}), got {state.shape}")
        g = env.GOAL_DIM
        if goals is not None:
            goals = np.asarray(goals, dtype=np.float64)
            if goals.shape not in ((h, g), (k, h, g)):
                raise InputError(f"goals: expected ({h}, {g}) or ({k}, {h}, {g}), got {goals.shape}")
            goal_kh = np.broadcast_to(goals, (k, h, g))
        else:
            goal = np.asarray(goal, dtype=np.float64)
            if goal.shape[-1] != g or goal.ndim not in (1, 2) or (goal.ndim == 2 and goal.shape[0] != k):
                raise InputError(f"goal: expected ({g},) or ({k}, {g}), got {goal.shape}")
            goal_kh = np.broadcast_to(env.goal_sequence(goal, h) if env.moving_goal else goal[..., None, :], (k, h, g))
        ctrl_buf, state_buf, sensor_buf = self._buffers_for(k, h)
        ctrl_buf[:, : h * fs] = np.repeat(controls, fs, axis=1)
        if self._extra:
            ctrl_buf[:, h * fs :] = controls[:, -1:]
        initial = np.ascontiguousarray(np.broadcast_to(state[:, env.full_state_columns], (k, self.nfull)))
        warmstart = np.ascontiguousarray(np.broadcast_to(state[:, env.warmstart_columns], (k, self.model.nv)))
        self._pool.rollout(
            [self.model] * k, self._datas, initial, ctrl_buf, skip_checks=True, nstep=h * fs + self._extra,
            initial_warmstart=warmstart, state=state_buf, sensordata=sensor_buf,
        )
        rows = state_buf[:, fs - 1 : h * fs : fs]  # (K, H, nfull) end of each control step
        nq, nv = self.model.nq, self.model.nv
        qpos = rows[..., 1 : 1 + nq]  # the full-physics layout starts with time
        qvel = rows[..., 1 + nq : 1 + nq + nv]
        sensors = sensor_buf[:, fs : h * fs + 1 : fs] if self._extra else sensor_buf[:, :h]
        phys = Physics(qpos, qvel, controls, sensors)
        terms = env.cost_terms(phys, goal_kh)
        costs = env.total_cost(terms)
        success = np.asarray(env.success(phys, goal_kh), dtype=bool)
        terminated = np.asarray(env.terminated(phys, goal_kh), dtype=bool)
        final = np.zeros((k, env.nstate))
        final[:] = state  # user inputs (applied forces, mocap, ...) as at the start
        # (a moving goal's marker, a mocap body, stays where it was: it is visual only)
        final[:, env.full_state_columns] = rows[:, -1]
        final[:, env.ctrl_columns] = controls[:, -1]
        final[:, env.warmstart_columns] = 0.0
        return Evaluation(costs, terms, success, terminated, final, qpos.copy(), qvel.copy())

    def evaluate_env(self, env_id: int, controls: np.ndarray) -> Evaluation:
        """:meth:`evaluate` from the current state and goal of env ``env_id``."""
        return self.evaluate(self.env.get_state([env_id]), controls)
