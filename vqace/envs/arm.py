"""The arm tasks' scene and env: a table, the FR3 arm (:mod:`vqace.envs.fr3`) standing on it, the hand on its flange.

The hand is mounted as a real hand is mounted on an arm: its wrist base sits on the flange (through a 10 mm
mounting plate) and its long axis (the direction from the wrist to the open fingers) runs along the flange axis,
through the middle of the palm's thickness. Around that axis the palm faces the flange direction
:data:`HAND_MOUNT_ANGLE`. A top-down grasp (palm down, fingers forward) therefore holds the flange horizontal, as a
person's forearm is when they pick something up from a table. The site :data:`GRASP_SITE` marks where a grasped
object sits (:data:`GRASP_OFFSET` in front of the palm centre); the sensors :data:`GRASP_SENSOR` (its position) and
``{body}_pos`` for the five fingertip bodies (:data:`CONTACT_BODIES`) let costs see the hand
from ``sensordata`` alone. Scripted plans for the tests are in :mod:`vqace.envs.scripted`.
"""

from __future__ import annotations

import itertools
import logging
import math
from typing import ClassVar

import mujoco
import numpy as np

from vqace.envs import fr3
from vqace.envs.base import HandEnv, Physics
from vqace.envs.fr3 import ArmHandles
from vqace.errors import CompatibilityError
from vqace.hand import joints as J

log = logging.getLogger(__name__)

#: Angle (rad) about the flange z axis from the flange x axis to the direction the palm faces (joint 7 turns the
#: palm about the flange axis, so this only offsets joint 7; 3 pi / 4 is the palm-down side at Franka's ready
#: orientation of the flange frame tilted to the horizontal).
HAND_MOUNT_ANGLE = 3 * math.pi / 4
#: Length (m) of the mounting plate between the flange and the hand's wrist base.
ADAPTER_LENGTH = 0.01
#: The grasp site, fixed to the last link: GRASP_OFFSET in front of the palm centre along the palm normal.
GRASP_SITE = "grasp_site"
GRASP_SENSOR = "grasp_pos"
GRASP_OFFSET = 0.03
#: Bodies whose positions the arm tasks sense (``{body}_pos`` framepos sensors; with the grasp site, the points the
#: ``careful`` cost terms keep off the table): the five fingertips.
CONTACT_BODIES: tuple[str, ...] = J.FINGERTIP_BODIES
#: Nominal contact stiffness (N/m) that turns a depth into the table into a force for the ``careful`` cost terms.
CAREFUL_STIFFNESS = 1000.0

def hand_mount_quat(finger_dir: np.ndarray, palm_normal: np.ndarray, angle: float = HAND_MOUNT_ANGLE) -> np.ndarray:
    """wxyz quaternion of the hand's root frame in the flange frame.

    Args:
        finger_dir: (3,) unit direction of the open fingers in the hand's root frame (the hand's long axis; see
            :func:`vqace.envs.scene.hand_frames`).
        palm_normal: (3,) unit direction the palm faces, orthogonal to ``finger_dir``.
        angle: the palm faces ``(cos angle, sin angle, 0)`` of the flange frame.

    The fingers point along the flange z axis (away from the arm), the palm normal lies in the flange xy plane.
    """
    z_f = np.array([0.0, 0.0, 1.0])
    u_f = np.array([math.cos(angle), math.sin(angle), 0.0])
    basis_h = np.stack([palm_normal, np.cross(finger_dir, palm_normal), finger_dir], axis=1)  # columns
    basis_f = np.stack([u_f, np.cross(z_f, u_f), z_f], axis=1)
    rot = basis_f @ basis_h.T
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    return quat


def hand_mount(hand_spec: mujoco.MjSpec, angle: float = HAND_MOUNT_ANGLE) -> dict[str, np.ndarray]:
    """Where the hand's root frame sits in the flange frame, and the hand's long axis.

    Returns:
        A dict with ``pos`` (3,) and ``quat`` (4, wxyz) of the hand's root frame in the flange frame (link 7),
        ``axis_point`` (3,), a point of the hand's long axis in its root frame (mid-thickness behind the palm centre),
        ``wrist_base`` (3,), where that axis leaves the hand's back end (its farthest point against the fingers; in
        the root frame), and the :func:`vqace.envs.scene.hand_frames` entries.
    """
    from vqace.envs.scene import hand_frames

    frames = hand_frames(hand_spec)
    fd, normal, palm = frames["finger_dir"], frames["palm_normal"], frames["palm_center"]
    axis_point = palm - 0.5 * palm_back_depth(hand_spec, palm, normal) * normal
    back = hand_extent(hand_spec, -fd)  # the farthest reach against the fingers: the wrist base
    wrist_base = axis_point - (back + float(axis_point @ fd)) * fd
    quat = hand_mount_quat(fd, normal, angle)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    pos = np.array([0.0, 0.0, fr3.FLANGE_D + ADAPTER_LENGTH]) - rot.reshape(3, 3) @ wrist_base
    return {**frames, "pos": pos, "quat": quat, "axis_point": axis_point, "wrist_base": wrist_base}


def mount_hand(
    spec: mujoco.MjSpec, arm: ArmHandles, hand_spec: mujoco.MjSpec, angle: float = HAND_MOUNT_ANGLE
) -> mujoco.MjsFrame:
    """Attach a hand spec to the flange, keeping its names: wrist base on a mounting plate at the flange, the hand's
    long axis along the flange axis (:func:`hand_mount`).

    Directions come from the hand's own kinematics (:func:`vqace.envs.scene.hand_frames`), so any joint-table hand
    mounts the same way. Also adds the site :data:`GRASP_SITE` (x = fingers x palm normal, y = fingers, z = palm
    normal), :data:`GRASP_OFFSET` in front of the palm centre. The hand's actuators are appended to ``spec`` now:
    call this before :func:`vqace.envs.fr3.add_fr3_actuators` so that the hand's 11 actuators come first.
    """
    from vqace.envs.scene import attach_hand

    mount = hand_mount(hand_spec, angle)
    fd, normal, palm = mount["finger_dir"], mount["palm_normal"], mount["palm_center"]
    pos, quat = mount["pos"], mount["quat"]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    arm.last_link.add_geom(
        name="fr3_adapter",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.035, ADAPTER_LENGTH / 2, 0.0],
        pos=[0.0, 0.0, fr3.FLANGE_D + ADAPTER_LENGTH / 2],
        rgba=list(fr3.JOINT_RGBA),
        contype=fr3.ARM_CONTYPE,
        conaffinity=fr3.ARM_CONAFFINITY,
        mass=0.05,
    )
    frame = attach_hand(spec, arm.last_link, hand_spec, pos=pos, quat=quat)
    grasp = pos + rot @ (palm + GRASP_OFFSET * normal)
    basis = rot @ np.stack([np.cross(fd, normal), fd, normal], axis=1)
    gquat = np.zeros(4)
    mujoco.mju_mat2Quat(gquat, basis.reshape(-1))
    arm.last_link.add_site(
        name=GRASP_SITE, pos=grasp.tolist(), quat=gquat.tolist(), size=[0.008, 0.0, 0.0], rgba=[0.1, 0.8, 0.2, 0.6],
        group=4,
    )
    return frame


def palm_back_depth(hand_spec: mujoco.MjSpec, palm: np.ndarray, normal: np.ndarray) -> float:
    """Depth (m) of the back of the hand behind the palm centre ``palm`` (3,), along ``-normal`` (3,), at q = 0.

    A ray cast from behind the hand towards the palm centre finds the back surface; 0 if it misses."""
    model = hand_spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    normal = np.asarray(normal, dtype=np.float64)
    start = np.asarray(palm, dtype=np.float64) - 0.3 * normal
    geomid = np.zeros(1, dtype=np.int32)
    dist = mujoco.mj_ray(model, data, start, normal, None, 1, -1, geomid)
    return 0.0 if dist < 0 else float(0.3 - min(dist, 0.3))


def hand_extent(hand_spec: mujoco.MjSpec, direction: np.ndarray) -> float:
    """How far (m) the hand's geometry reaches from its root origin along the unit ``direction`` (3,), at q = 0."""
    model = hand_spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    u = np.asarray(direction, dtype=np.float64)
    reach = -np.inf
    for g in range(model.ngeom):
        local = data.geom_xmat[g].reshape(3, 3).T @ u  # the direction in the geom's frame
        size = model.geom_size[g]
        gtype = model.geom_type[g]
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            ext = float(np.abs(local) @ size)
        elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
            ext = size[0] * math.sqrt(max(0.0, 1.0 - local[2] ** 2)) + size[1] * abs(local[2])
        elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
            ext = size[0] + size[1] * abs(local[2])
        elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            ext = size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_MESH and model.geom_dataid[g] >= 0:
            mesh = model.geom_dataid[g]
            adr, num = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            ext = float(np.max(model.mesh_vert[adr : adr + num] @ local))  # vertices are in the geom frame
        else:  # others: the bounding sphere
            ext = float(model.geom_rbound[g])
        reach = max(reach, float(data.geom_xpos[g] @ u) + ext)
    return float(reach)


#: Height (m) of the table top the arm stands on; objects lie on it.
TABLE_TOP_Z = 0.4
#: Table top: centre (x, y) and half extents (m).
TABLE_CENTER = (0.3, 0.0)
TABLE_HALF = (0.6, 0.5, 0.025)
#: Where the arm base stands on the table (x, y; m): 0.5-0.7 m behind the objects (x 0.3-0.5 m), since the long
#: hand on the flange (wrist base to palm centre about 0.24 m for the project hand) would otherwise fold the elbow
#: to its limit.
ARM_BASE_XY = (-0.2, 0.0)
TABLE_NAME = "table"
#: Rotation of the grasp site for a top-down grasp: fingers along world +x, palm facing down (columns x, y, z).
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: How far (rad) the scripted grasps tilt the fingers down from the horizontal (the palm then faces down and a
#: little back): with the long hand on the flange, a flat top-down pose near the table needs joint 6 at its limit.
GRASP_PITCH = 0.3
#: Where :func:`home_configuration` puts the grasp site (m, world).
HOME_GRASP_POS = (0.4, 0.0, TABLE_TOP_Z + 0.2)
#: The camera of the arm scenes (keyword arguments of :func:`vqace.envs.scene.add_stage`).
CAMERA = {"lookat": (0.2, 0.0, TABLE_TOP_Z + 0.15), "distance": 1.45, "azimuth": 125.0, "elevation": -18.0}


def top_down_rotation(yaw: float, pitch: float = GRASP_PITCH) -> np.ndarray:
    """(3, 3) grasp-site orientation for a grasp from above: the fingers point along world heading ``yaw``, tilted
    down by ``pitch`` (rad), the palm faces down (and a little back)."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cp, sp = math.cos(pitch), math.sin(pitch)
    # about the grasp site's x axis (fingers x palm normal): the fingers (y) go down, the normal (z) back
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    return rz @ TOP_DOWN @ rx


def add_arm_scene(spec: mujoco.MjSpec, hand_spec: mujoco.MjSpec) -> ArmHandles:
    """Add the table, the FR3 standing on it with the hand on its flange, the 7 arm actuators and a grasp sensor.

    ``spec`` should already hold the stage (:func:`vqace.envs.scene.add_stage`) and no actuators: its actuators are
    then the hand's 11 (joint-table order) followed by ``fr3_joint1..7``. The caller adds its objects (they need
    no actuators). The sensor :data:`GRASP_SENSOR` (``framepos`` of :data:`GRASP_SITE`, world frame) lets costs
    see where the hand is from ``sensordata`` alone.
    """
    top = spec.worldbody.add_body(name=TABLE_NAME, pos=[TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z - TABLE_HALF[2]])
    top.add_geom(
        name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(TABLE_HALF), rgba=[0.55, 0.42, 0.3, 1.0],
        friction=[0.8, 0.005, 0.0001],
    )
    leg_h = (TABLE_TOP_Z - 2 * TABLE_HALF[2]) / 2
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        top.add_geom(
            name=f"table_leg{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.025, 0.025, leg_h],
            pos=[sx * (TABLE_HALF[0] - 0.04), sy * (TABLE_HALF[1] - 0.04), -TABLE_HALF[2] - leg_h],
            rgba=[0.4, 0.3, 0.22, 1.0], contype=0, conaffinity=0,
        )
    arm = fr3.add_fr3(spec.worldbody, pos=(*ARM_BASE_XY, TABLE_TOP_Z))
    mount_hand(spec, arm, hand_spec)
    fr3.add_fr3_actuators(spec)
    spec.add_sensor(
        name=GRASP_SENSOR, type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=GRASP_SITE
    )
    for body in CONTACT_BODIES:
        spec.add_sensor(name=f"{body}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_BODY,
                        objname=body)
    return arm


#: Starts of the IK searches (joint 2, 4, 6, 7; joint 1 turns towards the target, joints 3 and 5 start at 0):
#: elbow up, joint 6 tilting the flange towards the horizontal, four turns of joint 7.
IK_STARTS = tuple(itertools.product((0.4, 1.0, 1.5), (-2.2, -1.4, -0.7), (2.7, 3.5), (-2.4, -0.8, 0.8, 2.4)))


#: Least height (m) above the table top of the arm's joints 2..7 in an IK solution the scripted plans accept.
IK_TABLE_CLEARANCE = 0.06


def arm_table_clearance(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Height (m) of the lowest arm joint origin (links 2..7) above the table top, from ``data``'s kinematics."""
    ids = [model.body(n).id for n in fr3.LINK_NAMES[2:]]
    return float(np.min(data.xpos[ids, 2])) - TABLE_TOP_Z


def grasp_ik(
    model: mujoco.MjModel, data: mujoco.MjData, pos: np.ndarray, rot: np.ndarray, near: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """(7,) arm configuration placing :data:`GRASP_SITE` at ``pos`` (3,) with orientation ``rot`` (3, 3), and the
    pose error.

    A solution is acceptable when it reaches the pose (error < 1e-3) with every arm joint at least
    :data:`IK_TABLE_CLEARANCE` above the table. With ``near`` (7,) the solve starts there and keeps an acceptable
    solution; otherwise (or without ``near``) it searches from :data:`IK_STARTS` and takes, of the acceptable
    solutions, the one nearest ``near`` (without ``near``: the one farthest from the joint limits), else the one
    with the smallest error.
    """
    pos = np.asarray(pos, dtype=np.float64)

    def acceptable(err: float) -> bool:
        return err < 1e-3 and arm_table_clearance(model, data) > IK_TABLE_CLEARANCE

    if near is not None:
        q, err = fr3.solve_ik(model, data, GRASP_SITE, pos, rot, q_init=near)
        if acceptable(err):
            return q, err
    q1 = math.atan2(pos[1] - ARM_BASE_XY[1], pos[0] - ARM_BASE_XY[0])
    best, best_key = None, None
    for q2, q4, q6, q7 in IK_STARTS:
        q, err = fr3.solve_ik(model, data, GRASP_SITE, pos, rot, q_init=np.array([q1, q2, 0.0, q4, 0.0, q6, q7]))
        if near is not None:
            score = float(np.linalg.norm(q - near))
        else:
            score = -float(np.min(np.minimum(q - fr3.JOINT_LOW, fr3.JOINT_HIGH - q)))
        ok = acceptable(err)
        key = (not ok, score if ok else err)
        if best_key is None or key < best_key:
            best, best_key = (q, err), key
    return best


def home_configuration(model: mujoco.MjModel, grasp_pos=HOME_GRASP_POS, yaw: float = 0.0) -> np.ndarray:
    """(7,) arm configuration that holds the grasp site at ``grasp_pos`` in the grasp orientation
    (:func:`top_down_rotation`, fingers along ``yaw``), hand open: of the :func:`grasp_ik` solutions from
    :data:`IK_STARTS`, the one farthest from the joint limits. Deterministic for a given model.
    """
    q, err = grasp_ik(model, mujoco.MjData(model), grasp_pos, top_down_rotation(yaw))
    if err > 1e-3:
        log.warning("home pose IK residual %.2e (hand model too long for the arm?)", err)
    return q


_HOME_CACHE: dict[tuple, np.ndarray] = {}


def _hand_open_ctrl() -> np.ndarray:
    return np.clip(np.zeros(J.NUM_JOINTS), J.CTRL_LOW, J.CTRL_HIGH)


class ArmHandEnv(HandEnv):
    """Base of the arm tasks: table + FR3 + hand (:func:`add_arm_scene`); a subclass adds its objects.

    Action: the hand's 11 targets (joint-table order), then the 7 FR3 joint targets (rad). Observation adds
    ``arm_qpos`` / ``arm_qvel`` (7 each) to the base's keys. Subclasses implement :meth:`build_objects`,
    :meth:`setup_task` and the cost / success / reset hooks of :class:`~vqace.envs.base.HandEnv`.

    Attributes (after construction):
        home_q: (7,) the arm's reset configuration (grasp site top-down above the table, :func:`home_configuration`).
        open_hand: (11,) the hand's open posture (actuator space).
    """

    CAMERA: ClassVar[dict] = CAMERA
    #: Std (rad) of the Gaussian noise added to the arm's home configuration at reset.
    ARM_RESET_NOISE: ClassVar[float] = 0.02

    def build_scene(self, spec: mujoco.MjSpec, hand: mujoco.MjSpec) -> None:
        self.arm_handles = add_arm_scene(spec, hand)
        self.build_objects(spec)

    def build_objects(self, spec: mujoco.MjSpec) -> None:
        """Add the task's objects (free bodies, sites, sensors) to ``spec``."""
        raise NotImplementedError

    def setup_task(self) -> None:
        """Task lookups after compiling (``self.model`` exists); called by :meth:`setup`."""

    def setup(self) -> None:
        self.arm_qadr, self.arm_dadr, self.arm_ctrl_ids = fr3.arm_indices(self.model)
        if not np.array_equal(self.arm_ctrl_ids, np.arange(J.NUM_JOINTS, J.NUM_JOINTS + fr3.NUM_ARM_JOINTS)):
            raise CompatibilityError(f"{self.NAME}: the arm actuators must follow the hand's 11")
        key = (str(self.hand_model_path), HOME_GRASP_POS, GRASP_PITCH, ARM_BASE_XY, HAND_MOUNT_ANGLE)
        if key not in _HOME_CACHE:  # 32 IK solves: once per hand model and process
            _HOME_CACHE[key] = home_configuration(self.model)
        self.home_q = _HOME_CACHE[key].copy()
        self.open_hand = _hand_open_ctrl()
        self.grasp_columns = self.sensor_slice(GRASP_SENSOR)
        self.contact_columns = np.concatenate(
            [np.arange(self.sensor_slice(n).start, self.sensor_slice(n).stop)
             for n in (GRASP_SENSOR, *(f"{b}_pos" for b in CONTACT_BODIES))]
        )
        self.setup_task()

    def home_qpos(self) -> np.ndarray:
        """``qpos`` (nq,): model defaults, hand open, arm at :attr:`home_q`."""
        qpos = self.default_qpos(self.open_hand)
        qpos[self.arm_qadr] = self.home_q
        return qpos

    def home_ctrl(self) -> np.ndarray:
        """``ctrl`` (nu,) holding the home posture."""
        return np.concatenate([self.open_hand, self.home_q])

    def sample_arm(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` reset rows of qpos (n, nq) and ctrl (n, nu): home posture plus small arm noise."""
        qpos = np.repeat(self.home_qpos()[None], n, axis=0)
        noise = self.np_random.normal(0.0, self.ARM_RESET_NOISE, size=(n, fr3.NUM_ARM_JOINTS))
        arm_q = np.clip(self.home_q + noise, fr3.JOINT_LOW, fr3.JOINT_HIGH)
        qpos[:, self.arm_qadr] = arm_q
        ctrl = np.repeat(self.home_ctrl()[None], n, axis=0)
        ctrl[:, self.arm_ctrl_ids] = arm_q
        return qpos, ctrl

    def grasp_pos(self, phys: Physics) -> np.ndarray:
        """World position ``(..., 3)`` of :data:`GRASP_SITE`, from ``sensordata``."""
        return phys.sensordata[..., self.grasp_columns]

    def table_clearance(self, phys: Physics, margin: float = 0.005) -> np.ndarray:
        """``min(0, z - (table top + margin))`` ``(..., 6)`` (m) of the grasp site and the five fingertip bodies
        (:data:`CONTACT_BODIES`): negative where the hand presses into the table."""
        z = phys.sensordata[..., self.contact_columns].reshape(phys.sensordata.shape[:-1] + (-1, 3))[..., 2]
        return np.minimum(0.0, z - (TABLE_TOP_Z + margin))

    def arm_speed(self, phys: Physics) -> np.ndarray:
        """``||qdot_arm||`` ``(...,)`` (rad/s)."""
        return np.linalg.norm(phys.qvel[..., self.arm_dadr], axis=-1)
