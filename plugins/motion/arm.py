"""What the top-down pick-and-place planner needs to know of a robot arm and its gripper.

An ``Arm`` gives the joints (names, position limits, ``Limits`` for the timing, a ready pose), its
gripper's widest opening and (where known) how fast its fingers move, the tool centre point's
forward kinematics and geometric Jacobian (base frame), the frames of the bodies of its collision
model with the sphere cover of ``clearance`` over them, which bodies are fingers, and the body a
grasped cube is held by. Inverse kinematics (damped least squares from a
seed) and the null-space pull towards mid-range are generic here, so any serial arm gets them.

``PANDA`` is the Franka Panda of ``kinematics``; ``plugins.motion.urdf`` builds arms from URDFs.
Conventions: the TCP's z axis points along the fingers (down in a top-down grasp), its y axis is
the fingers' closing direction, and the last joint turns the TCP about its own z axis (so a
quarter turn of it gives another top-down grasp of a cube).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from pickgraph.plugins.motion import kinematics
from pickgraph.plugins.motion.clearance import PANDA_COVER, SphereCover
from pickgraph.plugins.motion.gripper import FRANKA_HAND, GripperMotion
from pickgraph.plugins.motion.kinematics import (
    DEFAULT_IK,
    FloatArray,
    IKSettings,
    MotionError,
    rotation_error,
)
from pickgraph.plugins.motion.limits import Limits


class Arm(Protocol):
    """A serial arm with a two-finger gripper, as the planner uses it (see the module docstring)."""

    name: str
    joint_names: tuple[str, ...]
    q_min: FloatArray
    q_max: FloatArray
    limits: Limits
    ready: FloatArray
    gripper_max_width: float
    gripper_motion: GripperMotion | None
    """How long its fingers take to grasp and let go; None: not known (the planner waits a fixed time)."""
    link_names: tuple[str, ...]
    hand: int
    tcp_in_hand: FloatArray
    finger_links: frozenset[int]
    cover: SphereCover

    def forward_kinematics(self, q: FloatArray) -> FloatArray:
        """TCP poses ``(..., 4, 4)`` in the base frame for joint positions ``(..., dof)``."""
        ...

    def jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """TCP poses ``(..., 4, 4)`` and geometric Jacobians ``(..., 6, dof)``, linear rows first."""
        ...

    def link_frames(self, q: FloatArray, finger_width: float) -> FloatArray:
        """Frames ``(..., len(link_names), 4, 4)`` of the collision bodies, fingers ``finger_width`` apart."""
        ...


class PandaArm:
    """The Franka Panda with its hand: ``kinematics``' model as an ``Arm``."""

    name = "panda"
    joint_names = kinematics.JOINT_NAMES
    q_min = kinematics.Q_MIN
    q_max = kinematics.Q_MAX
    limits = kinematics.LIMITS
    ready = kinematics.READY
    gripper_max_width = kinematics.GRIPPER_MAX_WIDTH
    gripper_motion: GripperMotion | None = FRANKA_HAND
    link_names = kinematics.LINK_NAMES
    hand = kinematics.HAND
    tcp_in_hand = np.array(  # the hand's frame is the TCP's, HAND_TCP_D up its z axis
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, kinematics.HAND_TCP_D],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    finger_links = frozenset(
        k for k, name in enumerate(kinematics.LINK_NAMES) if name.startswith("panda_finger")
    )
    cover = PANDA_COVER

    def forward_kinematics(self, q: FloatArray) -> FloatArray:
        return kinematics.forward_kinematics(q)

    def jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        return kinematics.jacobian(q)

    def link_frames(self, q: FloatArray, finger_width: float) -> FloatArray:
        return kinematics.link_frames(q, finger_width)


PANDA = PandaArm()


# --- inverse kinematics, for any arm --------------------------------------------------------------


def ik_batch(
    arm: Arm,
    target: FloatArray,
    seed: FloatArray,
    settings: IKSettings = DEFAULT_IK,
    respect_limits: bool = True,
) -> tuple[FloatArray, np.ndarray]:
    """``kinematics.ik_batch`` for ``arm``: damped least squares from ``seed`` towards the TCP poses
    ``target`` ``(..., 4, 4)``, the step capped and (``respect_limits``) the joints clamped into
    their limits after each step. Returns the solutions and which rows converged."""
    q = np.array(seed, dtype=float)
    target = np.asarray(target, dtype=float)
    damping = settings.damping**2 * np.eye(6)
    converged = np.zeros(q.shape[:-1], dtype=bool)
    for _ in range(settings.max_iterations):
        tcp, jac = arm.jacobian(q)
        position_error = target[..., :3, 3] - tcp[..., :3, 3]
        orientation_error = rotation_error(target[..., :3, :3], tcp[..., :3, :3])
        converged = (np.linalg.norm(position_error, axis=-1) < settings.position_tolerance) & (
            np.linalg.norm(orientation_error, axis=-1) < settings.orientation_tolerance
        )
        if np.all(converged):
            break
        error = np.concatenate([position_error, orientation_error], axis=-1)
        jjt = jac @ np.swapaxes(jac, -1, -2) + damping
        step = (np.swapaxes(jac, -1, -2) @ np.linalg.solve(jjt, error[..., None]))[..., 0]
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        step = np.where(
            converged[..., None], 0.0, step * np.minimum(1.0, settings.max_step / np.maximum(norm, 1e-12))
        )
        q = q + step
        if respect_limits:
            q = np.clip(q, arm.q_min, arm.q_max)
    return q, converged


def solve_ik(arm: Arm, target: FloatArray, seed: FloatArray, settings: IKSettings = DEFAULT_IK) -> FloatArray:
    """``ik_batch`` that raises ``MotionError`` unless every row converged within the joint limits:
    ``joint_limits`` when it converges only with the limits lifted, else ``unreachable``."""
    q, converged = ik_batch(arm, target, seed, settings)
    if np.all(converged):
        return q
    _, free_converged = ik_batch(arm, target, seed, settings, respect_limits=False)
    if np.all(free_converged | converged):
        raise MotionError("joint_limits", "the pose is reachable only past a joint limit")
    raise MotionError("unreachable", "inverse kinematics did not converge to the pose")


def toward_mid_range(arm: Arm, q: FloatArray, gain: float, damping: float = DEFAULT_IK.damping) -> FloatArray:
    """A joint step ``(I - J⁺J) · gain · (q_mid - q)`` towards the middle of the joint ranges that
    leaves the TCP where it is (to first order); the last joint (the wrist's turn, chosen
    separately) is left alone."""
    _, jac = arm.jacobian(q)
    pseudo_inverse = jac.T @ np.linalg.inv(jac @ jac.T + damping**2 * np.eye(6))
    pull = gain * (0.5 * (arm.q_min + arm.q_max) - q)
    pull[-1] = 0.0
    return (np.eye(len(q)) - pseudo_inverse @ jac) @ pull
