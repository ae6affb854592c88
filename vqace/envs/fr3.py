"""A Franka Research 3 (FR3) arm built from its public kinematics: the MjSpec model, its actuators and IK.

The arm is written here from Franka's published numbers, not copied from any model file:

- kinematics: the Denavit-Hartenberg table of Franka's documentation ("Robot and interface specifications",
  https://frankaemika.github.io/docs/control_parameters.html#denavithartenberg-parameters), in Craig's modified
  convention ``T_{i-1,i} = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)``, flange ``d = 0.107`` m after joint 7;
- joint limits and joint torque limits: "Limits for Franka Research 3"
  (https://frankarobotics.github.io/docs/robot_specifications.html);
- rotor (reflected) inertias of the FR3 axes, as MuJoCo ``armature`` (the values Franka gives for FR3, also quoted in
  drake's ``manipulation/models/franka_description/README.md``);
- link masses: the identified Panda values of Gaz et al., "Dynamic identification of the Franka Emika Panda robot"
  (RA-L 2019), which share the FR3's link layout.

Geometry is primitive: a capsule along every DH segment, a cylindrical housing on every joint axis, a base column
and a link-1 riser. Arm geoms do not collide with one another (``contype=2, conaffinity=1``: two arm geoms never
match) but do collide with ordinary geoms (``contype=conaffinity=1``: the table, the objects, the floor). The project
hand uses the same scheme, so arm and hand do not touch each other either; a user hand with ordinary geoms does
touch the arm. The arm bodies compensate their own gravity (``gravcomp=1``), as the FR3's controller does; the hand
and a grasped object are not compensated. Joints are driven by position actuators with the joint-impedance gains of
libfranka's ``joint_impedance_control`` example (:data:`KP`, :data:`KV`), clamped to the FR3 torque limits, so an
action is an absolute joint target inside the FR3 limits.

Frames: body ``fr3_link{i}`` is DH frame ``i``; ``fr3_link0`` is the base (joint 1 turns about its z axis). The site
:data:`FLANGE_SITE` is the flange frame (z: the flange axis, pointing away from the arm).

The hand, the table and the arm tasks' env are in :mod:`vqace.envs.arm`; scripted plans in :mod:`vqace.envs.scripted`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

#: Craig (modified) DH parameters of FR3 joints 1..7: a_i (m), d_i (m), alpha_i (rad) of T_{i-1,i}.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
DH_ALPHA = np.array([0.0, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2])
#: The flange frame sits this far along joint 7's axis (a = 0, alpha = 0).
FLANGE_D = 0.107

NUM_ARM_JOINTS = 7
ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"fr3_joint{i}" for i in range(1, NUM_ARM_JOINTS + 1))
#: Actuators carry the joint names (MuJoCo keeps joint and actuator names apart).
ARM_ACTUATOR_NAMES = ARM_JOINT_NAMES
LINK_NAMES: tuple[str, ...] = tuple(f"fr3_link{i}" for i in range(NUM_ARM_JOINTS + 1))
BASE_BODY = LINK_NAMES[0]
LAST_LINK = LINK_NAMES[-1]
FLANGE_SITE = "fr3_flange"

#: FR3 joint position limits (rad), (7, 2).
JOINT_RANGE = np.array(
    [
        [-2.7437, 2.7437],
        [-1.7837, 1.7837],
        [-2.9007, 2.9007],
        [-3.0421, -0.1518],
        [-2.8065, 2.8065],
        [0.5445, 4.5169],
        [-3.0159, 3.0159],
    ]
)
JOINT_LOW = JOINT_RANGE[:, 0]
JOINT_HIGH = JOINT_RANGE[:, 1]
#: FR3 joint torque limits (N m).
TORQUE_LIMIT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: FR3 reflected rotor inertia per axis (kg m^2), used as joint armature.
ARMATURE = np.array([0.605721456, 0.605721456, 0.462474144, 0.462474144, 0.205544064, 0.205544064, 0.205544064])
#: Link masses (kg) of links 1..7 (identified Panda values, same link layout as FR3).
LINK_MASS = np.array([4.9707, 0.6469, 3.2286, 3.5879, 1.2259, 1.6666, 0.7355])
#: Position-actuator stiffness (N m/rad) and damping (N m s/rad) per joint: the joint-impedance gains of libfranka's
#: ``joint_impedance_control`` example.
KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
KV = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])
#: Extra passive joint damping (N m s/rad): keeps free swinging (e.g. under random targets) tame.
JOINT_DAMPING = np.array([1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5])

#: Franka's own "ready" pose (flange pointing down in front of the base).
READY_Q = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])


#: Link capsule radii (m), links 0..7.
_LINK_RADIUS = (0.07, 0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.04)
_HOUSING_HALF_LENGTH = 0.055
_BASE_COLUMN_HEIGHT = 0.14
_ARM_RGBA = (0.92, 0.92, 0.93, 1.0)
JOINT_RGBA = (0.25, 0.25, 0.28, 1.0)
#: contype/conaffinity of arm geoms: never with each other, always with default (1/1) geoms.
ARM_CONTYPE = 2
ARM_CONAFFINITY = 1


def _quat_rotx(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def _next_joint_in_frame(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and z axis (3,) of DH frame ``i + 1`` expressed in frame ``i`` (i = 0..6)."""
    a, d, alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
    axis = np.array([0.0, -math.sin(alpha), math.cos(alpha)])
    return np.array([a, 0.0, 0.0]) + d * axis, axis


def _segment_mass_split(lengths: list[float], radii: list[float], total: float) -> list[float]:
    vols = [math.pi * r * r * length + 4.0 / 3.0 * math.pi * r**3 for length, r in zip(lengths, radii)]
    s = sum(vols)
    return [total * v / s for v in vols]


@dataclass(frozen=True)
class ArmHandles:
    """Spec elements of the arm that callers attach things to.

    Attributes:
        base: the base body ``fr3_link0`` (fixed to its parent).
        last_link: ``fr3_link7``, which carries the flange site and the hand.
        flange_site: the flange frame site.
    """

    base: mujoco.MjsBody
    last_link: mujoco.MjsBody
    flange_site: mujoco.MjsSite


def add_fr3(parent: mujoco.MjsBody, pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> ArmHandles:
    """Add the FR3 arm (bodies, joints, geoms; no actuators) below ``parent``.

    Args:
        parent: the body the base is fixed to (usually the world body).
        pos: (3,) base position in the parent frame (m).
        quat: (4,) base orientation, wxyz.

    Returns:
        The base, the last link and the flange site.
    """
    base = parent.add_body(name=BASE_BODY, pos=list(pos), quat=list(quat))
    # Base: a column up to joint 1's housing.
    base.add_geom(
        name="fr3_link0_column",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[_LINK_RADIUS[0], _BASE_COLUMN_HEIGHT / 2, 0.0],
        pos=[0.0, 0.0, _BASE_COLUMN_HEIGHT / 2],
        rgba=list(_ARM_RGBA),
        contype=ARM_CONTYPE,
        conaffinity=ARM_CONAFFINITY,
        mass=2.0,
    )
    # Joint ranges are read in degrees when the spec's compiler says so (MjSpec's default).
    to_spec_angle = np.degrees if parent.compiler.degree else (lambda x: x)
    body = base
    for i in range(NUM_ARM_JOINTS):
        origin_in_parent, _ = _next_joint_in_frame(i)
        child = body.add_body(
            name=LINK_NAMES[i + 1],
            pos=origin_in_parent.tolist(),
            quat=_quat_rotx(DH_ALPHA[i]).tolist(),
            gravcomp=1.0,
        )
        child.add_joint(
            name=ARM_JOINT_NAMES[i],
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, 1.0],
            range=to_spec_angle(JOINT_RANGE[i]).tolist(),
            armature=float(ARMATURE[i]),
            damping=float(JOINT_DAMPING[i]),
        )
        _add_link_geoms(child, i + 1)
        body = child
    flange = body.add_site(name=FLANGE_SITE, pos=[0.0, 0.0, FLANGE_D], size=[0.01, 0.0, 0.0], rgba=[1, 0, 0, 0.5])
    return ArmHandles(base=base, last_link=body, flange_site=flange)


def _add_link_geoms(body: mujoco.MjsBody, link: int) -> None:
    """Geoms of link ``link`` (1..7), in its own DH frame: housing of its joint + segment to the next joint."""
    r = _LINK_RADIUS[link]
    kinds: list[tuple[str, dict]] = []
    # Housing around this link's own joint axis (z of this frame).
    kinds.append(
        (
            "housing",
            dict(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, _HOUSING_HALF_LENGTH, 0.0], pos=[0.0, 0.0, 0.0]),
        )
    )
    if link < NUM_ARM_JOINTS:
        end, _ = _next_joint_in_frame(link)
    else:
        end = np.array([0.0, 0.0, FLANGE_D])
    if link == 1:
        # Joint 1 sits DH_D[0] above the base: the riser between the base column and joint 2 turns with joint 1.
        kinds.append(
            (
                "riser",
                dict(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.85 * r, 0.0, 0.0],
                     fromto=[0, 0, -(DH_D[0] - _BASE_COLUMN_HEIGHT), 0, 0, 0]),
            )
        )
    if np.linalg.norm(end) > 1e-9:
        kinds.append(
            (
                "segment",
                dict(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.85 * r, 0.0, 0.0], fromto=[0, 0, 0, *end.tolist()]),
            )
        )
    lengths = [
        2 * _HOUSING_HALF_LENGTH if kind == "housing" else
        float(np.linalg.norm(np.subtract(geom["fromto"][3:], geom["fromto"][:3])))
        for kind, geom in kinds
    ]
    masses = _segment_mass_split(lengths, [r] * len(kinds), float(LINK_MASS[link - 1]))
    for (kind, geom), m in zip(kinds, masses):
        body.add_geom(
            name=f"{LINK_NAMES[link]}_{kind}",
            rgba=list(JOINT_RGBA if kind == "housing" else _ARM_RGBA),
            contype=ARM_CONTYPE,
            conaffinity=ARM_CONAFFINITY,
            mass=m,
            **geom,
        )


def add_fr3_actuators(spec: mujoco.MjSpec) -> None:
    """Add the 7 position actuators (after whatever actuators ``spec`` has: the hand's come first)."""
    for i, name in enumerate(ARM_ACTUATOR_NAMES):
        act = spec.add_actuator(
            name=name,
            target=ARM_JOINT_NAMES[i],
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrlrange=JOINT_RANGE[i].tolist(),
            forcerange=[-float(TORQUE_LIMIT[i]), float(TORQUE_LIMIT[i])],
        )
        act.set_to_position(kp=float(KP[i]), kv=float(KV[i]))
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE


def arm_indices(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos addresses (7,), dof addresses (7,), actuator ids (7,)) of the arm joints in ``model``."""
    jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ARM_JOINT_NAMES]
    aids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ARM_ACTUATOR_NAMES]
    if min(jids) < 0 or min(aids) < 0:
        raise ValueError("model has no FR3 arm (joints/actuators fr3_joint1..7)")
    return model.jnt_qposadr[jids].copy(), model.jnt_dofadr[jids].copy(), np.array(aids)


def solve_ik(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site: str,
    target_pos: np.ndarray,
    target_mat: np.ndarray | None = None,
    q_init: np.ndarray | None = None,
    *,
    damping: float = 1e-3,
    rot_weight: float = 0.3,
    iterations: int = 200,
    tol: float = 1e-4,
) -> tuple[np.ndarray, float]:
    """Bounded least-squares IK of the arm joints for a site pose (kinematics only; ``data.qpos`` is changed).

    Only the 7 arm joints move; every other joint keeps its value in ``data.qpos``. The joint limits are bounds of
    the solve (``scipy.optimize.least_squares``, trust-region reflective, with MuJoCo's site Jacobian), so a pose
    near a limit is not lost to clipping; a small pull towards the start keeps a plan's successive solutions on one
    branch.

    Args:
        model, data: a model with the FR3 arm.
        site: name of the site to place (e.g. the palm centre or the flange).
        target_pos: (3,) world position (m).
        target_mat: (3, 3) world orientation of the site, or None for position only.
        q_init: (7,) start configuration (default: the current arm qpos).
        damping: weight of the pull towards the start configuration (1/rad against the m of the position error).
        rot_weight: weight of the orientation error (rad) against the position error (m).
        iterations: evaluation limit of the solve.
        tol: the solve stops when the weighted pose error norm falls below this (or converges).

    Returns:
        (q (7,), final weighted pose error norm).
    """
    from scipy.optimize import least_squares

    qadr, dadr, _ = arm_indices(model)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        raise ValueError(f"site {site!r} not in the model")
    if q_init is not None:
        data.qpos[qadr] = q_init
    q0 = np.clip(data.qpos[qadr].copy(), JOINT_LOW, JOINT_HIGH)
    target_pos = np.asarray(target_pos, dtype=np.float64)
    tgt = None
    if target_mat is not None:
        tgt = np.zeros(4)
        mujoco.mju_mat2Quat(tgt, np.asarray(target_mat, dtype=np.float64).reshape(-1))
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))

    def pose_error(q: np.ndarray) -> np.ndarray:
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        errs = [data.site_xpos[sid] - target_pos]
        if tgt is not None:
            cur = np.zeros(4)
            mujoco.mju_mat2Quat(cur, data.site_xmat[sid])
            err_r = np.zeros(3)
            mujoco.mju_subQuat(err_r, cur, tgt)  # in the target's frame: rotate it into the world frame
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, tgt)
            errs.append(rot_weight * (mat.reshape(3, 3) @ err_r))
        return np.concatenate(errs)

    def fun(q: np.ndarray) -> np.ndarray:
        return np.concatenate([pose_error(q), damping * (q - q0)])

    def jac(q: np.ndarray) -> np.ndarray:
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
        rows = [jacp[:, dadr]] + ([rot_weight * jacr[:, dadr]] if tgt is not None else [])
        return np.concatenate(rows + [damping * np.eye(len(q))], axis=0)

    lo, hi = JOINT_LOW + 1e-9, JOINT_HIGH - 1e-9
    sol = least_squares(fun, np.clip(q0, lo, hi), jac=jac, bounds=(JOINT_LOW, JOINT_HIGH), method="trf",
                        max_nfev=iterations, xtol=1e-10, ftol=1e-12, gtol=1e-12)
    q = sol.x
    err = float(np.linalg.norm(pose_error(q)))
    mujoco.mj_kinematics(model, data)
    return q.copy(), err
