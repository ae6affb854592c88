"""Object picking (paper section 4.2): the hand on an FR3 arm carries a dumbbell from the table to a target pose.

A dumbbell (a handle between two balls; primitive geoms) lies on the table at a random position and heading. The
goal is a random target position above the table and a random heading of the dumbbell's axis. When the object is
within :attr:`ObjectPicking.POSITION_TOLERANCE` of the target position and its axis within
:attr:`ObjectPicking.AXIS_TOLERANCE` of the target axis, the trial succeeds; then the object and the target are both
re-randomised and the episode continues, as in the paper (``success_count`` counts the trials won).

Action: the hand's 11 targets (joint-table order), then the 7 FR3 joint targets (rad).
Goal (7): target position (3, world, m), target orientation (4, wxyz; a rotation about world z).
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from vqace.envs import arm, scripted
from vqace.envs.base import Physics, ResetSample, quat_rotate, yaw_quat
from vqace.envs.costs import CostTerm
from vqace.envs.registry import registered_name

#: Dumbbell geometry (m) and masses (kg): the handle along the body x axis, one ball at each end.
HANDLE_RADIUS = 0.0125
HANDLE_HALF_LENGTH = 0.05
BELL_RADIUS = 0.03
HANDLE_MASS = 0.04
BELL_MASS = 0.03
#: Where dumbbells are placed on the table (world x, y ranges, m).
SPAWN_X = (0.30, 0.50)
SPAWN_Y = (-0.15, 0.15)
#: Where targets are drawn: x, y ranges and height above the table top (m).
TARGET_X = (0.30, 0.50)
TARGET_Y = (-0.18, 0.18)
TARGET_HEIGHT = (0.10, 0.25)

#: The closed power grasp around the handle (actuator space): fingers flexed, thumb opposed and flexed.
GRASP_CTRL = np.array([1.6, 0.2, 0.96, 0.83, 0.96, 0.83, 0.96, 0.83, 0.96, 0.83, 0.96])


#: The two points of the dumbbell that the ``bring`` term compares with the target's: the bell centres (body x, m).
BRING_POINTS = HANDLE_HALF_LENGTH + 0.5 * BELL_RADIUS


class ObjectPicking(arm.ArmHandEnv):
    """Carry the dumbbell to the target pose; every success re-randomises the dumbbell and the target.

    Cost (MuJoCo MPC's form ``sum_i w_i n_i(r_i)``, after MJPC's ``Panda Robotiq Bring`` task; docs/envs.md
    derives it):

    =========== ========================================================== =================== ======
    term        residual r                                                 norm                weight
    =========== ========================================================== =================== ======
    ``reach``   ``p_grasp - p_object`` (3, m)                              l2, p = 0.005       1
    ``bring``   distances of the two bell centres to the target's (2, m)   smooth_abs, p = 0.01 0.8
    ``careful`` ``log10(1 + k d)`` of the grasp-site and fingertip depths ``d`` smooth_abs, p = 0.01 0.2
                into the table (6; ``k`` = 1000 N/m, a nominal stiffness)
    =========== ========================================================== =================== ======

    The bell centres are matched to the target's either way round (the dumbbell is symmetric end for end), and
    a spin about the handle does not count.

    Success: position error < 50 mm and axis angle < 0.35 rad. Terminated: the dumbbell fell off the table.

    Args:
        **kwargs: see :class:`~vqace.envs.base.HandEnv`.
    """

    NAME: ClassVar[str] = registered_name(__name__)
    OBJECT_BODY: ClassVar[str] = "dumbbell"
    GOAL_DIM: ClassVar[int] = 7
    COST_TERMS: ClassVar[tuple[CostTerm, ...]] = (
        CostTerm("reach", "l2", 1.0, (0.005,), 3, "MJPC Bring 'Reach' (pinch point - object)"),
        CostTerm("bring", "smooth_abs", 0.8, (0.01,), 2, "MJPC Bring 'Bring' (8 box corners, w 0.2; 2 points, w 0.8)"),
        CostTerm("careful", "smooth_abs", 0.2, (0.01,), 6, "MJPC Bring 'Careful' (log10(1 + robot contact force))"),
    )
    SUCCESS_BONUS: ClassVar[float] = 10.0
    POSITION_TOLERANCE: ClassVar[float] = 0.05
    AXIS_TOLERANCE: ClassVar[float] = 0.35
    #: A re-randomised dumbbell lands at least this far (m, horizontally) from the grasp site.
    RESPAWN_CLEARANCE: ClassVar[float] = 0.12

    def build_objects(self, spec: mujoco.MjSpec) -> None:
        body = spec.worldbody.add_body(name="dumbbell", pos=[0.5, 0.0, arm.TABLE_TOP_Z + BELL_RADIUS])
        body.add_freejoint(name="dumbbell")
        body.add_geom(
            name="dumbbell_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[HANDLE_RADIUS, HANDLE_HALF_LENGTH, 0],
            quat=[0.7071068, 0.0, 0.7071068, 0.0], mass=HANDLE_MASS, rgba=[0.2, 0.35, 0.8, 1.0],
            friction=[1.2, 0.01, 0.0002], condim=4,
        )
        for i, side in enumerate((-1.0, 1.0)):
            body.add_geom(
                name=f"dumbbell_bell{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[BELL_RADIUS, 0, 0],
                pos=[side * (HANDLE_HALF_LENGTH + 0.5 * BELL_RADIUS), 0.0, 0.0], mass=BELL_MASS,
                rgba=[0.15, 0.15, 0.2, 1.0], friction=[1.0, 0.01, 0.0002], condim=4,
            )
        # The target pose as a translucent ghost (visual only: mocap body, no collisions).
        ghost = spec.worldbody.add_body(name="dumbbell_target", mocap=True, pos=[0.5, 0.0, arm.TABLE_TOP_Z + 0.2])
        ghost.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[HANDLE_RADIUS, HANDLE_HALF_LENGTH, 0],
            quat=[0.7071068, 0.0, 0.7071068, 0.0], rgba=[0.2, 0.8, 0.3, 0.3], contype=0, conaffinity=0, group=2,
        )
        for side in (-1.0, 1.0):
            ghost.add_geom(
                type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[BELL_RADIUS, 0, 0],
                pos=[side * (HANDLE_HALF_LENGTH + 0.5 * BELL_RADIUS), 0.0, 0.0], rgba=[0.2, 0.8, 0.3, 0.3],
                contype=0, conaffinity=0, group=2,
            )

    def setup_task(self) -> None:
        self._mocap_id = int(self.model.body_mocapid[self.model.body("dumbbell_target").id])

    # ------------------------------------------------------------------ distributions
    def _sample_object(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        rng = self.np_random
        pos = np.stack(
            [rng.uniform(*SPAWN_X, n), rng.uniform(*SPAWN_Y, n), np.full(n, arm.TABLE_TOP_Z + BELL_RADIUS + 1e-3)],
            axis=1,
        )
        return pos, yaw_quat(rng.uniform(-np.pi, np.pi, n))

    def _sample_goal(self, n: int) -> np.ndarray:
        rng = self.np_random
        pos = np.stack(
            [rng.uniform(*TARGET_X, n), rng.uniform(*TARGET_Y, n), arm.TABLE_TOP_Z + rng.uniform(*TARGET_HEIGHT, n)],
            axis=1,
        )
        return np.concatenate([pos, yaw_quat(rng.uniform(-np.pi, np.pi, n))], axis=1)

    def sample_reset(self, n: int) -> ResetSample:
        qpos, ctrl = self.sample_arm(n)
        pos, quat = self._sample_object(n)
        qpos[:, self._obj_qadr : self._obj_qadr + 3] = pos
        qpos[:, self._obj_qadr + 3 : self._obj_qadr + 7] = quat
        return ResetSample(qpos, np.zeros((n, self.model.nv)), ctrl, self._sample_goal(n))

    def reset_envs(self, ids: np.ndarray | None = None) -> None:
        super().reset_envs(ids)
        self._show_goal(np.arange(self.num_envs) if ids is None else np.asarray(ids, dtype=np.int64))

    def on_success(self, ids: np.ndarray) -> None:
        # The paper's protocol: a new object pose and a new target, and the trial goes on. The new pose keeps clear
        # of the hand (which is where the old object was), so the object does not appear inside the fingers.
        pos, quat = self._sample_object(len(ids))
        hand_xy = self.sensordata[ids][:, self.grasp_columns][:, :2]
        for _ in range(50):
            near = np.linalg.norm(pos[:, :2] - hand_xy, axis=1) < self.RESPAWN_CLEARANCE
            if not near.any():
                break
            pos[near], quat[near] = self._sample_object(int(near.sum()))
        self.qpos[ids, self._obj_qadr : self._obj_qadr + 3] = pos
        self.qpos[ids, self._obj_qadr + 3 : self._obj_qadr + 7] = quat
        self.qvel[ids, self._obj_dadr : self._obj_dadr + 6] = 0.0
        self.goal[ids] = self._sample_goal(len(ids))
        self._show_goal(ids)

    def _show_goal(self, ids: np.ndarray) -> None:
        """Move the ghost (a mocap body: part of the physics state, seen by the renderer) to the goal."""
        if len(ids) == 0:
            return
        mocap_pos = self.batch.bind("mocap_pos")
        mocap_quat = self.batch.bind("mocap_quat")
        mocap_pos[ids, self._mocap_id] = self.goal[ids, :3]
        mocap_quat[ids, self._mocap_id] = self.goal[ids, 3:7]

    # ------------------------------------------------------------------ costs
    def axis_alignment(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        """``|a . a_target|`` ``(...,)`` of the dumbbell axis (body x) and the target's."""
        _, quat = self.object_pose(phys)
        x = np.zeros(quat.shape[:-1] + (3,))
        x[..., 0] = 1.0
        return np.abs(np.sum(quat_rotate(quat, x) * quat_rotate(goal[..., 3:7], x), axis=-1))

    def bring_residual(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        """Distances ``(..., 2)`` (m) of the bell centres to the target's, matched the closer way round."""
        pos, quat = self.object_pose(phys)
        x = np.zeros(quat.shape[:-1] + (3,))
        x[..., 0] = BRING_POINTS
        a = quat_rotate(quat, x)
        b = quat_rotate(np.broadcast_to(goal[..., 3:7], quat.shape), x)
        t = np.broadcast_to(goal[..., :3], pos.shape)
        same = np.stack([np.linalg.norm(pos + a - t - b, axis=-1), np.linalg.norm(pos - a - t + b, axis=-1)], -1)
        swap = np.stack([np.linalg.norm(pos + a - t + b, axis=-1), np.linalg.norm(pos - a - t - b, axis=-1)], -1)
        return np.where((same.sum(-1) <= swap.sum(-1))[..., None], same, swap)

    def residuals(self, phys: Physics, goal: np.ndarray) -> dict[str, np.ndarray]:
        pos, _ = self.object_pose(phys)
        return {
            "reach": self.grasp_pos(phys) - pos,
            "bring": self.bring_residual(phys, goal),
            "careful": np.log10(1.0 - arm.CAREFUL_STIFFNESS * self.table_clearance(phys)),
        }

    def success(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        near = np.linalg.norm(pos - goal[..., :3], axis=-1) < self.POSITION_TOLERANCE
        aligned = self.axis_alignment(phys, goal) > np.cos(self.AXIS_TOLERANCE)
        return near & aligned

    def terminated(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        return pos[..., 2] < arm.TABLE_TOP_Z - 0.05

    # ------------------------------------------------------------------ scripted demo
    def handle_axis_yaw(self, env_id: int) -> float:
        """Heading (rad, about world z) of the dumbbell axis in env ``env_id``."""
        quat = self.qpos[env_id, self._obj_qadr + 3 : self._obj_qadr + 7]
        axis = quat_rotate(quat, np.array([1.0, 0.0, 0.0]))
        return float(np.arctan2(axis[1], axis[0]))

    def scripted_pick(self, env_id: int = 0) -> list[tuple[np.ndarray, int]]:
        """A reach-grasp-lift plan (see :func:`vqace.envs.scripted.scripted_pick_plan`) for the dumbbell of env ``env_id``.

        The fingers point across the handle (heading of the axis + 90 degrees, the one of the two that points away
        from the arm base) and the grasp site goes to the handle centre.
        """
        pos = self.qpos[env_id, self._obj_qadr : self._obj_qadr + 3].copy()
        yaw = self.handle_axis_yaw(env_id) + np.pi / 2
        # Of the two headings across the handle, take the one pointing away from the base.
        if np.cos(yaw - np.arctan2(pos[1] - arm.ARM_BASE_XY[1], pos[0] - arm.ARM_BASE_XY[0])) < 0:
            yaw += np.pi
        yaw = float(np.arctan2(np.sin(yaw), np.cos(yaw)))
        return scripted.scripted_pick_plan(self, env_id, pos, yaw, GRASP_CTRL, pitch=arm.GRASP_PITCH)

