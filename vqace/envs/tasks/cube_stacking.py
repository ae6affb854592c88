"""Cube stacking (paper section 4.3): the hand on an FR3 arm stacks a 50 mm cube on a 70 mm cube.

The 70 mm base cube stands on the table at a random position and heading. It is held there by two horizontal
slide joints and a vertical hinge with very heavy damping (:data:`BASE_DAMPING`): its pose is part of ``qpos``,
so every env, ``get_state`` / ``set_state`` and the open-loop evaluator carry it, and a push from the arm moves it by
about a millimetre per second at most. (A mocap body would be exactly fixed, but its pose is a user input that
``mujoco.rollout``'s initial state does not carry.) Costs and success measure against the cube's actual pose; the
goal (the centre of its top face raised by half the small cube) is where it was placed. The 50 mm cube lies
elsewhere on the table, free. Success: the small cube rests on top of
the base cube (centred over it, at the resting height, nearly still). The episode goes on after a success
(``end_on_success=True``: it ends, as IsaacGymEnvs' FrankaCubeStack resets); ``episode_success`` (latched) says
whether the episode stacked, ``success_count`` counts the steps spent stacked.

Two ways of scoring it: the MPC cost (frozen) and the RL reward (IsaacGymEnvs' FrankaCubeStack reach / lift /
align / stack shaping, :meth:`CubeStacking.reward_terms`; docs/envs.md "RL rewards").

Action: the hand's 11 targets (joint-table order), then the 7 FR3 joint targets (rad).
Goal (3): where the small cube's centre rests when stacked (world, m).
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from vqace import keys as K
from vqace.envs import arm, scripted
from vqace.envs.base import Physics, ResetSample, yaw_quat
from vqace.envs.costs import CostTerm
from vqace.envs.registry import registered_name
from vqace.errors import InputError
from vqace.hand import joints as J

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

# RL reward: IsaacGymEnvs cfg/task/FrankaCubeStack.yaml and compute_franka_reward (its cubes are ours: 50 mm on
# 70 mm), per control step (IsaacGym: 60 Hz, 300-step episodes; ours 50 Hz, 500 steps).
DIST_REWARD_SCALE = 0.1  # distRewardScale, times max(reach, align)
LIFT_REWARD_SCALE = 1.5  # liftRewardScale, while the cube's centre is LIFT_HEIGHT above its own size over the table
ALIGN_REWARD_SCALE = 2.0  # alignRewardScale, times the align reward (lifted only)
STACK_REWARD_SCALE = 16.0  # stackRewardScale, each stacked step, in place of the shaping terms
TANH_SCALE = 10.0  # 1 / m, of 1 - tanh(10 d) in the reach and align rewards
LIFT_HEIGHT = 0.04  # m
#: Action penalty and fall penalty as the reorientation task's (IsaacGymEnvs ShadowHand / ShadowHandOpenAI_FF;
#: FrankaCubeStack has neither): every step pays at least -0.0002 * 18, so a fall never raises the return.
ACTION_PENALTY_SCALE = -0.0002
FALL_PENALTY = -50.0
#: Reset noise of the hand joints (IsaacGymEnvs resetDofPosRandomInterval): within 20 % of the way from the open
#: hand to each limit, the reset targets too. The cubes' poses are drawn over the whole spawn area and all headings
#: (more than FrankaCubeStack's startPositionNoise 0.25 m / startRotationNoise 0.785 rad), the arm with
#: ArmHandEnv.ARM_RESET_NOISE.
RESET_DOF_INTERVAL = 0.2


class CubeStacking(arm.ArmHandEnv):
    """Put the 50 mm cube on the 70 mm cube.

    Cost (MuJoCo MPC's form ``sum_i w_i n_i(r_i)``, the object-picking terms with the stacked position as the
    target; the RL issue adds its own reward): ``reach`` ``p_grasp - p_cube`` (3, m; l2 p = 0.005; w 1), ``place``
    ``p_cube - p_stacked`` (3, m; smooth_abs p = 0.01; w 0.8), ``careful`` (6; as object picking's; w 0.2).
    Success: horizontal offset from the stacked position < 20 mm, height within 8 mm of it, speed < 0.05 m/s.
    Terminated: the small cube fell off the table.

    RL reward (:attr:`REWARD_TERMS`, summed; IsaacGymEnvs' FrankaCubeStack): ``reach`` ``0.1 * max(1 - tanh(10 d),
    align)`` (d: mean distance of the grasp site and the five fingertips to the cube), ``lift`` ``1.5 * lifted``
    (the cube's centre more than 40 mm above its own size over the table), ``align`` ``2 * (1 - tanh(10 d_s)) *
    lifted`` (d_s: the cube's distance from the stacked position), these three 0 on a stacked step, which pays
    ``stack`` ``16 * success`` instead; ``action`` ``-0.0002 * sum(a^2)`` (targets normalised to [-1, 1]);
    ``fall`` ``-50 * terminated``. RL observations (after ``goal``): ``prev_action`` (18, normalised),
    ``goal_relative`` stacked position - cube position (3, m) and ``fingertip_pos`` (15: the five fingertip
    bodies' centres of mass, world frame, thumb first).

    Args:
        end_on_success: end the episode (``terminated``) on the first stacked step, as IsaacGymEnvs'
            FrankaCubeStack. Default False: the stacked state keeps paying 16 per step (more than any shaping step,
            3.6 at most), so holding the stack is what pays; ending on success would pay a one-off 16 where hovering
            lifted and aligned pays up to 3.6 per step for the rest of the episode.
        reset_dof_interval: IsaacGym's ``resetDofPosRandomInterval`` of the hand joints and targets at reset.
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
    SUCCESS_BONUS: ClassVar[float] = 10.0  # of the MPC-style score -cost + bonus (the RL reward's: STACK_REWARD_SCALE)
    REWARD_TERMS: ClassVar[tuple[str, ...]] = ("reach", "lift", "align", "stack", "action", "fall")
    XY_TOLERANCE: ClassVar[float] = 0.02
    Z_TOLERANCE: ClassVar[float] = 0.008
    REST_SPEED: ClassVar[float] = 0.05

    def __init__(self, *args, end_on_success: bool = False, reset_dof_interval: float = RESET_DOF_INTERVAL,
                 **kwargs) -> None:
        if not 0.0 <= reset_dof_interval <= 1.0:
            raise InputError(f"reset_dof_interval: expected a fraction in [0, 1], got {reset_dof_interval!r}")
        self.end_on_success = bool(end_on_success)
        self.reset_dof_interval = float(reset_dof_interval)
        super().__init__(*args, **kwargs)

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
        self.fingertip_columns = self.contact_columns[3:]  # after the grasp site's 3: the five fingertips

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
        hand = self.dof_reset_noise(n, self.open_hand, self.reset_dof_interval, self.hand_ctrl_ids)
        self.set_hand_qpos(qpos, hand)
        ctrl[:, self.hand_ctrl_ids] = hand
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

    def ends_episode(self, success: np.ndarray) -> np.ndarray:
        return success & self.end_on_success

    def fingertip_positions(self, phys: Physics) -> np.ndarray:
        """World positions ``(..., 5, 3)`` of the five fingertip bodies (thumb first), from ``sensordata``."""
        return phys.sensordata[..., self.fingertip_columns].reshape(phys.sensordata.shape[:-1] + (5, 3))

    def reward_terms(self, phys, goal, action, success, terminated) -> dict[str, np.ndarray]:
        pos, _ = self.object_pose(phys)
        points = np.concatenate([self.grasp_pos(phys)[..., None, :], self.fingertip_positions(phys)], axis=-2)
        d = np.linalg.norm(points - pos[..., None, :], axis=-1).mean(axis=-1)
        reach = 1.0 - np.tanh(TANH_SCALE * d)
        lifted = (pos[..., 2] - arm.TABLE_TOP_Z - 2 * CUBE_HALF) > LIFT_HEIGHT
        d_stack = np.linalg.norm(pos - self.stacked_position(phys), axis=-1)
        align = (1.0 - np.tanh(TANH_SCALE * d_stack)) * lifted
        shaping = ~success  # a stacked step pays the stack reward instead of the shaping terms
        return {
            "reach": DIST_REWARD_SCALE * np.maximum(reach, align) * shaping,
            "lift": LIFT_REWARD_SCALE * lifted * shaping,
            "align": ALIGN_REWARD_SCALE * align * shaping,
            "stack": STACK_REWARD_SCALE * success,
            "action": ACTION_PENALTY_SCALE * np.sum(action**2, axis=-1),
            "fall": FALL_PENALTY * terminated,
        }

    def extra_observation_layout(self) -> list[tuple[str, int]]:
        return [(K.PREV_ACTION, self.nu), (K.GOAL_RELATIVE, 3), (K.FINGERTIP_POS, 3 * len(J.FINGERTIP_BODIES))]

    def extra_observations(self, phys: Physics) -> dict[str, np.ndarray]:
        pos, _ = self.object_pose(phys)
        return {
            K.PREV_ACTION: self.normalized_action(phys.ctrl),
            K.GOAL_RELATIVE: self.stacked_position(phys) - pos,
            K.FINGERTIP_POS: phys.sensordata[:, self.fingertip_columns],
        }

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
