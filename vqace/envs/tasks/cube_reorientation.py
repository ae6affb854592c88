"""Cube reorientation (paper section 4.3): turn a 50 mm cube in the palm-up hand to a random target orientation.

The hand is fixed palm up (palm normal +z, fingers along +y); the cube rests in the cupped palm. The goal is a
target orientation (4, wxyz), drawn uniformly from SO(3) (``goals="uniform"``, the paper's setting) or, for runs
that fit a CPU, within +-90 degrees about one of the cube's face axes from its current orientation
(``goals="face90"``). When the cube is within 0.1 rad of it the step succeeds, ``success_count`` (the paper's
metric: consecutive successes) goes up and a new goal is drawn. Dropping the cube ends the episode. A transparent
goal cube beside the hand (a mocap body, no collisions) shows the target.

Two ways of scoring it: the MPC cost (MuJoCo MPC's ``Hand`` task, frozen) and the RL reward (IsaacGymEnvs'
in-hand reorientation reward, :meth:`CubeReorientation.reward_terms`; docs/envs.md "RL rewards").

Action: the hand's 11 targets (rad), joint-table order.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from vqace import keys as K
from vqace.envs import scene
from vqace.envs.base import HandEnv, Physics, ResetSample, quat_conj, quat_mul, random_quat, rotation_distance
from vqace.envs.costs import CostTerm, sub_quat
from vqace.envs.registry import registered_name
from vqace.errors import InputError
from vqace.hand import joints as J

PALM_HEIGHT = 0.25  # m, palm centre above the floor
CUBE_SIZE = 0.05  # m, edge
CUBE_MASS = 0.06  # kg
#: The neutral hand: fingers curled to a cup (fraction of each ctrl range), the thumb across as a side wall.
NEUTRAL_FRACTION = np.array([0.6, 0.45, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3])
#: Where the goal cube floats (relative to the palm centre), for the pictures.
GOAL_MARKER_OFFSET = np.array([-0.1, 0.02, 0.06])

# RL reward: IsaacGymEnvs cfg/task/ShadowHand.yaml (AllegroHand.yaml has the same values), per control step. IsaacGym
# keeps these per-step values at 60 Hz (ShadowHand) and 30 Hz (AllegroHand); we keep them at 50 Hz, and our
# 500-step episode lasts ShadowHand's 10 s (600 steps at 60 Hz).
DIST_REWARD_SCALE = -10.0  # distRewardScale, per metre of the cube's offset from its rest point
ROT_REWARD_SCALE = 1.0  # rotRewardScale, times 1 / (|angle error| + rotEps)
ROT_EPS = 0.1  # rotEps (rad)
ACTION_PENALTY_SCALE = -0.0002  # actionPenaltyScale, times sum(a^2) of the action normalised to [-1, 1]
REACH_GOAL_BONUS = 250.0  # reachGoalBonus, on each success
FALL_PENALTY = -50.0  # fallPenalty of ShadowHandOpenAI_FF.yaml (ShadowHand.yaml: 0), when the episode terminates
#: The distance term is capped at the least rotation term, ROT_REWARD_SCALE / (pi + ROT_EPS) (0.308, reached 30.8 mm
#: from the rest point): inside an episode no step pays less than the action penalty (>= -0.0022), so ending the
#: episode by a drop (the fall penalty, then nothing) never scores more than staying in it. IsaacGym's uncapped
#: term goes down to -2.4 at its 0.24 m fall distance, where dropping pays.
DIST_REWARD_FLOOR = -ROT_REWARD_SCALE / (np.pi + ROT_EPS)
#: Reset noise of the cube (x and y only: it rests in the cup, z noise would sink it into the palm or drop it).
#: IsaacGymEnvs' resetPositionNoise, 0.01 m for a 60 mm cube (faive_gym's cube_multicolor.urdf), is
#: ISAACGYM_POSITION_NOISE for our 50 mm cube; in our cup a cube placed that far off slides back towards its rest
#: point (up to 16 mm of travel in 2 s, measured), so the default keeps the task's 2 mm, which the cup holds.
ISAACGYM_POSITION_NOISE = 0.01 * CUBE_SIZE / 0.06
RESET_POSITION_NOISE = 0.002
#: resetDofPosRandomInterval 0.2: each hand joint uniform within 20 % of the way from the neutral cup to its
#: limits, the reset targets too.
RESET_DOF_INTERVAL = 0.2
#: ``goals="face90"``: the goal turns the cube's current orientation about one of its face axes (picked uniformly)
#: by an angle uniform in +-[FACE90_MIN_ANGLE, pi / 2]; the lower bound (twice the success tolerance) keeps a goal
#: from being reached without moving.
FACE90_MIN_ANGLE = 0.2
GOAL_DISTRIBUTIONS = ("uniform", "face90")


class CubeReorientation(HandEnv):
    """Reorient the cube to the goal orientation without dropping it.

    Cost (MuJoCo MPC's form ``sum_i w_i n_i(r_i)``: its in-hand cube task ``Hand``, term for term; see
    docs/envs.md): ``position`` ``p_cube - p_rest`` (3, m; l22 p = 0.02, q = 2; w 20), ``orientation``
    ``subQuat(q_goal, q_cube)`` (3, rad; quadratic; w 3), ``cube_velocity`` (3, m/s; quadratic; w 10), ``effort``
    actuator force / kp (11, rad; quadratic; w 0.1), ``posture`` hand joints - rest posture (11, rad; quadratic;
    w 2.5), ``joint_velocity`` (11, rad/s; quadratic; w 1e-4). The RL issue adds its own reward on top.
    Success: orientation error < 0.1 rad (then a new goal). Terminated: the cube fell (more than 50 mm below its
    rest point or 80 mm beside it).

    RL reward (:attr:`REWARD_TERMS`, summed; IsaacGymEnvs' ``compute_hand_reward``): ``distance`` ``max(-10 d,
    -1 / (pi + 0.1))`` (d: the cube's distance from its rest point, m), ``rotation`` ``1 / (|angle error| + 0.1)``,
    ``action`` ``-0.0002 * sum(a^2)`` (the applied targets normalised to [-1, 1]), ``goal_bonus`` ``250 * success``,
    ``fall`` ``-50 * terminated``. RL observations (after ``goal``): ``prev_action`` (11, normalised),
    ``goal_relative`` ``q_cube * conj(q_goal)`` (4, wxyz, w >= 0) and ``fingertip_pos`` (15: the five fingertip
    bodies' centres of mass, world frame, thumb first).

    Args:
        goals: the goal distribution, ``"uniform"`` (SO(3)) or ``"face90"`` (see :data:`FACE90_MIN_ANGLE`).
        max_consecutive_successes: end the episode (``terminated``) after this many successes (IsaacGym's
            ``maxConsecutiveSuccesses``); 0: never.
        reset_position_noise: half-width (m) of the uniform x / y offset of the cube at reset.
        reset_dof_interval: IsaacGym's ``resetDofPosRandomInterval`` of the hand joints and targets at reset.
        **kwargs: see :class:`~vqace.envs.base.HandEnv`.
    """

    NAME: ClassVar[str] = registered_name(__name__)
    OBJECT_BODY: ClassVar[str] = "cube"
    GOAL_DIM: ClassVar[int] = 4
    COST_TERMS: ClassVar[tuple[CostTerm, ...]] = (
        CostTerm("position", "l22", 20.0, (0.02, 2.0), 3, "MJPC Hand 'In Hand'"),
        CostTerm("orientation", "quadratic", 3.0, (), 3, "MJPC Hand 'Orientation'"),
        CostTerm("cube_velocity", "quadratic", 10.0, (), 3, "MJPC Hand 'Cube Vel.'"),
        CostTerm("effort", "quadratic", 0.1, (), 11, "MJPC Hand 'Actuator'"),
        CostTerm("posture", "quadratic", 2.5, (), 11, "MJPC Hand 'Grasp'"),
        CostTerm("joint_velocity", "quadratic", 1e-4, (), 11, "MJPC Hand 'Joint Vel.'"),
    )
    SUCCESS_BONUS: ClassVar[float] = 25.0  # of the MPC-style score -cost + bonus (the RL reward's is REACH_GOAL_BONUS)
    REWARD_TERMS: ClassVar[tuple[str, ...]] = ("distance", "rotation", "action", "goal_bonus", "fall")
    CAMERA: ClassVar[dict] = {"lookat": (-0.02, 0.03, PALM_HEIGHT + 0.03), "distance": 0.3, "azimuth": 210.0,
                              "elevation": -35.0}
    SUCCESS_TOLERANCE: ClassVar[float] = 0.1

    def __init__(
        self,
        *args,
        goals: str = "uniform",
        max_consecutive_successes: int = 0,
        reset_position_noise: float = RESET_POSITION_NOISE,
        reset_dof_interval: float = RESET_DOF_INTERVAL,
        **kwargs,
    ) -> None:
        if goals not in GOAL_DISTRIBUTIONS:
            raise InputError(f"goals: expected one of {list(GOAL_DISTRIBUTIONS)}, got {goals!r}")
        if int(max_consecutive_successes) != max_consecutive_successes or max_consecutive_successes < 0:
            raise InputError(f"max_consecutive_successes: expected an integer >= 0, got {max_consecutive_successes!r}")
        if not 0.0 <= reset_position_noise <= 0.02:
            raise InputError(f"reset_position_noise: expected 0 to 0.02 m, got {reset_position_noise!r}")
        if not 0.0 <= reset_dof_interval <= 1.0:
            raise InputError(f"reset_dof_interval: expected a fraction in [0, 1], got {reset_dof_interval!r}")
        self.goals = goals
        self.max_consecutive_successes = int(max_consecutive_successes)
        self.reset_position_noise = float(reset_position_noise)
        self.reset_dof_interval = float(reset_dof_interval)
        super().__init__(*args, **kwargs)

    def build_scene(self, spec: mujoco.MjSpec, hand: mujoco.MjSpec) -> None:
        geo = self.hand_geometry
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, geo["quat_palm_up"])
        mount = spec.worldbody.add_body(name="hand_mount", pos=[0.0, 0.0, PALM_HEIGHT])
        scene.attach_hand(spec, mount, hand, pos=-rot.reshape(3, 3) @ geo["palm_center"], quat=geo["quat_palm_up"])
        cube = spec.worldbody.add_body(name="cube", pos=[0.0, 0.0, PALM_HEIGHT + 0.05])
        cube.add_freejoint(name="cube")
        half = CUBE_SIZE / 2
        cube.add_geom(name="cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half] * 3, mass=CUBE_MASS,
                      rgba=[0.2, 0.5, 0.9, 1.0], friction=[1.0, 0.01, 0.0002], condim=4)
        _add_face_marks(cube, half, alpha=1.0)
        goal = spec.worldbody.add_body(name="goal", mocap=True, pos=(GOAL_MARKER_OFFSET + [0, 0, PALM_HEIGHT]).tolist())
        goal.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[half] * 3, rgba=[0.2, 0.5, 0.9, 0.35], contype=0,
                      conaffinity=0, group=2)
        _add_face_marks(goal, half, alpha=0.35)
        for body in J.FINGERTIP_BODIES:  # fingertip positions for the RL observation, from sensordata
            spec.add_sensor(name=f"{body}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_BODY,
                            objname=body)

    def setup(self) -> None:
        m = self.model
        self.u_neutral = J.CTRL_LOW + NEUTRAL_FRACTION * (J.CTRL_HIGH - J.CTRL_LOW)
        self._goal_mocap = int(m.body_mocapid[m.body("goal").id])
        qpos = self.default_qpos(self.u_neutral)
        data = self._data
        data.qpos[:] = qpos
        mujoco.mj_forward(m, data)
        geomid = np.zeros(1, dtype=np.int32)
        top = np.array([0.0, 0.0, PALM_HEIGHT + 0.2])
        dist = mujoco.mj_ray(m, data, top, np.array([0.0, 0.0, -1.0]), None, 1, m.body("cube").id, geomid)
        surface = top[2] - dist if dist >= 0 else PALM_HEIGHT
        qpos[self._obj_qadr : self._obj_qadr + 7] = [0.0, 0.0, surface + CUBE_SIZE / 2 + 0.001, 1.0, 0.0, 0.0, 0.0]
        # let the cube settle in the neutral cup for 1 s: its rest pose is the initial state
        data.qpos[:] = qpos
        data.qvel[:] = 0.0
        data.ctrl[:] = self.u_neutral
        for _ in range(int(round(1.0 / m.opt.timestep))):
            mujoco.mj_step(m, data)
        self.rest_qpos = data.qpos.copy()
        self.rest_position = data.qpos[self._obj_qadr : self._obj_qadr + 3].copy()
        self.q_rest = data.qpos[self._act_qposadr].copy()  # the posture term's zero
        self.mocap_quat = self.batch.bind("mocap_quat")  # (N, nmocap, 4) live
        self.fingertip_columns = np.concatenate(
            [np.arange(self.sensor_slice(f"{b}_pos").start, self.sensor_slice(f"{b}_pos").stop)
             for b in J.FINGERTIP_BODIES]
        )

    def sample_reset(self, n: int) -> ResetSample:
        rng = self.np_random
        qpos = np.repeat(self.rest_qpos[None], n, axis=0)
        noise = self.reset_position_noise
        qpos[:, self._obj_qadr : self._obj_qadr + 2] += rng.uniform(-noise, noise, size=(n, 2))
        hand = self.dof_reset_noise(n, self.u_neutral, self.reset_dof_interval, self.hand_ctrl_ids)
        self.set_hand_qpos(qpos, hand - self.u_neutral, add=True)  # the settled joints, moved by the noise
        qvel = np.zeros((n, self.model.nv))
        return ResetSample(qpos, qvel, hand, self.draw_goals(qpos[:, self._obj_qadr + 3 : self._obj_qadr + 7]))

    def draw_goals(self, quat: np.ndarray) -> np.ndarray:
        """Goals ``(n, 4)`` (wxyz, w >= 0) for cubes at orientations ``quat`` ``(n, 4)``, from :attr:`goals`."""
        n = len(quat)
        if self.goals == "uniform":
            return random_quat(self.np_random, n)
        rng = self.np_random
        axis = rng.integers(0, 3, size=n)
        angle = rng.uniform(FACE90_MIN_ANGLE, np.pi / 2, size=n) * rng.choice([-1.0, 1.0], size=n)
        turn = np.zeros((n, 4))
        turn[:, 0] = np.cos(angle / 2)
        turn[np.arange(n), 1 + axis] = np.sin(angle / 2)
        goal = quat_mul(quat, turn)  # about the cube's own axis: multiply from the right
        goal /= np.linalg.norm(goal, axis=-1, keepdims=True)
        return goal * np.where(goal[:, :1] < 0, -1.0, 1.0)

    def reset_envs(self, ids: np.ndarray | None = None) -> None:
        super().reset_envs(ids)
        ids = np.arange(self.num_envs) if ids is None else np.asarray(ids)
        self._show_goal(ids)

    def set_state(self, state, env_ids=None) -> None:
        super().set_state(state, env_ids)
        self._show_goal(np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids))

    def _show_goal(self, ids: np.ndarray) -> None:
        self.mocap_quat[ids, self._goal_mocap] = self.goal[ids]

    def on_success(self, ids: np.ndarray) -> None:
        self.goal[ids] = self.draw_goals(self.qpos[ids, self._obj_qadr + 3 : self._obj_qadr + 7])
        self._show_goal(ids)

    def ends_episode(self, success: np.ndarray) -> np.ndarray:
        if self.max_consecutive_successes == 0:
            return np.zeros(self.num_envs, dtype=bool)
        return success & (self.success_count >= self.max_consecutive_successes)

    def reward_terms(self, phys, goal, action, success, terminated) -> dict[str, np.ndarray]:
        pos, quat = self.object_pose(phys)
        dist = np.linalg.norm(pos - self.rest_position, axis=-1)
        angle = rotation_distance(quat, goal)
        return {
            "distance": np.maximum(DIST_REWARD_SCALE * dist, DIST_REWARD_FLOOR),
            "rotation": ROT_REWARD_SCALE / (angle + ROT_EPS),
            "action": ACTION_PENALTY_SCALE * np.sum(action**2, axis=-1),
            "goal_bonus": REACH_GOAL_BONUS * success,
            "fall": FALL_PENALTY * terminated,
        }

    def extra_observation_layout(self) -> list[tuple[str, int]]:
        return [(K.PREV_ACTION, self.nu), (K.GOAL_RELATIVE, 4), (K.FINGERTIP_POS, 3 * len(J.FINGERTIP_BODIES))]

    def extra_observations(self, phys: Physics) -> dict[str, np.ndarray]:
        _, quat = self.object_pose(phys)
        rel = quat_mul(quat, quat_conj(self.goal))  # IsaacGym's goal_quat_diff, canonicalised to w >= 0
        return {
            K.PREV_ACTION: self.normalized_action(phys.ctrl),
            K.GOAL_RELATIVE: rel * np.where(rel[:, :1] < 0, -1.0, 1.0),
            K.FINGERTIP_POS: phys.sensordata[:, self.fingertip_columns],
        }

    def residuals(self, phys: Physics, goal: np.ndarray) -> dict[str, np.ndarray]:
        pos, quat = self.object_pose(phys)
        lin, _ = self.object_velocity(phys)
        return {
            "position": pos - self.rest_position,
            "orientation": sub_quat(goal, quat),
            "cube_velocity": lin,
            "effort": self.effort_residual(phys),
            "posture": phys.qpos[..., self._act_qposadr] - self.q_rest,
            "joint_velocity": phys.qvel[..., self._act_dofadr],
        }

    def success(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        _, quat = self.object_pose(phys)
        return rotation_distance(quat, goal) < self.SUCCESS_TOLERANCE

    def terminated(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        err = pos - self.rest_position
        return (err[..., 2] < -0.05) | (np.linalg.norm(err[..., :2], axis=-1) > 0.08)


def _add_face_marks(body: mujoco.MjsBody, half: float, alpha: float) -> None:
    """Coloured squares on three faces (+x red, +y green, +z white), so the orientation reads in pictures."""
    marks = (([half, 0, 0], [0.002, half * 0.6, half * 0.6], [0.9, 0.2, 0.2, alpha]),
             ([0, half, 0], [half * 0.6, 0.002, half * 0.6], [0.2, 0.8, 0.3, alpha]),
             ([0, 0, half], [half * 0.6, half * 0.6, 0.002], [1.0, 1.0, 1.0, alpha]))
    for pos, size, rgba in marks:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size, rgba=rgba, contype=0, conaffinity=0,
                      mass=0.0, group=2)
