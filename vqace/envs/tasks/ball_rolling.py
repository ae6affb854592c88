"""Ball rolling (paper section 4.2): roll a ball in a palm-up hand on a 3-DoF wrist so that it follows a reference
orientation turning about the world x axis, while keeping it at its rest point.

The hand lies palm up (palm normal +z, fingers along +y) on a wrist of three stacked hinges through the palm centre
(roll about x, then pitch about y, then yaw about z), position-controlled, so the hand "can make slight adjustments
using gravity". The hand's bodies are gravity-compensated (``gravcomp=1``, as a wrist servo's controller would do):
without it the 1.8 kg hand sagged 0.1 rad on the 20 N m/rad wrist servos at a zero command. A 25 mm-radius ball
rests in the neutral cup, against the middle and ring fingers' proximal phalanges and the palm (the wrist is rolled
a little towards the fingers). The paper shows the reference as a second ball; here it is a translucent ball beside
the hand (a mocap body, visual only) turned to the reference.

Goal (8): the ball's rest point (3, world, m), the reference orientation (4, wxyz) and the reference's rate about
world +x (1, rad/s). The reference starts at the ball's orientation at reset (identity) and turns by ``rate * dt``
about world x every control step (:meth:`BallRolling.advance_goal`): the goal observed after a step is the one that
step was scored against.

Action: the hand's 11 targets, then ``wrist_roll``, ``wrist_pitch``, ``wrist_yaw`` (rad).
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from vqace.envs import scene
from vqace.envs.base import HandEnv, Physics, ResetSample, quat_mul, rotation_distance
from vqace.envs.costs import CostTerm, sub_quat
from vqace.envs.registry import registered_name
from vqace.hand import joints as J

#: Wrist joints (name, axis), all through the palm centre.
WRIST_JOINTS = (("wrist_roll", (1.0, 0.0, 0.0)), ("wrist_pitch", (0.0, 1.0, 0.0)), ("wrist_yaw", (0.0, 0.0, 1.0)))
WRIST_RANGE = 0.5  # rad, each way
WRIST_HEIGHT = 0.25  # m, palm centre above the floor
BALL_RADIUS = 0.025
BALL_MASS = 0.05
#: The neutral hand: the four fingers' proximal joints flexed to a wall beyond the ball (fraction of each ctrl
#: range), the thumb across as a side wall.
NEUTRAL_FRACTION = np.array([0.6, 0.45, 0.3, 0.65, 0.3, 0.65, 0.3, 0.65, 0.3, 0.65, 0.3])
#: The neutral wrist (roll, pitch, yaw): rolled so that the finger side is lower and the ball leans on the fingers.
NEUTRAL_WRIST = np.array([-0.15, 0.0, 0.0])
#: Where the ball is dropped before it settles (x, y in the palm-up frame, m from the palm centre).
BALL_DROP_XY = (0.0, 0.02)
#: Where the reference ball floats (relative to the palm centre), for the pictures.
REFERENCE_MARKER_OFFSET = np.array([-0.09, 0.0, 0.04])


class BallRolling(HandEnv):
    """Roll the ball so that its orientation follows the reference turning about +x at ``spin_rate`` rad/s, keeping
    it at its rest point.

    Cost (MuJoCo MPC's form ``sum_i w_i n_i(r_i)``, after MJPC's in-hand ``Hand`` task; docs/envs.md derives it):

    ================= ================================================ ============================== ======
    term              residual r                                       norm                           weight
    ================= ================================================ ============================== ======
    ``position``      ``p_ball - p_rest`` (3, m)                       l22, p = 0.02, q = 2           20
    ``orientation``   ``subQuat(q_ref, q_ball)`` (3, rad)              quadratic                      3
    ``ball_velocity`` ball linear velocity (3, m/s)                    quadratic                      10
    ``effort``        actuator force / kp (14, rad)                    quadratic                      0.1
    ``posture``       actuated joints - neutral (14, rad)              quadratic                      2.5
    ``joint_velocity`` actuated joint velocities (14, rad/s)           quadratic                      1e-4
    ================= ================================================ ============================== ======

    Success (per step): the ball tracks the reference: its orientation is within :attr:`ORIENTATION_TOLERANCE`
    (0.4 rad) of the reference and it is within :attr:`POSITION_TOLERANCE` (15 mm) of its rest point. The reference
    keeps turning whatever the ball does, so holding still fails after ``0.4 / spin_rate`` s. Terminated: the ball
    fell out (more than 50 mm below or 80 mm beside its rest point).

    Args:
        spin_rate: the reference's rate about +x (rad/s); the goal's last entry.
        **kwargs: see :class:`~vqace.envs.base.HandEnv`.
    """

    NAME: ClassVar[str] = registered_name(__name__)
    OBJECT_BODY: ClassVar[str] = "ball"
    GOAL_DIM: ClassVar[int] = 8
    COST_TERMS: ClassVar[tuple[CostTerm, ...]] = (
        CostTerm("position", "l22", 20.0, (0.02, 2.0), 3, "MJPC Hand 'In Hand' (cube - palm)"),
        CostTerm("orientation", "quadratic", 3.0, (), 3, "MJPC Hand 'Orientation' (subQuat goal, cube)"),
        CostTerm("ball_velocity", "quadratic", 10.0, (), 3, "MJPC Hand 'Cube Vel.'"),
        CostTerm("effort", "quadratic", 0.1, (), 14, "MJPC Hand 'Actuator'; force / kp as MJPC ComputeControlCost"),
        CostTerm("posture", "quadratic", 2.5, (), 14, "MJPC Hand 'Grasp' (posture to the grasp keyframe)"),
        CostTerm("joint_velocity", "quadratic", 1e-4, (), 14, "MJPC Hand 'Joint Vel.'"),
    )
    SUCCESS_BONUS: ClassVar[float] = 1.0
    CAMERA: ClassVar[dict] = {"lookat": (-0.03, 0.02, WRIST_HEIGHT + 0.02), "distance": 0.36, "azimuth": 210.0,
                              "elevation": -35.0}
    POSITION_TOLERANCE: ClassVar[float] = 0.015
    ORIENTATION_TOLERANCE: ClassVar[float] = 0.4

    def __init__(self, *args, spin_rate: float = 2.0, **kwargs) -> None:
        self.spin_rate = float(spin_rate)
        super().__init__(*args, **kwargs)

    def build_scene(self, spec: mujoco.MjSpec, hand: mujoco.MjSpec) -> None:
        wrist = spec.worldbody
        for name, axis in WRIST_JOINTS:
            # one light body per rotation, so the three hinges stack (roll, then pitch, then yaw)
            wrist = wrist.add_body(name=f"{name}_link", pos=[0.0, 0.0, WRIST_HEIGHT] if name == "wrist_roll" else [0, 0, 0])
            wrist.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(axis),
                            range=[-WRIST_RANGE, WRIST_RANGE], damping=0.5, armature=0.005, limited=mujoco.mjtLimited.mjLIMITED_TRUE)
            wrist.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.005, 0, 0], mass=0.05, contype=0,
                           conaffinity=0, group=3)
        geo = self.hand_geometry
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, geo["quat_palm_up"])
        # place the hand so that its palm centre sits at the wrist centre
        pos = -rot.reshape(3, 3) @ geo["palm_center"]
        scene.attach_hand(spec, wrist, hand, pos=pos, quat=geo["quat_palm_up"])
        # the wrist's controller carries the hand's weight (every body so far: the wrist links and the hand)
        for body in spec.bodies:
            if body.name != "world":
                body.gravcomp = 1.0
        for name, _ in WRIST_JOINTS:
            scene.position_actuator(spec, name, name, (-WRIST_RANGE, WRIST_RANGE), kp=20.0, kv=1.0)
        ball = spec.worldbody.add_body(name="ball", pos=[0.0, 0.0, WRIST_HEIGHT + 0.05])
        ball.add_freejoint(name="ball")
        ball.add_geom(name="ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[BALL_RADIUS, 0, 0], mass=BALL_MASS,
                      rgba=[0.9, 0.35, 0.1, 1.0], friction=[1.0, 0.01, 0.0002], condim=4)
        _add_stripes(ball, 1.0)
        ref = spec.worldbody.add_body(name="reference", mocap=True,
                                      pos=(REFERENCE_MARKER_OFFSET + [0, 0, WRIST_HEIGHT]).tolist())
        ref.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[BALL_RADIUS, 0, 0], rgba=[0.9, 0.35, 0.1, 0.35],
                     contype=0, conaffinity=0, group=2)
        _add_stripes(ref, 0.35)

    def setup(self) -> None:
        m = self.model
        self.u_neutral = np.concatenate(
            [J.CTRL_LOW + NEUTRAL_FRACTION * (J.CTRL_HIGH - J.CTRL_LOW), NEUTRAL_WRIST]
        )
        self._wrist_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n, _ in WRIST_JOINTS])
        self._ref_mocap = int(m.body_mocapid[m.body("reference").id])
        self.neutral_qpos = self.default_qpos(self.u_neutral[: J.NUM_JOINTS])
        self.neutral_qpos[self._wrist_qadr] = NEUTRAL_WRIST
        # drop the ball onto the hand in its neutral pose (a ray finds the surface below the drop point)
        data = self._data
        data.qpos[:] = self.neutral_qpos
        mujoco.mj_forward(m, data)
        geomid = np.zeros(1, dtype=np.int32)
        top = np.array([BALL_DROP_XY[0], BALL_DROP_XY[1], WRIST_HEIGHT + 0.2])
        dist = mujoco.mj_ray(m, data, top, np.array([0.0, 0.0, -1.0]), None, 1, m.body("ball").id, geomid)
        surface = top[2] - dist if dist >= 0 else WRIST_HEIGHT
        self.neutral_qpos[self._obj_qadr : self._obj_qadr + 3] = [*BALL_DROP_XY, surface + BALL_RADIUS + 0.001]
        self.neutral_qpos[self._obj_qadr + 3 : self._obj_qadr + 7] = [1.0, 0.0, 0.0, 0.0]
        # let the ball settle in the neutral cup for 2 s: that rest point is the target and the initial state
        data.qpos[:] = self.neutral_qpos
        data.qvel[:] = 0.0
        data.ctrl[:] = self.u_neutral
        for _ in range(int(round(2.0 / m.opt.timestep))):
            mujoco.mj_step(m, data)
        self.neutral_qpos = data.qpos.copy()
        self.neutral_qpos[self._obj_qadr + 3 : self._obj_qadr + 7] = [1.0, 0.0, 0.0, 0.0]
        self.target = data.qpos[self._obj_qadr : self._obj_qadr + 3].copy()
        #: (14,) the actuated joints (hand then wrist) at rest holding the ball: the posture term's zero
        self.q_neutral = self.neutral_qpos[self._act_qposadr].copy()
        self.mocap_quat = self.batch.bind("mocap_quat")  # (N, nmocap, 4) live

    def sample_reset(self, n: int) -> ResetSample:
        rng = self.np_random
        qpos = np.repeat(self.neutral_qpos[None], n, axis=0)
        qpos[:, self._obj_qadr : self._obj_qadr + 2] += rng.uniform(-0.002, 0.002, size=(n, 2))
        qvel = np.zeros((n, self.model.nv))
        ctrl = np.repeat(self.u_neutral[None], n, axis=0)
        goal = np.concatenate(
            [np.repeat(self.target[None], n, axis=0), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
             np.full((n, 1), self.spin_rate)], axis=1,
        )
        return ResetSample(qpos, qvel, ctrl, goal)

    # ------------------------------------------------------------------ the moving reference
    def advance_goal(self, goal: np.ndarray, steps: int | np.ndarray = 1) -> np.ndarray:
        """The goal ``steps`` control steps later: the reference turned by ``rate * steps * dt`` about world x."""
        goal = np.asarray(goal, dtype=np.float64)
        angle = goal[..., 7] * np.asarray(steps, dtype=np.float64) * self.dt
        turn = np.zeros(angle.shape + (4,))
        turn[..., 0] = np.cos(angle / 2)
        turn[..., 1] = np.sin(angle / 2)
        out = np.array(np.broadcast_to(goal, angle.shape + (self.GOAL_DIM,)))
        ref = quat_mul(turn, out[..., 3:7])  # a world-frame turn multiplies from the left
        out[..., 3:7] = ref / np.linalg.norm(ref, axis=-1, keepdims=True)
        return out

    def reset_envs(self, ids: np.ndarray | None = None) -> None:
        super().reset_envs(ids)
        self.on_goal_change(np.arange(self.num_envs) if ids is None else np.asarray(ids, dtype=np.int64))

    def set_state(self, state, env_ids=None) -> None:
        super().set_state(state, env_ids)
        self.on_goal_change(np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids, dtype=np.int64))

    def on_goal_change(self, ids: np.ndarray) -> None:
        self.mocap_quat[ids, self._ref_mocap] = self.goal[ids, 3:7]

    # ------------------------------------------------------------------ costs
    def orientation_error(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        """Angle (rad, in [0, pi]) ``(...,)`` between the ball's orientation and the reference."""
        _, quat = self.object_pose(phys)
        return rotation_distance(quat, goal[..., 3:7])

    def residuals(self, phys: Physics, goal: np.ndarray) -> dict[str, np.ndarray]:
        pos, quat = self.object_pose(phys)
        lin, _ = self.object_velocity(phys)
        return {
            "position": pos - goal[..., :3],
            "orientation": sub_quat(goal[..., 3:7], quat),
            "ball_velocity": lin,
            "effort": self.effort_residual(phys),
            "posture": phys.qpos[..., self._act_qposadr] - self.q_neutral,
            "joint_velocity": phys.qvel[..., self._act_dofadr],
        }

    def success(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        near = np.linalg.norm(pos - goal[..., :3], axis=-1) < self.POSITION_TOLERANCE
        return near & (self.orientation_error(phys, goal) < self.ORIENTATION_TOLERANCE)

    def terminated(self, phys: Physics, goal: np.ndarray) -> np.ndarray:
        pos, _ = self.object_pose(phys)
        err = pos - goal[..., :3]
        return (err[..., 2] < -0.05) | (np.linalg.norm(err[..., :2], axis=-1) > 0.08)


def _add_stripes(body: mujoco.MjsBody, alpha: float) -> None:
    """Two stripes on a ball (visual only), so that its orientation shows in videos."""
    for quat in ([0.7071068, 0.0, 0.7071068, 0.0], [0.7071068, 0.7071068, 0.0, 0.0]):
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[BALL_RADIUS * 1.005, 0.003, 0], quat=quat,
                      rgba=[1, 1, 1, alpha], contype=0, conaffinity=0, mass=0.0, group=2 if alpha < 1 else 0)
