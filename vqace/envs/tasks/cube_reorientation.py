"""Cube reorientation (paper section 4.3): turn a 50 mm cube in the palm-up hand to a random target orientation.

The hand is fixed palm up (palm normal +z, fingers along +y); the cube rests in the cupped palm. The goal is a
target orientation (4, wxyz), drawn uniformly from SO(3). When the cube is within 0.1 rad of it the step succeeds,
``success_count`` (the paper's metric: consecutive successes) goes up and a new goal is drawn. Dropping the cube
ends the episode. A transparent goal cube beside the hand (a mocap body, no collisions) shows the target.

Action: the hand's 11 targets (rad), joint-table order.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from vqace.envs import scene
from vqace.envs.base import HandEnv, Physics, ResetSample, random_quat, rotation_distance
from vqace.envs.costs import CostTerm, sub_quat
from vqace.envs.registry import registered_name
from vqace.hand import joints as J

PALM_HEIGHT = 0.25  # m, palm centre above the floor
CUBE_SIZE = 0.05  # m, edge
CUBE_MASS = 0.06  # kg
#: The neutral hand: fingers curled to a cup (fraction of each ctrl range), the thumb across as a side wall.
NEUTRAL_FRACTION = np.array([0.6, 0.45, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3])
#: Where the goal cube floats (relative to the palm centre), for the pictures.
GOAL_MARKER_OFFSET = np.array([-0.1, 0.02, 0.06])


class CubeReorientation(HandEnv):
    """Reorient the cube to the goal orientation without dropping it.

    Cost (MuJoCo MPC's form ``sum_i w_i n_i(r_i)``: its in-hand cube task ``Hand``, term for term; see
    docs/envs.md): ``position`` ``p_cube - p_rest`` (3, m; l22 p = 0.02, q = 2; w 20), ``orientation``
    ``subQuat(q_goal, q_cube)`` (3, rad; quadratic; w 3), ``cube_velocity`` (3, m/s; quadratic; w 10), ``effort``
    actuator force / kp (11, rad; quadratic; w 0.1), ``posture`` hand joints - rest posture (11, rad; quadratic;
    w 2.5), ``joint_velocity`` (11, rad/s; quadratic; w 1e-4). The RL issue adds its own reward on top.
    Success: orientation error < 0.1 rad (then a new goal). Terminated: the cube fell (more than 50 mm below its
    rest point or 80 mm beside it).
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
    SUCCESS_BONUS: ClassVar[float] = 25.0
    CAMERA: ClassVar[dict] = {"lookat": (-0.02, 0.03, PALM_HEIGHT + 0.03), "distance": 0.3, "azimuth": 210.0,
                              "elevation": -35.0}
    SUCCESS_TOLERANCE: ClassVar[float] = 0.1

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

    def sample_reset(self, n: int) -> ResetSample:
        rng = self.np_random
        qpos = np.repeat(self.rest_qpos[None], n, axis=0)
        qpos[:, self._obj_qadr : self._obj_qadr + 2] += rng.uniform(-0.002, 0.002, size=(n, 2))
        qvel = np.zeros((n, self.model.nv))
        ctrl = np.repeat(self.u_neutral[None], n, axis=0)
        return ResetSample(qpos, qvel, ctrl, random_quat(rng, n))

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
        self.goal[ids] = random_quat(self.np_random, len(ids))
        self._show_goal(ids)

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
