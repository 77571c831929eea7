"""Building blocks of the pick-and-place primitive: poses, straight Cartesian lines tracked by IK,
toppra time parametrisation, sampling and limit checks. Robot data comes from ``kinematics``.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, replace

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from pickgraph.plugins.motion.kinematics import (
    ACCELERATION_LIMITS,
    Q_MAX,
    Q_MIN,
    VELOCITY_LIMITS,
    FloatArray,
    IKSettings,
    MotionError,
    ik_batch,
    toward_mid_range,
)
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn

logging.getLogger("toppra").setLevel(logging.WARNING)  # it logs every solve at INFO

# Tracking a line: consecutive waypoints are close, so a warm start converges in a few iterations.
TRACKING_IK = IKSettings(max_iterations=30)
LINE_STEP = 0.02  # m between IK waypoints on a Cartesian line
LINE_ROTATION_STEP = math.radians(10.0)  # rad of yaw between waypoints
POSTURE_GAIN = 0.05  # per waypoint: the elbow drifts back to mid-range along a line, not off to a limit
MAX_JOINT_JUMP = 0.25  # rad between neighbouring waypoints; more means IK switched branch


# --- poses ----------------------------------------------------------------------------------------


def pose_matrix(position: FloatArray, quaternion: FloatArray) -> FloatArray:
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_matrix(quaternion)
    transform[:3, 3] = position
    return transform


def top_down_poses(positions: FloatArray, yaws: FloatArray) -> FloatArray:
    """TCP poses pointing straight down at ``positions`` ``(n, 3)``: ``R = Rz(yaw) · diag(1, -1, -1)``.

    The fingers close along the TCP's y axis, so at the cube's yaw they squeeze two opposite faces.
    """
    cos, sin = np.cos(yaws), np.sin(yaws)
    poses = np.zeros((len(yaws), 4, 4))
    poses[:, 0, 0], poses[:, 0, 1] = cos, sin
    poses[:, 1, 0], poses[:, 1, 1] = sin, -cos
    poses[:, 2, 2] = -1.0
    poses[:, :3, 3] = positions
    poses[:, 3, 3] = 1.0
    return poses


def yaw_of(rotation: FloatArray) -> float:
    return math.atan2(rotation[1, 0], rotation[0, 0])


def cube_yaw(quaternion: FloatArray, max_tilt: float = math.radians(10.0)) -> float:
    """Yaw of a cube resting on a face, in ``[-pi/4, pi/4)``: the cube looks the same every 90°."""
    rotation = quaternion_to_matrix(quaternion)
    up_axis = int(np.argmax(np.abs(rotation[2])))
    if abs(rotation[2, up_axis]) < math.cos(max_tilt):
        raise MotionError("invalid_request", "the cube is tilted; top-down grasps need it resting on a face")
    side = rotation[:, (up_axis + 1) % 3]
    return wrap_quarter_turn(math.atan2(side[1], side[0]))


def line_waypoints(start: FloatArray, end: FloatArray, yaw_start: float, yaw_end: float) -> FloatArray:
    """Top-down TCP poses evenly spaced on the straight line ``start -> end``, yaw interpolated linearly."""
    distance = float(np.linalg.norm(np.asarray(end) - np.asarray(start)))
    count = 1 + max(
        2, math.ceil(distance / LINE_STEP), math.ceil(abs(yaw_end - yaw_start) / LINE_ROTATION_STEP)
    )
    fractions = np.linspace(0.0, 1.0, count)
    positions = np.asarray(start) + fractions[:, None] * (np.asarray(end) - np.asarray(start))
    return top_down_poses(positions, yaw_start + fractions * (yaw_end - yaw_start))


def track_line(q_start: FloatArray, targets: FloatArray) -> FloatArray:
    """Joint waypoints following ``targets`` (base frame, ``(n, 4, 4)``; ``targets[0]`` is at ``q_start``).

    Each waypoint is solved from the previous one, seeded with a linear extrapolation of the last
    two plus a small null-space step towards mid-range, so the joint path stays on one IK branch
    and the redundant elbow does not wander towards a limit. Joint limits are not applied here: the caller
    checks them after choosing the wrist angle. Raises ``MotionError`` if a waypoint does not
    converge or the joints jump (a branch switch the line would not survive).
    """
    path = np.empty((len(targets), 7))
    path[0] = q_start
    for i in range(1, len(targets)):
        seed = path[i - 1] if i == 1 else 2 * path[i - 1] - path[i - 2]
        seed = seed + toward_mid_range(seed, POSTURE_GAIN)
        # Unclamped: a wrist beyond its limit may be undone by a quarter turn, checked afterwards.
        solution, converged = ik_batch(targets[i], seed, TRACKING_IK, respect_limits=False)
        if not converged:
            raise MotionError("unreachable", f"the straight line leaves the reachable workspace at step {i}")
        if np.max(np.abs(solution - path[i - 1])) > MAX_JOINT_JUMP:
            raise MotionError("unreachable", "the straight line passes too close to a singularity")
        path[i] = solution
    return path


# --- time parametrisation ------------------------------------------------------------------------


@dataclass(frozen=True)
class TimedSegment:
    """One motion segment that starts and ends at rest.

    The joint path ``q(s)`` is a cubic spline through the waypoints; toppra gives path velocities
    ``ṡ`` on a grid with constant ``s̈`` between grid points, so ``q̇ = q'(s) ṡ`` and
    ``q̈ = q''(s) ṡ² + q'(s) s̈``. ``stretch > 1`` plays the segment slower:
    ``q(t / k)``, ``q̇ / k``, ``q̈ / k²``; ``reverse`` plays it backwards.
    """

    name: str
    path: toppra.SplineInterpolator | None  # None: hold ``hold`` for ``duration`` (a dwell)
    hold: FloatArray
    gridpoints: FloatArray
    path_velocities: FloatArray
    grid_times: FloatArray
    path_accelerations: FloatArray
    stretch: float = 1.0
    reverse: bool = False

    @property
    def duration(self) -> float:
        return float(self.grid_times[-1]) * self.stretch

    def evaluate(self, times: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Positions, velocities and accelerations ``(n, 7)`` at times from the segment's start."""
        times = np.asarray(times, dtype=float)
        if self.path is None:
            zeros = np.zeros((len(times), 7))
            return np.broadcast_to(self.hold, (len(times), 7)).copy(), zeros, zeros.copy()
        local = np.clip(times / self.stretch, 0.0, self.grid_times[-1])
        if self.reverse:
            local = self.grid_times[-1] - local
        index = np.clip(
            np.searchsorted(self.grid_times, local, side="right") - 1, 0, len(self.grid_times) - 2
        )
        dt = local - self.grid_times[index]
        s_dd = self.path_accelerations[index]
        s_d = self.path_velocities[index] + s_dd * dt
        s = np.minimum(
            self.gridpoints[index] + self.path_velocities[index] * dt + 0.5 * s_dd * dt**2,
            self.gridpoints[-1],
        )
        dq_ds = self.path(s, 1)
        positions = self.path(s)
        velocities = dq_ds * s_d[:, None]
        accelerations = self.path(s, 2) * (s_d**2)[:, None] + dq_ds * s_dd[:, None]
        if self.reverse:
            velocities = -velocities
        return positions, velocities / self.stretch, accelerations / self.stretch**2

    def stretched(self, factor: float) -> TimedSegment:
        return replace(self, stretch=self.stretch * factor)

    def reversed(self, name: str) -> TimedSegment:
        return replace(self, name=name, reverse=not self.reverse)


def dwell(name: str, q: FloatArray, duration: float) -> TimedSegment:
    empty = np.zeros(0)
    return TimedSegment(
        name, None, np.asarray(q, dtype=float), empty, empty, np.array([0.0, duration]), empty
    )


@functools.lru_cache(maxsize=32)
def _joint_constraints(scale: float) -> list[toppra.constraint.Constraint]:
    """toppra's box constraints at ``scale`` of the limits; cached, as building them formats strings."""
    velocity = scale * VELOCITY_LIMITS
    acceleration = scale * ACCELERATION_LIMITS
    return [
        toppra.constraint.JointVelocityConstraint(np.stack([-velocity, velocity], axis=1)),
        toppra.constraint.JointAccelerationConstraint(np.stack([-acceleration, acceleration], axis=1)),
    ]


def time_parametrize(name: str, waypoints: FloatArray, speed: float, limit_margin: float) -> TimedSegment:
    """Time-optimal timing of the joint path through ``waypoints`` under the Panda's limits.

    toppra (``ParametrizeConstAccel``) runs against ``limit_margin · speed ·`` the velocity and
    acceleration limits: the limits hold on its grid points, and the margin absorbs the small
    overshoot between them. ``check_segment`` then verifies densely.
    """
    steps = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    if steps.sum() < 1e-9:  # already there
        return dwell(name, waypoints[-1], 0.0)
    # Chord-length parameter: the spline's speed in s tracks joint motion, which keeps it tame.
    ss = np.concatenate([[0.0], np.cumsum(steps)])
    keep = np.concatenate([[True], steps > 1e-12])
    path = toppra.SplineInterpolator(ss[keep], waypoints[keep])
    constraints = _joint_constraints(limit_margin * speed)
    gridpoints = np.linspace(0.0, ss[-1], int(np.clip(3 * keep.sum(), 30, 120)))
    algorithm = toppra.algorithm.TOPPRA(
        constraints, path, gridpoints=gridpoints, parametrizer="ParametrizeConstAccel"
    )
    if algorithm.compute_trajectory() is None:
        raise MotionError("limits_exceeded", f"toppra found no timing for the {name} segment")
    grid = np.asarray(algorithm.problem_data.gridpoints, dtype=float)
    path_velocities = np.asarray(algorithm.problem_data.sd_vec, dtype=float)
    path_accelerations = 0.5 * np.diff(path_velocities**2) / np.diff(grid)
    grid_times = np.concatenate(
        [[0.0], np.cumsum(2 * np.diff(grid) / (path_velocities[:-1] + path_velocities[1:]))]
    )
    return TimedSegment(name, path, waypoints[-1], grid, path_velocities, grid_times, path_accelerations)


# --- sampling and checks -------------------------------------------------------------------------


@dataclass(frozen=True)
class LimitReport:
    """Worst observed fractions of the limits; ``ok`` when all are within ``1 + tolerance``."""

    velocity_ratio: float
    acceleration_ratio: float
    position_excess: float  # rad beyond the nearest joint limit (<= 0 inside)
    min_tcp_z: float
    table_z: float
    tolerance: float = 1e-6

    @property
    def ok(self) -> bool:
        return (
            self.velocity_ratio <= 1 + self.tolerance
            and self.acceleration_ratio <= 1 + self.tolerance
            and self.position_excess <= self.tolerance
            and self.min_tcp_z >= self.table_z - self.tolerance
        )


def limit_ratios(velocities: FloatArray, accelerations: FloatArray) -> tuple[float, float]:
    if len(velocities) == 0:
        return 0.0, 0.0
    return (
        float(np.max(np.abs(velocities) / VELOCITY_LIMITS)),
        float(np.max(np.abs(accelerations) / ACCELERATION_LIMITS)),
    )


def check_samples(
    positions: FloatArray,
    velocities: FloatArray,
    accelerations: FloatArray,
    tcp_z: FloatArray,
    table_z: float,
) -> LimitReport:
    velocity_ratio, acceleration_ratio = limit_ratios(velocities, accelerations)
    return LimitReport(
        velocity_ratio=velocity_ratio,
        acceleration_ratio=acceleration_ratio,
        position_excess=float(np.max(np.maximum(Q_MIN - positions, positions - Q_MAX))),
        min_tcp_z=float(np.min(tcp_z)),
        table_z=table_z,
    )


def enforce_limits(segment: TimedSegment, check_rate_hz: float, ceiling: float = 0.995) -> TimedSegment:
    """Slow ``segment`` down, if needed, until ``|q̇|`` and ``|q̈|`` sampled at ``check_rate_hz`` stay
    below ``ceiling`` of the limits: stretching time by ``k`` divides velocity by ``k`` and
    acceleration by ``k²``.
    """
    if segment.path is None:
        return segment
    times = np.arange(0.0, segment.duration, 1.0 / check_rate_hz)
    _, velocities, accelerations = segment.evaluate(np.append(times, segment.duration))
    velocity_ratio, acceleration_ratio = limit_ratios(velocities, accelerations)
    factor = max(velocity_ratio, math.sqrt(acceleration_ratio)) / ceiling
    return segment.stretched(factor) if factor > 1.0 else segment
