"""The one joint table of vqace: every stage (data, tokenizer, envs) reads hand facts from here.

Values stored in datasets, produced by the tokenizer and sent to envs live in **actuator space**: the MuJoCo
``ctrl`` of a Faive proto-0 convention hand. For a rolling-contact joint (two same-axis hinges ``X_virt`` + ``X``)
the commanded value is half of the total bend of the finger segment; the real hand's controller takes the total
angle instead (see :data:`TOTAL_ANGLE_FACTOR` and docs/data.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FORMAT_VERSION = 1
CONVENTION = "faive_p0_actuator"


@dataclass(frozen=True)
class Joint:
    """One actuated joint: name (= P0 actuator and joint name), ctrl range (rad), whether it is a rolling joint."""

    name: str
    low: float
    high: float
    rolling: bool
    finger: str


#: The 11 actuated joints in P0's actuator order.
JOINTS: tuple[Joint, ...] = (
    Joint("root2thumb_base", 0.0, 2.27, False, "thumb"),
    Joint("thumb_base2pp", -1.66, 1.05, False, "thumb"),
    Joint("thumb_pp2mp", 0.0, 0.96, True, "thumb"),
    Joint("root2index_pp", 0.0, 0.83, True, "index"),
    Joint("index_pp2mp", 0.0, 0.96, True, "index"),
    Joint("root2middle_pp", 0.0, 0.83, True, "middle"),
    Joint("middle_pp2mp", 0.0, 0.96, True, "middle"),
    Joint("root2ring_pp", 0.0, 0.83, True, "ring"),
    Joint("ring_pp2mp", 0.0, 0.96, True, "ring"),
    Joint("root2pinky_pp", 0.0, 0.83, True, "pinky"),
    Joint("pinky_pp2mp", 0.0, 0.96, True, "pinky"),
)

JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
NUM_JOINTS = len(JOINTS)
CTRL_LOW = np.array([j.low for j in JOINTS], dtype=np.float64)
CTRL_HIGH = np.array([j.high for j in JOINTS], dtype=np.float64)
#: (11, 2) ctrl ranges in actuator order.
CTRL_RANGE = np.stack([CTRL_LOW, CTRL_HIGH], axis=1)

#: Multiply an actuator-space value by this to get the real hand's "total angle" convention.
TOTAL_ANGLE_FACTOR = np.array([2.0 if j.rolling else 1.0 for j in JOINTS], dtype=np.float64)

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")

#: Distal joints follow their finger's pp2mp joint: q_mp2dp = COUPLING * q_pp2mp (each of both hinges).
COUPLING = 0.71
#: distal joint name -> the actuated joint it follows.
COUPLED_JOINTS: dict[str, str] = {f"{f}_mp2dp": f"{f}_pp2mp" for f in FINGERS}
DISTAL_RANGE = (0.0, 0.68)

#: Bodies at the fingertips (P0 names; a user ``--hand-model`` must carry them), in FINGERS order.
FINGERTIP_BODIES: tuple[str, ...] = tuple(f"{f}_fingertip" for f in FINGERS)
#: Sites of the project's own model at the fingertips and the palm centre.
FINGERTIP_SITES: tuple[str, ...] = tuple(f"{f}_tip" for f in FINGERS)
PALM_BODY = "palm"
PALM_SITE = "palm_center"


def virt_joint(name: str) -> str:
    """Name of the second hinge of a rolling-contact joint (P0 convention)."""
    return f"{name}_virt"


def to_total_angle(q: np.ndarray) -> np.ndarray:
    """Actuator space (..., 11) -> the real hand's total-angle convention (..., 11)."""
    return np.asarray(q) * TOTAL_ANGLE_FACTOR


def from_total_angle(q: np.ndarray) -> np.ndarray:
    """The real hand's total-angle convention (..., 11) -> actuator space (..., 11)."""
    return np.asarray(q) / TOTAL_ANGLE_FACTOR


def clip_to_range(q: np.ndarray) -> np.ndarray:
    """Clip actuator-space values (..., 11) to the ctrl ranges."""
    return np.clip(q, CTRL_LOW, CTRL_HIGH)


# The compatibility record and the joint-name check live in vqace.hand.compat (one home for every such check);
# they are re-exported here for the callers that know them by this module.
from vqace.hand.compat import check_joint_names, compat_record  # noqa: E402,F401
