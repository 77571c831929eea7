"""Franka Emika Panda kinematics: the one place that holds the Panda's geometry and limits.

Geometry is Franka's published modified (Craig) DH table. Link ``i`` is reached from link ``i-1`` by

    T_i = RotX(alpha_i) · TransX(a_i) · RotZ(q_i) · TransZ(d_i)

and joint ``i`` turns about the z axis of frame ``i``. The flange sits ``d = 0.107`` m along z of
frame 7; the fingertip (tool centre point, TCP) is ``0.1034`` m further along z, with the hand
rotated -45° about z. All arrays are numpy; forward kinematics is vectorised over any leading
batch shape.

The collision model (``CAPSULES``, ``FINGER_BOXES``) is Franka's published one (franka_description,
``robots/common/franka_arm.xacro`` and ``end_effectors/common/franka_hand.xacro``): one or two
capsules per link in the link's frame, one across the hand, and the fingers' four collision boxes.
The hand's second capsule (radius 2 cm around the finger axis, 3 mm above the fingertips) is left
out: it is Franka's self-collision envelope of the fingers and reaches 17 mm below the fingertips,
so it would swallow the cube a grasped cube stands on; the finger boxes are the fingers' shape.
The SAPIEN cell builds its Panda from these shapes and the planner's clearance check covers them
with spheres (``plugins.motion.clearance``), so both use one model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pickgraph.plugins.motion.limits import Limits
from pickgraph.proto.motion import MotionRefusal

FloatArray = NDArray[np.float64]

JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))

# Modified DH rows (a, d, alpha) for joints 1..7, from Franka's documentation.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])
FLANGE_D = 0.107
HAND_TCP_D = 0.1034
HAND_YAW = -np.pi / 4
FINGER_JOINT_Z = 0.0584
"""Where the finger joints sit along the hand's z axis; each finger slides along the hand's y axis."""
FINGER_TRAVEL = 0.04

# Datasheet limits.
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
VELOCITY_LIMITS = np.array([2.175] * 4 + [2.61] * 3)
ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
JERK_LIMITS = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
"""Franka's documented joint jerk limits, rad/s³."""
LIMITS = Limits(VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS)
"""The three as the timing takes them."""
GRIPPER_MAX_WIDTH = 0.08

LINK_NAMES = (*(f"panda_link{i}" for i in range(8)), "panda_hand", "panda_finger_left", "panda_finger_right")
"""The bodies of the collision model, in the order of ``link_frames``."""
HAND = LINK_NAMES.index("panda_hand")


@dataclass(frozen=True)
class Capsule:
    """A capsule in the frame of ``link``: centre, the axis it lies along, radius and the length of
    its cylinder (franka_description's ``collision_capsule``)."""

    link: str
    centre: tuple[float, float, float]
    axis: str  # "x", "y" or "z" of the link frame
    radius: float
    length: float

    def ends(self) -> tuple[FloatArray, FloatArray]:
        direction = np.eye(3)["xyz".index(self.axis)]
        centre = np.asarray(self.centre)
        return centre - 0.5 * self.length * direction, centre + 0.5 * self.length * direction


@dataclass(frozen=True)
class Box:
    """A box in the frame of ``link``, turned by ``roll`` about the link's x axis."""

    link: str
    centre: tuple[float, float, float]
    half_size: tuple[float, float, float]
    roll: float = 0.0


CAPSULES = (
    Capsule("panda_link0", (-0.075, 0.0, 0.06), "x", 0.06, 0.03),
    Capsule("panda_link1", (0.0, 0.0, -0.1915), "z", 0.06, 0.283),
    Capsule("panda_link2", (0.0, 0.0, 0.0), "z", 0.06, 0.12),
    Capsule("panda_link3", (0.0, 0.0, -0.145), "z", 0.06, 0.15),
    Capsule("panda_link4", (0.0, 0.0, 0.0), "z", 0.06, 0.12),
    Capsule("panda_link5", (0.0, 0.0, -0.26), "z", 0.06, 0.10),
    Capsule("panda_link5", (0.0, 0.08, -0.13), "z", 0.025, 0.14),
    Capsule("panda_link6", (0.0, 0.0, -0.03), "z", 0.05, 0.08),
    Capsule("panda_link7", (0.0, 0.0, 0.01), "z", 0.04, 0.14),
    Capsule("panda_link7", (0.06, 0.0, 0.082), "x", 0.03, 0.01),
    Capsule("panda_hand", (0.0, 0.0, 0.04), "y", 0.04, 0.10),
)

# The left finger's boxes in its own frame (franka_hand.xacro: screw mount, carriage sledge, diagonal
# finger, rubber tip); the right finger is its mirror image across the hand's xz plane.
_LEFT_FINGER = (
    Box("panda_finger_left", (0.0, 0.0185, 0.011), (0.011, 0.0075, 0.010)),
    Box("panda_finger_left", (0.0, 0.0068, 0.0022), (0.011, 0.0044, 0.0019)),
    Box("panda_finger_left", (0.0, 0.0159, 0.02835), (0.00875, 0.0035, 0.01175), np.pi / 6),
    Box("panda_finger_left", (0.0, 0.00758, 0.04525), (0.00875, 0.0076, 0.00925)),
)
FINGER_BOXES = _LEFT_FINGER + tuple(
    Box("panda_finger_right", (x, -y, z), box.half_size, -box.roll)
    for box in _LEFT_FINGER
    for x, y, z in [box.centre]
)
FINGERTIP_BELOW_TCP = FINGER_JOINT_Z + 0.04525 + 0.00925 - HAND_TCP_D
"""How far the rubber tips reach below the tool centre point (9.5 mm)."""


class MotionError(MotionRefusal):
    """A request the Panda cannot carry out (``pickgraph.proto.motion.MotionRefusal``)."""


READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


def _flange_to_tcp() -> FloatArray:
    c, s = np.cos(HAND_YAW), np.sin(HAND_YAW)
    transform = np.eye(4)
    transform[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    transform[2, 3] = HAND_TCP_D
    return transform


FLANGE_TO_TCP = _flange_to_tcp()


def joint_frames(q: FloatArray) -> FloatArray:
    """Frames of links 1..7, the flange and the TCP in the base frame: shape ``(..., 9, 4, 4)``."""
    q = np.asarray(q, dtype=float)
    batch = q.shape[:-1]
    cq, sq = np.cos(q), np.sin(q)
    ca, sa = np.cos(DH_ALPHA), np.sin(DH_ALPHA)
    # RotX(alpha) TransX(a) RotZ(q) TransZ(d), multiplied out.
    links = np.zeros((*batch, 7, 4, 4))
    links[..., 0, 0] = cq
    links[..., 0, 1] = -sq
    links[..., 0, 3] = DH_A
    links[..., 1, 0] = sq * ca
    links[..., 1, 1] = cq * ca
    links[..., 1, 2] = -sa
    links[..., 1, 3] = -sa * DH_D
    links[..., 2, 0] = sq * sa
    links[..., 2, 1] = cq * sa
    links[..., 2, 2] = ca
    links[..., 2, 3] = ca * DH_D
    links[..., 3, 3] = 1.0
    frames = np.empty((*batch, 9, 4, 4))
    current = links[..., 0, :, :]
    frames[..., 0, :, :] = current
    for i in range(1, 7):
        current = current @ links[..., i, :, :]
        frames[..., i, :, :] = current
    flange = current.copy()
    flange[..., :3, 3] += FLANGE_D * current[..., :3, 2]
    frames[..., 7, :, :] = flange
    frames[..., 8, :, :] = flange @ FLANGE_TO_TCP
    return frames


def link_frames(q: FloatArray, finger_width: float) -> FloatArray:
    """Frames of the bodies of ``LINK_NAMES`` in the base frame, ``(..., 11, 4, 4)``, with the
    fingers ``finger_width`` apart."""
    frames = joint_frames(q)
    batch = frames.shape[:-3]
    out = np.empty((*batch, len(LINK_NAMES), 4, 4))
    out[..., 0, :, :] = np.eye(4)
    out[..., 1:8, :, :] = frames[..., :7, :, :]
    hand = frames[..., 8, :, :].copy()
    hand[..., :3, 3] -= HAND_TCP_D * hand[..., :3, 2]
    out[..., HAND, :, :] = hand
    for index, side in ((HAND + 1, 1.0), (HAND + 2, -1.0)):
        finger = hand.copy()
        finger[..., :3, 3] += FINGER_JOINT_Z * hand[..., :3, 2] + side * 0.5 * finger_width * hand[..., :3, 1]
        out[..., index, :, :] = finger
    return out


def forward_kinematics(q: FloatArray) -> FloatArray:
    """TCP pose in the base frame, ``(..., 4, 4)``."""
    return joint_frames(q)[..., 8, :, :]


def jacobian(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The TCP pose ``(..., 4, 4)`` and geometric Jacobian ``(..., 6, 7)`` (linear rows first).

    Column i is ``[z_i × (p_tcp - o_i); z_i]`` with ``z_i``, ``o_i`` the axis and origin of joint i.
    """
    frames = joint_frames(q)
    axes = frames[..., :7, :3, 2]
    origins = frames[..., :7, :3, 3]
    tcp = frames[..., 8, :, :]
    lever = tcp[..., None, :3, 3] - origins
    # The cross product written out: np.cross costs more than the rest of the Jacobian.
    linear = np.stack(
        [
            axes[..., 1] * lever[..., 2] - axes[..., 2] * lever[..., 1],
            axes[..., 2] * lever[..., 0] - axes[..., 0] * lever[..., 2],
            axes[..., 0] * lever[..., 1] - axes[..., 1] * lever[..., 0],
        ],
        axis=-1,
    )
    return tcp, np.concatenate([np.swapaxes(linear, -1, -2), np.swapaxes(axes, -1, -2)], axis=-2)


def rotation_error(target: FloatArray, current: FloatArray) -> FloatArray:
    """Rotation vector ``log(R_target · R_currentᵀ)`` in the base frame, batched ``(..., 3)``."""
    delta = target @ np.swapaxes(current, -1, -2)
    skew = np.stack(
        [
            delta[..., 2, 1] - delta[..., 1, 2],
            delta[..., 0, 2] - delta[..., 2, 0],
            delta[..., 1, 0] - delta[..., 0, 1],
        ],
        axis=-1,
    )
    sin_angle = 0.5 * np.linalg.norm(skew, axis=-1)
    cos_angle = np.clip(0.5 * (np.trace(delta, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    angle = np.arctan2(sin_angle, cos_angle)
    # angle/sin(angle) -> 1 as the angle vanishes; near pi the axis from skew is ill-conditioned, but
    # a Newton step from there only needs a direction that reduces the error.
    scale = np.where(sin_angle > 1e-9, angle / np.maximum(sin_angle, 1e-12), 1.0)
    return 0.5 * skew * scale[..., None]


@dataclass(frozen=True)
class IKSettings:
    position_tolerance: float = 1e-5  # m
    orientation_tolerance: float = 1e-4  # rad
    damping: float = 3e-3  # DLS lambda: bounds the step near singularities
    max_step: float = 0.3  # rad per iteration, keeps Newton inside the basin of the seed
    max_iterations: int = 200


DEFAULT_IK = IKSettings()


def ik_batch(
    target: FloatArray,
    seed: FloatArray,
    settings: IKSettings = DEFAULT_IK,
    respect_limits: bool = True,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Joint positions whose TCP is at ``target`` (``(..., 4, 4)``, base frame), from ``seed``.

    Damped least squares: ``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`` with ``e`` the stacked position and
    rotation-vector errors, the step capped at ``max_step`` and the joints clamped into their limits
    after each step. Starting from the seed keeps the answer on the seed's branch, so a sequence of
    nearby targets gives a continuous joint path. Every row has its own target and seed; returns the
    solutions and which rows converged. (``arm.ik_batch`` for the Panda.)
    """
    from pickgraph.plugins.motion.arm import PANDA
    from pickgraph.plugins.motion.arm import ik_batch as any_arm

    return any_arm(PANDA, target, seed, settings, respect_limits)


def toward_mid_range(q: FloatArray, gain: float, damping: float = DEFAULT_IK.damping) -> FloatArray:
    """A joint step ``(I - J⁺J) · gain · (q_mid - q)`` that moves the arm towards the middle of its
    joint ranges without moving the TCP (to first order); ``J⁺`` is the damped pseudo-inverse.

    The wrist (joint 7) is left alone: a quarter turn of it is chosen separately.
    """
    from pickgraph.plugins.motion.arm import PANDA
    from pickgraph.plugins.motion.arm import toward_mid_range as any_arm

    return any_arm(PANDA, q, gain, damping)


def solve_ik(target: FloatArray, seed: FloatArray, settings: IKSettings = DEFAULT_IK) -> FloatArray:
    """``ik_batch`` that raises ``MotionError`` unless every row converged within the joint limits.

    The code tells "the arm cannot get there" ("unreachable") from "it could, past a joint limit"
    ("joint_limits"): the second converges once the limits are lifted.
    """
    q, converged = ik_batch(target, seed, settings)
    if np.all(converged):
        return q
    _, free_converged = ik_batch(target, seed, settings, respect_limits=False)
    if np.all(free_converged | converged):
        raise MotionError("joint_limits", "the pose is reachable only past a joint limit")
    raise MotionError("unreachable", "inverse kinematics did not converge to the pose")
