"""Cube stacking (paper section 4.3): the hand on an FR3 arm stacks a 50 mm cube on a 70 mm cube.

The 70 mm base cube stands on the table at a random position and heading. It is held there by two horizontal
slide joints and a vertical hinge with very heavy damping (:data:`BASE_DAMPING`): its pose is part of ``qpos``,
so every env, ``get_state`` / ``set_state`` and the open-loop evaluator carry it, and a push from the arm moves it by
about a millimetre per second at most. (A mocap body would be exactly fixed, but its pose is a user input that
``mujoco.rollout``'s initial state does not carry.) Costs and success measure against the cube's actual pose; the
goal (the centre of its top face raised by half the small cube) is where it was placed. The 50 mm cube lies
elsewhere on the table, free. Success: the small cube rests on top of
the base cube (centred over it, at the resting height, nearly still). The episode goes on after a success;
``success_count`` counts the steps spent stacked.

Action: the hand's 11 targets (joint-table order), then the 7 FR3 joint targets (rad).
Goal (3): where the small cube's centre rests when stacked (world, m).
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from vqace.envs import arm, scripted
from vqace.envs.base import Physics, ResetSample, yaw_quat
from vqace.envs.costs import CostTerm
from vqace.envs.registry import registered_name

CUBE_HALF = 0.025
CUBE_MASS = 0.08
BASE_HALF = 0.035
#: Where the cubes are placed (world x, y ranges, m), and their least centre distance (m).
SPAWN_X = (0.30, 0.50)
SPAWN_Y = (-0.18, 0.18)
MIN_SEPARATION = 0.13
#: Damping of the base cube's slide joints (N s/m) and hinge (N m s/rad): it stays put under any push.
BASE_DAMPING = (2e5, 2e3)
BASE_JOINTS = ("base_cube_x", "base_cube_y", "base_cube_yaw")

#: The closed grasp around the small cube (actuator space).
GRASP_CTRL = np.array([1.6, 0.2, 0.96, 0.83, 0.96, 0.83, 0.96, 0.83, 0.96, 0.83, 0.96])


class CubeStacking(arm.ArmHandEnv):
    """Put the 50 mm cube on the 70 mm cube.

    Cost (MuJoCo MPC's form ``sum_i w_i n_i(r_i)``, the object-picking terms with the stacked position as the
    target; the RL issue adds its own reward): ``reach`` ``p_grasp - p_cube`` (3, m; l2 p = 0.005; w 1), ``place``
    ``p_cube - p_stacked`` (3, m; smooth_abs p = 0.01; w 0.8), ``careful`` (6; as object picking's; w 0.2).
    Success: horizontal offset from the stacked position < 20 mm, height within 8 mm of it, speed < 0.05 m/s.
    Terminated: the small cube fell off the table.

    Args:
        **kwargs: see :class:`~vqace.envs.base.HandEnv`.
    """

    NAME: ClassVar[str] = registered_name(__name__)
    OBJECT_BODY: ClassVar[str] = "cube"
    GOAL_DIM: ClassVar[int] = 3
    COST_TERMS: ClassVar[tuple[CostTerm, ...]] = (
        CostTerm("reach", "l2", 1.0, (0.005,), 3, "object_picking 'reach'"),
        CostTerm("place", "smooth_abs", 0.8, (0.01,), 3, "object_picking 'bring', one point"),
        CostTerm("careful", "smooth_abs", 0.2, (0.01,), 6, "object_picking 'careful'"),
    )
    SUCCESS_BONUS: ClassVar[float] = 10.0
    XY_TOLERANCE: ClassVar[float] = 0.02
    Z_TOLERANCE: ClassVar[float] = 0.008
    REST_SPEED: ClassVar[float] = 0.05

    def build_objects(self, spec: mujoco.MjSpec) -> None:
        base = spec.worldbody.add_body(name="base_cube", pos=[0.0, 0.0, arm.TABLE_TOP_Z + BASE_HALF])
        for name, kind, axis, damping in (
            (BASE_JOINTS[0], mujoco.mjtJoint.mjJNT_SLIDE, [1.0, 0.0, 0.0], BASE_DAMPING[0]),
            (BASE_JOINTS[1], mujoco.mjtJoint.mjJNT_SLIDE, [0.0, 1.0, 0.0], BASE_DAMPING[0]),
            (BASE_JOINTS[2], mujoco.mjtJoint.mjJNT_HINGE, [0.0, 0.0, 1.0], BASE_DAMPING[1]),
        ):
            base.add_joint(name=name, type=kind, axis=axis, damping=damping, armature=1.0)
        base.add_geom(
            name="base_cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[BASE_HALF] * 3, mass=0.5,
            rgba=[0.85, 0.55, 0.15, 1.0], friction=[1.0, 0.005, 0.0001],
        )
        # It rests on the table by construction (no vertical freedom): no table contact to compute.
        spec.add_exclude(bodyname1="base_cube", bodyname2=arm.TABLE_NAME)
        cube = spec.worldbody.add_body(name="cube", pos=[0.5, 0.1, arm.TABLE_TOP_Z + CUBE_HALF])
        cube.add_freejoint(name="cube")
        cube.add_geom(
            name="cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[CUBE_HALF] * 3, mass=CUBE_MASS,
            rgba=[0.2, 0.45, 0.85, 1.0], friction=[1.2, 0.01, 0.0002], condim=4,
        )

    def setup_task(self) -> None:
        m = self.model
        self.base_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in BASE_JOINTS])

    def base_pose(self, phys: Physics) -> tuple[np.ndarray, np.ndarray]:
        """The base cube's position ``(..., 3)`` (world, centre) and heading ``(...,)`` (rad) from ``qpos``."""
        q = phys.qpos[..., self.base_qadr]
        z = np.full(q.shape[:-1] + (1,), arm.TABLE_TOP_Z + BASE_HALF)
        return np.concatenate([q[..., :2], z], axis=-1), q[..., 2]

    def stacked_position(self, phys: Physics) -> np.ndarray:
        """Where the small cube's centre rests when stacked on the base cube as it is now ``(..., 3)``."""
        pos, _ = self.base_pose(phys)
        return pos + np.array([0.0, 0.0, BASE_HALF + CUBE_HALF])

    def sample_reset(self, n: int) -> ResetSample:
        rng = self.np_random
        qpos, ctrl = self.sample_arm(n)
        base_xy = np.stack([rng.uniform(*SPAWN_X, n), rng.uniform(*SPAWN_Y, n)], axis=1)
        cube_xy = np.stack([rng.uniform(*SPAWN_X, n), rng.uniform(*SPAWN_Y, n)], axis=1)
        # Redraw the small cube until it lies clear of the base cube (vectorised rejection sampling).
        for _ in range(100):
            bad = np.linalg.norm(cube_xy - base_xy, axis=1) < MIN_SEPARATION
            if not bad.any():
                break
            cube_xy[bad] = np.stack([rng.uniform(*SPAWN_X, bad.sum()), rng.uniform(*SPAWN_Y, bad.sum())], axis=1)
        qpos[:, self._obj_qadr : self._obj_qadr + 2] = cube_xy
        qpos[:, self._obj_qadr + 2] = arm.TABLE_TOP_Z + CUBE_HALF + 1e-4
        qpos[:, self._obj_qadr + 3 : self._obj_qadr + 7] = yaw_quat(rng.uniform(-np.pi, np.pi, n))
        qpos[:, self.base_qadr[:2]] = base_xy
        qpos[:, self.base_qadr[2]] = rng.uniform(-np.pi, np.pi, n)
        goal = np.concatenate([base_xy, np.full((n, 1), arm.TABLE_TOP_Z + 2 * BASE_HALF + CUBE_HALF)], axis=1)
        return ResetSample(qpos, np.zeros((n, self.model.nv)), ctrl, goal)

    def residuals(self, phys: Physics, goal: np.ndarray) -> dict[str, np.ndarray]:
        pos, _ = self.object_pose(phys)
        return {
            "reach": self.grasp_pos(phys) - pos,
            "place": pos - self.stacked_position(phys),
            "careful": np.log10(1.0 - arm.CAREFUL_STIFFNESS * self.table_clearance(phys)),
        }

    def success(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        lin, _ = self.object_velocity(phys)
        target = self.stacked_position(phys)
        centred = np.linalg.norm(pos[..., :2] - target[..., :2], axis=-1) < self.XY_TOLERANCE
        on_top = np.abs(pos[..., 2] - target[..., 2]) < self.Z_TOLERANCE
        resting = np.linalg.norm(lin, axis=-1) < self.REST_SPEED
        return centred & on_top & resting

    def terminated(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        return pos[..., 2] < arm.TABLE_TOP_Z - 0.05

    def _cube_grasp_yaw(self, env_id: int) -> float:
        """Finger heading for a top-down grasp across the cube of env ``env_id``: of the cube's four side headings,
        the one pointing most directly away from the arm base whose wrist (the hand's housing behind the palm) stays
        clear of the base cube."""
        pos = self.qpos[env_id, self._obj_qadr : self._obj_qadr + 3]
        quat = self.qpos[env_id, self._obj_qadr + 3 : self._obj_qadr + 7]
        cube_yaw = 2.0 * np.arctan2(quat[3], quat[0])
        away = np.arctan2(pos[1] - arm.ARM_BASE_XY[1], pos[0] - arm.ARM_BASE_XY[0])
        base, _ = self.base_pose(self.physics())
        candidates = sorted((cube_yaw + k * np.pi / 2 for k in range(4)), key=lambda y: -np.cos(y - away))
        best = candidates[0]
        for yaw in candidates[:2]:
            wrist = pos[:2] - 0.15 * np.array([np.cos(yaw), np.sin(yaw)])
            if np.linalg.norm(wrist - base[env_id, :2]) > 0.12:
                best = yaw
                break
        return float(np.arctan2(np.sin(best), np.cos(best)))

    def stack_by_script(self, env_id: int = 0, callback=None) -> list:
        """Stack the cube of env ``env_id`` with the arm (every env receives the same actions): grasp it from above,
        lift, measure where it sits in the hand, carry it so that it lands on the goal, lower it, let go.

        Args:
            env_id: the env whose cube the script grasps.
            callback: called with each step's output TensorDict (see :func:`vqace.envs.scripted.run_plan`).

        Returns:
            The callback's return values, one per step.
        """
        yaw = self._cube_grasp_yaw(env_id)
        pos = self.qpos[env_id, self._obj_qadr : self._obj_qadr + 3].copy()
        grasp = pos + np.array([0.0, 0.0, -0.005])  # slightly below the centre: the pitched palm clears the top
        pitch = scripted.choose_pitch(self, env_id, grasp, yaw, lift_height=0.16)
        plan = scripted.scripted_pick_plan(self, env_id, grasp, yaw, GRASP_CTRL, lift_height=0.16, pitch=pitch)
        out = scripted.run_plan(self, plan, callback)
        # Closed loop once: where the cube hangs relative to the grasp site decides where the site must go.
        held = self.qpos[env_id, self._obj_qadr : self._obj_qadr + 3] - self.sensordata[env_id, self.grasp_columns]
        target = self.stacked_position(self.physics())[env_id]
        release = target - held + np.array([0.0, 0.0, 0.004])
        out += scripted.run_plan(self, scripted.scripted_place_plan(self, env_id, release, yaw, GRASP_CTRL, pitch=pitch),
                                 callback)
        return out
