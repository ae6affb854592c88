"""Scripted plans for the arm tasks (used by the tests and the docs, not by any planner): waypoints from top-down IK
(:func:`vqace.envs.fr3.solve_ik` on :data:`vqace.envs.arm.GRASP_SITE`), executed by joint-space interpolation."""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from vqace.envs.arm import GRASP_PITCH, ArmHandEnv, arm_table_clearance, grasp_ik, top_down_rotation

log = logging.getLogger(__name__)


#: Tilts of the fingers below the horizontal (rad) the plans try, in order: the first whose waypoints all reach
#: their poses wins. A level palm clears the objects best; a tilted one reaches further (joint 6).
PLAN_PITCHES = (0.0, 0.15, GRASP_PITCH)


def _plan_ik(env: ArmHandEnv, env_id: int, yaw: float, pitch: float):
    """An IK function for one plan: each solve starts from the previous solution (the env's configuration first),
    so the plan's waypoints stay on one branch (:func:`vqace.envs.arm.grasp_ik`). It returns (q, reached)."""
    model = env.model
    data = mujoco.MjData(model)
    data.qpos[:] = env.qpos[env_id]
    rot = top_down_rotation(yaw, pitch)
    last = [env.qpos[env_id, env.arm_qadr].copy()]

    def ik(pos: np.ndarray) -> tuple[np.ndarray, bool]:
        q, err = grasp_ik(model, data, np.asarray(pos, dtype=np.float64), rot, near=last[0])
        last[0] = q
        return q, err < 5e-3 and arm_table_clearance(model, data) > 0.0

    return ik


def _solve_waypoints(env: ArmHandEnv, env_id: int, yaw: float, points: list[np.ndarray], pitch: float | None):
    """(pitch, [q (7,)]) for the grasp-site ``points``: with ``pitch`` None the first of :data:`PLAN_PITCHES`
    that reaches them all (else the last, with a warning)."""
    for p in (PLAN_PITCHES if pitch is None else (pitch,)):
        ik = _plan_ik(env, env_id, yaw, p)
        sols = [ik(pt) for pt in points]
        if all(ok for _, ok in sols):
            return p, [q for q, _ in sols]
    log.warning("scripted plan: IK does not reach every waypoint (yaw %.2f, pitch %.2f)", yaw, p)
    return p, [q for q, _ in sols]


def choose_pitch(env: ArmHandEnv, env_id: int, target: np.ndarray, yaw: float, approach_height: float = 0.12,
                 lift_height: float = 0.15) -> float:
    """The finger tilt :func:`scripted_pick_plan` uses for these arguments (pass it on to the place plan)."""
    up = np.array([0.0, 0.0, 1.0])
    target = np.asarray(target, dtype=np.float64)
    pts = [target + approach_height * up, target, target + lift_height * up]
    return _solve_waypoints(env, env_id, yaw, pts, None)[0]


def scripted_pick_plan(
    env: ArmHandEnv,
    env_id: int,
    target: np.ndarray,
    yaw: float,
    grasp_ctrl: np.ndarray,
    *,
    approach_height: float = 0.12,
    lift_height: float = 0.15,
    pitch: float | None = None,
) -> list[tuple[np.ndarray, int]]:
    """Waypoints of a scripted reach-grasp-lift for env ``env_id``, from IK (:func:`vqace.envs.arm.grasp_ik`).

    The grasp site goes above ``target`` (pre-grasp), down to it, the hand closes to ``grasp_ctrl``, then the
    grasp site rises by ``lift_height``; the palm faces down, the fingers along ``yaw`` tilted down by ``pitch``.

    Args:
        env: an arm task.
        env_id: which env's current configuration seeds the IK.
        target: (3,) world position of the grasp site at the grasp.
        yaw: direction (rad, about world z) of the fingers during the grasp.
        grasp_ctrl: (11,) hand targets of the closed grasp.
        approach_height: pre-grasp height above ``target`` (m).
        lift_height: lift above the grasp (m).
        pitch: finger tilt (rad); None: the first of :data:`PLAN_PITCHES` that reaches every waypoint.

    Returns:
        A list of (action (nu,), number of env steps to reach it); the targets are interpolated linearly from the
        previous waypoint by :func:`run_plan`.
    """
    target = np.asarray(target, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0])
    open_hand, grasp_ctrl = env.open_hand, np.asarray(grasp_ctrl, dtype=np.float64)
    _, (q_pre, q_at, q_lift) = _solve_waypoints(
        env, env_id, yaw, [target + approach_height * up, target, target + lift_height * up], pitch
    )
    return [
        (np.concatenate([open_hand, q_pre]), 50),
        (np.concatenate([open_hand, q_at]), 40),
        (np.concatenate([open_hand, q_at]), 10),
        (np.concatenate([grasp_ctrl, q_at]), 25),
        (np.concatenate([grasp_ctrl, q_at]), 15),
        (np.concatenate([grasp_ctrl, q_lift]), 50),
        (np.concatenate([grasp_ctrl, q_lift]), 20),
    ]


def scripted_place_plan(
    env: ArmHandEnv,
    env_id: int,
    target: np.ndarray,
    yaw: float,
    grasp_ctrl: np.ndarray,
    *,
    approach_height: float = 0.08,
    pitch: float | None = None,
) -> list[tuple[np.ndarray, int]]:
    """Waypoints that carry a held object (hand at ``grasp_ctrl``) over ``target``, lower it there, let go and
    withdraw upwards. ``target`` (3,) is the grasp-site position at release; ``pitch`` should be the pick's
    (:func:`choose_pitch`); see :func:`scripted_pick_plan`."""
    target = np.asarray(target, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0])
    open_hand, grasp_ctrl = env.open_hand, np.asarray(grasp_ctrl, dtype=np.float64)
    _, (q_above, q_at) = _solve_waypoints(env, env_id, yaw, [target + approach_height * up, target], pitch)
    return [
        (np.concatenate([grasp_ctrl, q_above]), 50),
        (np.concatenate([grasp_ctrl, q_at]), 40),
        (np.concatenate([grasp_ctrl, q_at]), 20),
        (np.concatenate([open_hand, q_at]), 20),
        (np.concatenate([open_hand, q_above]), 30),
        (np.concatenate([open_hand, q_above]), 10),
    ]


def run_plan(env: ArmHandEnv, plan: list[tuple[np.ndarray, int]], callback=None) -> list:
    """Execute a waypoint plan on every env of ``env`` (same actions), interpolating the targets linearly.

    Args:
        env: an arm task (its current state is the start).
        plan: output of :func:`scripted_pick_plan`.
        callback: called with each step's output TensorDict; its return values are collected.

    Returns:
        The callback's return values, one per step.
    """
    import torch
    from tensordict import TensorDict

    from vqace import keys as K

    out = []
    prev = np.concatenate([env.ctrl[0, : env.nu]])
    for action, steps in plan:
        for k in range(1, steps + 1):
            a = prev + (action - prev) * (k / steps)
            td = TensorDict(
                {K.ACTION: torch.as_tensor(np.repeat(a[None], env.num_envs, 0), dtype=env.dtype)},
                batch_size=env.batch_size,
            )
            res = env.step(td)["next"]
            if callback is not None:
                out.append(callback(res))
        prev = action
    return out
