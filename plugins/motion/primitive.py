"""Building blocks of the pick-and-place primitive: poses, straight Cartesian lines tracked by IK,
corners between them rounded for motions that pass through without stopping, the double-S
(rest-to-rest, jerk-limited) time parametrisation, sampling and limit checks. Robot data comes from
``kinematics``; TOPP-RA timing is ``timing``'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import CubicSpline

from pickgraph.plugins.motion.arm import PANDA, Arm, ik_batch, toward_mid_range
from pickgraph.plugins.motion.kinematics import FloatArray, IKSettings, MotionError
from pickgraph.plugins.motion.limits import Limits
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn

# Tracking a line: consecutive waypoints are close, so a warm start converges in a few iterations.
TRACKING_IK = IKSettings(max_iterations=30)
LINE_STEP = 0.02  # m between IK waypoints on a Cartesian line
LINE_ROTATION_STEP = math.radians(10.0)  # rad of yaw between waypoints
POSTURE_GAIN = 0.05  # per waypoint: the elbow drifts back to mid-range along a line, not off to a limit
MAX_JOINT_JUMP = 0.25  # rad between neighbouring waypoints; more means IK switched branch


# --- poses ----------------------------------------------------------------------------------------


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


def track_line(q_start: FloatArray, targets: FloatArray, arm: Arm = PANDA) -> FloatArray:
    """Joint waypoints following ``targets`` (base frame, ``(n, 4, 4)``; ``targets[0]`` is at ``q_start``).

    Each waypoint is solved from the previous one, seeded with a linear extrapolation of the last
    two plus a small null-space step towards mid-range, so the joint path stays on one IK branch
    and the redundant elbow does not wander towards a limit. Joint limits are not applied here: the caller
    checks them after choosing the wrist angle. Raises ``MotionError`` if a waypoint does not
    converge or the joints jump (a branch switch the line would not survive).
    """
    path = np.empty((len(targets), len(q_start)))
    path[0] = q_start
    for i in range(1, len(targets)):
        seed = path[i - 1] if i == 1 else 2 * path[i - 1] - path[i - 2]
        seed = seed + toward_mid_range(arm, seed, POSTURE_GAIN)
        # Unclamped: a wrist beyond its limit may be undone by a quarter turn, checked afterwards.
        solution, converged = ik_batch(arm, targets[i], seed, TRACKING_IK, respect_limits=False)
        if not converged:
            raise MotionError("unreachable", f"the straight line leaves the reachable workspace at step {i}")
        if np.max(np.abs(solution - path[i - 1])) > MAX_JOINT_JUMP:
            raise MotionError("unreachable", "the straight line passes too close to a singularity")
        path[i] = solution
    return path


def joint_line(start: FloatArray, end: FloatArray, step: float) -> FloatArray:
    """Waypoints on the straight joint-space line ``start -> end``, at most ``step`` rad apart (a
    spline through them stays on the line away from its ends)."""
    count = max(2, math.ceil(float(np.max(np.abs(np.asarray(end) - np.asarray(start)))) / step) + 1)
    return np.asarray(start) + np.linspace(0.0, 1.0, count)[:, None] * (np.asarray(end) - np.asarray(start))


def _point_along(path: FloatArray, tcp: FloatArray, reach: float) -> tuple[FloatArray, int]:
    """The joint point on ``path`` (which starts at the corner) where its TCP, ``tcp`` ``(n, 3)``,
    has come ``reach`` from the corner along the path (linear between waypoints), and the index of
    the first waypoint beyond it."""
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))])
    index = int(np.clip(np.searchsorted(travelled, reach, side="right"), 1, len(path) - 1))
    fraction = (reach - travelled[index - 1]) / max(travelled[index] - travelled[index - 1], 1e-12)
    return path[index - 1] + min(fraction, 1.0) * (path[index] - path[index - 1]), index


BLEND_POINTS = 8
"""Waypoints inside a rounded corner."""


def round_corner(
    before: FloatArray, after: FloatArray, reach: float, tcp_of: Callable[[FloatArray], FloatArray]
) -> tuple[FloatArray, int, int]:
    """``before`` then ``after`` (joint waypoints; ``before[-1]`` is ``after[0]``, the corner) with the
    corner rounded, so that a C² spline through the result need not stop there.

    The corner is cut from where the TCP is ``reach`` (m, along the path; at most 40% of either
    side) before it to ``reach`` after it, by a quadratic Bézier in joint space whose control point
    is the corner: the TCP leaves each line there and stays near the triangle they span (inside the
    corner, never past it). ``tcp_of`` maps joint positions ``(n, dof)`` to TCP positions ``(n, 3)``.
    Returns the waypoints and the indices where the rounded corner starts and ends.
    """
    tcp_before, tcp_after = tcp_of(before[::-1]), tcp_of(after)
    length = min(
        float(np.linalg.norm(np.diff(tcp_before, axis=0), axis=1).sum()),
        float(np.linalg.norm(np.diff(tcp_after, axis=0), axis=1).sum()),
    )
    reach = min(reach, 0.4 * length)
    start, back = _point_along(before[::-1], tcp_before, reach)
    end, ahead = _point_along(after, tcp_after, reach)
    u = np.linspace(0.0, 1.0, BLEND_POINTS + 2)[:, None]
    corner = (1 - u) ** 2 * start + 2 * u * (1 - u) * after[0] + u**2 * end
    head, tail = before[: len(before) - back], after[ahead:]
    # A waypoint much nearer a corner's end than the corner's own points are to each other makes
    # a short spline interval, where the path's third derivative (a term of the jerk) spikes.
    near = 0.5 * float(np.linalg.norm(np.diff(corner, axis=0), axis=1).mean())
    if len(head) > 1 and np.linalg.norm(head[-1] - start) < near:
        head = head[:-1]
    if len(tail) > 1 and np.linalg.norm(tail[0] - end) < near:
        tail = tail[1:]
    return np.vstack([head, corner, tail]), len(head), len(head) + len(corner) - 1


# --- time parametrisation ------------------------------------------------------------------------


@dataclass(frozen=True)
class DoubleS:
    """A rest-to-rest move of a scalar ``σ`` from 0 to 1 in seven phases of constant jerk
    (+J, 0, -J, 0, -J, 0, +J): jerk, acceleration and velocity are bounded and acceleration is
    continuous, so a joint path played along it has bounded jerk (toppra's constant-acceleration
    profile steps its acceleration: unbounded jerk). The profile is symmetric in time.
    """

    starts: FloatArray  # (8,) phase boundaries in time
    jerks: FloatArray  # (7,)
    states: FloatArray  # (8, 3): σ, σ', σ'' at each boundary

    @property
    def duration(self) -> float:
        return float(self.starts[-1])

    @staticmethod
    def fit(velocity: float, acceleration: float, jerk: float) -> DoubleS:
        """The fastest such move with ``|σ'|``, ``|σ''|``, ``|σ'''|`` within the given limits
        (Biagiotti and Melchiorri's double-S with zero boundary velocities)."""
        saturating = acceleration * acceleration / jerk  # the least peak velocity that reaches it

        def ramp_times(peak: float) -> tuple[float, float]:
            """Jerk-phase and whole-acceleration durations to reach ``peak`` from rest."""
            if peak >= saturating:
                return acceleration / jerk, peak / acceleration + acceleration / jerk
            ramp = math.sqrt(peak / jerk)
            return ramp, 2 * ramp

        peak = velocity
        if peak * ramp_times(peak)[1] > 1.0:  # no room to reach the velocity limit: no cruise
            ratio = acceleration / jerk
            peak = 0.5 * acceleration * (math.sqrt(ratio * ratio + 4.0 / acceleration) - ratio)
            if peak < saturating:
                peak = (jerk / 4.0) ** (1.0 / 3.0)
        ramp, accelerate = ramp_times(peak)
        cruise = max(0.0, 1.0 / peak - accelerate)
        applied = peak / ((accelerate - ramp) * ramp)  # the jerk that reaches ``peak``
        durations = np.array([ramp, accelerate - 2 * ramp, ramp, cruise, ramp, accelerate - 2 * ramp, ramp])
        jerks = applied * np.array([1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0])
        starts = np.concatenate([[0.0], np.cumsum(np.maximum(durations, 0.0))])
        states = np.zeros((8, 3))
        for k in range(7):
            states[k + 1] = _integrate(states[k], jerks[k], starts[k + 1] - starts[k])
        # Rounding leaves the end a hair off 1: scale the whole move (all derivatives scale alike).
        return DoubleS(starts, jerks / states[-1, 0], states / states[-1, 0])

    def evaluate(self, times: FloatArray) -> FloatArray:
        """``σ, σ', σ'', σ'''`` at ``times`` (clipped to the move), shape ``(n, 4)``."""
        t = np.clip(np.asarray(times, dtype=float), 0.0, self.duration)
        phase = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, 6)
        jerk = self.jerks[phase]
        state = _integrate(self.states[phase].T, jerk, t - self.starts[phase])
        return np.column_stack([state, jerk])


def _integrate(state: FloatArray, jerk: FloatArray | float, dt: FloatArray | float) -> FloatArray:
    """``(σ, σ', σ'')`` after ``dt`` at constant ``jerk``; ``state`` is ``(3,)`` or ``(3, n)``."""
    s, v, a = state[0], state[1], state[2]
    return np.stack(
        [s + v * dt + a * dt**2 / 2 + jerk * dt**3 / 6, v + a * dt + jerk * dt**2 / 2, a + jerk * dt],
        axis=-1,
    )


@dataclass(frozen=True)
class TimedSegment:
    """One motion segment that starts and ends at rest.

    The joint path ``q(s)`` is a cubic spline through the waypoints (C², so acceleration is
    continuous), played as ``s = length · σ(t / stretch)`` with ``σ`` a double-S move. So
    ``q̇ = q' ṡ``, ``q̈ = q'' ṡ² + q' s̈``, ``q⃛ = q''' ṡ³ + 3 q'' ṡ s̈ + q' s⃛``; ``stretch = k``
    divides them by ``k``, ``k²``, ``k³``. ``reverse`` plays the segment backwards in time (``|q̈|``
    and ``|q⃛|`` are those of the forward play at the mirrored time, so the limits still hold).
    """

    name: str
    path: CubicSpline | None  # None: hold ``hold`` for ``dwell_time`` (a dwell)
    hold: FloatArray
    length: float
    profile: DoubleS | None
    dwell_time: float = 0.0
    stretch: float = 1.0
    reverse: bool = False

    @property
    def duration(self) -> float:
        return self.dwell_time if self.profile is None else self.profile.duration * self.stretch

    def evaluate(self, times: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Positions, velocities, accelerations and jerks ``(n, dof)`` at times from the segment's start."""
        times = np.asarray(times, dtype=float)
        if self.path is None or self.profile is None:
            zeros = np.zeros((len(times), len(self.hold)))
            hold = np.broadcast_to(self.hold, (len(times), len(self.hold))).copy()
            return hold, zeros, zeros.copy(), zeros.copy()
        local = times / self.stretch
        if self.reverse:
            local = self.profile.duration - local
        sigma = self.length * self.profile.evaluate(local)
        s, s_d, s_dd, s_ddd = sigma[:, 0], sigma[:, 1], sigma[:, 2], sigma[:, 3]
        if self.reverse:  # d/dt of σ(T - t) flips the odd derivatives
            s_d, s_ddd = -s_d, -s_ddd
        d1, d2, d3 = self.path(s, 1), self.path(s, 2), self.path(s, 3)
        velocities = d1 * s_d[:, None]
        accelerations = d2 * (s_d**2)[:, None] + d1 * s_dd[:, None]
        jerks = d3 * (s_d**3)[:, None] + 3 * d2 * (s_d * s_dd)[:, None] + d1 * s_ddd[:, None]
        k = self.stretch
        return self.path(s), velocities / k, accelerations / k**2, jerks / k**3

    @property
    def spans(self) -> list[tuple[str, float, float]]:
        """The one named segment this is: ``(name, 0, duration)``."""
        return [(self.name, 0.0, self.duration)]

    def stretched(self, factor: float) -> TimedSegment:
        return replace(self, stretch=self.stretch * factor)

    def reversed(self, name: str) -> TimedSegment:
        return replace(self, name=name, reverse=not self.reverse)


def dwell(name: str, q: FloatArray, duration: float) -> TimedSegment:
    return TimedSegment(name, None, np.asarray(q, dtype=float), 0.0, None, dwell_time=duration)


PROFILE_GRID = 200
"""Points along a path (and in time) where its derivatives are sampled to fit the profile."""


def time_parametrize(
    name: str, waypoints: FloatArray, speed: float, limit_margin: float, joint_limits: Limits = PANDA.limits
) -> TimedSegment:
    """Jerk-limited timing of the joint path through ``waypoints`` under ``limit_margin`` of the
    velocity, acceleration and jerk limits (the Panda's by default), played ``1 / speed`` times slower.

    The double-S's limits in path length are the tightest joint's ``limit / |q'(s)|`` along the
    path; the curvature terms (``q'' ṡ²`` and the like) are then measured on the played profile and
    each limit lowered by the fraction its quantity overshot, at most twice. ``enforce_limits``
    verifies densely afterwards and stretches what is still over.
    """
    steps = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    if steps.sum() < 1e-9:  # already there
        return dwell(name, waypoints[-1], 0.0)
    # Chord-length parameter: the spline's speed in s tracks joint motion, which keeps it tame.
    keep = np.concatenate([[True], steps > 1e-12])
    ss = np.concatenate([[0.0], np.cumsum(steps)])[keep]
    points = waypoints[keep]
    # Natural end conditions: with two points the spline is the straight joint-space line.
    path = CubicSpline(ss, points, bc_type="natural")
    length = float(ss[-1])
    # ``speed`` plays the segment 1/speed times slower: velocity, acceleration and jerk scale by it,
    # its square and its cube.
    scales = limit_margin * np.array([speed, speed**2, speed**3])[:, None]
    limits = scales * np.stack([joint_limits.velocity, joint_limits.acceleration, joint_limits.jerk])
    slope = np.abs(path(np.linspace(0.0, length, PROFILE_GRID), 1)).max(axis=0)  # (7,)
    bounds = (limits / np.maximum(slope, 1e-9)).min(axis=1) / length  # in σ per second^k
    segment = TimedSegment(name, path, points[-1], length, DoubleS.fit(*bounds))
    for _ in range(2):
        ratios = np.array(_limit_use(segment, limits))
        if ratios.max() <= 1.0:
            break
        bounds = bounds / np.maximum(ratios, 1.0)
        segment = replace(segment, profile=DoubleS.fit(*bounds))
    return segment


def _limit_use(segment: TimedSegment, limits: FloatArray) -> tuple[float, float, float]:
    """Worst ``|q̇|``, ``|q̈|``, ``|q⃛|`` as fractions of ``limits`` (rows), on a grid in time."""
    times = np.linspace(0.0, segment.duration, PROFILE_GRID)
    _, velocities, accelerations, jerks = segment.evaluate(times)
    return (
        float(np.max(np.abs(velocities) / limits[0])),
        float(np.max(np.abs(accelerations) / limits[1])),
        float(np.max(np.abs(jerks) / limits[2])),
    )


# --- sampling and checks -------------------------------------------------------------------------


@dataclass(frozen=True)
class LimitReport:
    """Worst observed fractions of the limits; ``ok`` when all are within ``1 + tolerance``."""

    velocity_ratio: float
    acceleration_ratio: float
    jerk_ratio: float
    position_excess: float  # rad beyond the nearest joint limit (<= 0 inside)
    min_tcp_z: float
    table_z: float
    tolerance: float = 1e-6

    @property
    def ok(self) -> bool:
        return (
            max(self.velocity_ratio, self.acceleration_ratio, self.jerk_ratio) <= 1 + self.tolerance
            and self.position_excess <= self.tolerance
            and self.min_tcp_z >= self.table_z - self.tolerance
        )


def limit_ratios(
    velocities: FloatArray, accelerations: FloatArray, jerks: FloatArray, arm: Arm = PANDA
) -> tuple[float, float, float]:
    if len(velocities) == 0:
        return 0.0, 0.0, 0.0
    return (
        float(np.max(np.abs(velocities) / arm.limits.velocity)),
        float(np.max(np.abs(accelerations) / arm.limits.acceleration)),
        float(np.max(np.abs(jerks) / arm.limits.jerk)) if len(jerks) else 0.0,
    )


def check_samples(
    positions: FloatArray,
    velocities: FloatArray,
    accelerations: FloatArray,
    jerks: FloatArray,
    tcp_z: FloatArray,
    table_z: float,
    arm: Arm = PANDA,
) -> LimitReport:
    velocity_ratio, acceleration_ratio, jerk_ratio = limit_ratios(velocities, accelerations, jerks, arm)
    return LimitReport(
        velocity_ratio=velocity_ratio,
        acceleration_ratio=acceleration_ratio,
        jerk_ratio=jerk_ratio,
        position_excess=float(np.max(np.maximum(arm.q_min - positions, positions - arm.q_max))),
        min_tcp_z=float(np.min(tcp_z)),
        table_z=table_z,
    )


def enforce_limits(
    segment: TimedSegment, check_rate_hz: float, ceiling: float = 0.995, arm: Arm = PANDA
) -> TimedSegment:
    """Slow ``segment`` down, if needed, until ``|q̇|``, ``|q̈|`` and ``|q⃛|`` sampled at
    ``check_rate_hz`` stay below ``ceiling`` of the limits: stretching time by ``k`` divides them by
    ``k``, ``k²`` and ``k³``.
    """
    if segment.path is None:
        return segment
    times = np.arange(0.0, segment.duration, 1.0 / check_rate_hz)
    _, velocities, accelerations, jerks = segment.evaluate(np.append(times, segment.duration))
    velocity_ratio, acceleration_ratio, jerk_ratio = limit_ratios(velocities, accelerations, jerks, arm)
    factor = max(velocity_ratio, math.sqrt(acceleration_ratio), jerk_ratio ** (1 / 3)) / ceiling
    return segment.stretched(factor) if factor > 1.0 else segment
