"""A planned pick-and-place as numpy arrays (``SampledTrajectory``) and the limit check of a
``JointTrajectory`` (``check_trajectory``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np

from pickgraph.plugins.motion.arm import PANDA, Arm
from pickgraph.plugins.motion.kinematics import JOINT_NAMES, FloatArray
from pickgraph.plugins.motion.primitive import LimitReport, TimedSegment, check_samples
from pickgraph.plugins.motion.timing import TimedPath
from pickgraph.proto.geometry import matrix_to_quaternion
from pickgraph.proto.motion import GripperCommand, JointTrajectory, Segment
from pickgraph.proto.world import TABLE_Z_M

Timed: TypeAlias = TimedSegment | TimedPath
"""A timed piece of the primitive: a double-S segment or a wait, or a TOPP-RA motion."""


@dataclass(frozen=True)
class SampledTrajectory:
    """A planned motion as arrays (what ``JointTrajectory`` carries as lists)."""

    times: FloatArray  # (n,)
    positions: FloatArray  # (n, dof)
    velocities: FloatArray
    accelerations: FloatArray
    jerks: FloatArray
    tcp_poses: FloatArray  # (n, 4, 4), world frame
    segments: list[Segment]
    gripper: list[GripperCommand]
    pieces: Sequence[Timed] = ()
    """The timed motions and waits it was sampled from, in order (the benchmark's bounds use them)."""
    joint_names: tuple[str, ...] = JOINT_NAMES

    def segment(self, name: str) -> Segment:
        for segment in self.segments:
            if segment.name == name:
                return segment
        raise KeyError(name)

    def during(self, *names: str) -> np.ndarray:
        """Mask of the samples inside the named segments (ends included)."""
        mask = np.zeros(len(self.times), dtype=bool)
        for name in names:
            span = self.segment(name)
            mask |= (self.times >= span.t_start) & (self.times <= span.t_end)
        return mask

    def to_message(self) -> JointTrajectory:
        return JointTrajectory(
            joint_names=list(self.joint_names),
            times=self.times.tolist(),
            positions=self.positions.tolist(),
            velocities=self.velocities.tolist(),
            accelerations=self.accelerations.tolist(),
            jerks=self.jerks.tolist(),
            gripper=self.gripper,
            segments=self.segments,
            tcp_positions=[tuple(p) for p in self.tcp_poses[:, :3, 3].tolist()],
            tcp_quaternions=[tuple(q) for q in matrix_to_quaternion(self.tcp_poses[:, :3, :3]).tolist()],
        )


def check_trajectory(
    trajectory: JointTrajectory, table_z: float = TABLE_Z_M, arm: Arm = PANDA
) -> LimitReport:
    """Joint position, velocity, acceleration and jerk limits (``arm``'s: the Panda's by default)
    and fingertip height, on every sample.

    Without ``jerks`` in the message, jerk is the finite difference of the accelerations.
    """
    accelerations = np.asarray(trajectory.accelerations)
    if trajectory.jerks:
        jerks = np.asarray(trajectory.jerks)
    else:
        jerks = np.diff(accelerations, axis=0) / np.diff(np.asarray(trajectory.times))[:, None]
    return check_samples(
        np.asarray(trajectory.positions),
        np.asarray(trajectory.velocities),
        accelerations,
        jerks,
        np.asarray(trajectory.tcp_positions)[:, 2],
        table_z,
        arm,
    )
