"""The Panda pick-and-place motion backend: ``MotionRequest`` in, sampled ``JointTrajectory`` out.

The primitive, in segments that each start and end at rest:

    pre_grasp      joint-space move to above the cube, at the safe height
    descend        straight down to the grasp (slow)
    close          hold while the fingers squeeze
    lift           straight up to the safe height (slow)
    transfer       straight line at the safe height to above the goal, turning the wrist
    descend_place  straight down to the goal (slow)
    open           hold while the fingers let go
    retreat        straight up to the safe height (slow)

The safe height puts the held cube's bottom ``clearance`` above the tallest thing in the scene.
Grasps are top-down. A cube looks the same every 90° about z, so of the four wrist angles that
grasp it (and of those that put it down at the goal's yaw) the one farthest from a joint limit
is used: the TCP sits on joint 7's axis, so turning joint 7 by a quarter turn gives another exact
IK solution of the same line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pickgraph.plugins.motion.kinematics import (
    GRIPPER_MAX_WIDTH,
    JOINT_NAMES,
    Q_MAX,
    Q_MIN,
    READY,
    FloatArray,
    MotionError,
    forward_kinematics,
    solve_ik,
)
from pickgraph.plugins.motion.primitive import (
    LimitReport,
    TimedSegment,
    check_samples,
    cube_yaw,
    dwell,
    enforce_limits,
    line_waypoints,
    pose_matrix,
    time_parametrize,
    top_down_poses,
    track_line,
    yaw_of,
)
from pickgraph.proto.geometry import matrix_to_quaternion
from pickgraph.proto.motion import GripperCommand, JointTrajectory, MotionRequest, Segment, SpeedScales
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

QUARTER_TURN = math.pi / 2
DIP = 0.01  # m the joint-space approach may sink below the lower of its ends


@dataclass(frozen=True)
class SampledTrajectory:
    """A planned motion as arrays (what ``JointTrajectory`` carries as lists)."""

    times: FloatArray  # (n,)
    positions: FloatArray  # (n, 7)
    velocities: FloatArray
    accelerations: FloatArray
    tcp_poses: FloatArray  # (n, 4, 4), world frame
    segments: list[Segment]
    gripper: list[GripperCommand]

    def segment(self, name: str) -> Segment:
        for segment in self.segments:
            if segment.name == name:
                return segment
        raise KeyError(name)

    def to_message(self) -> JointTrajectory:
        return JointTrajectory(
            joint_names=list(JOINT_NAMES),
            times=self.times.tolist(),
            positions=self.positions.tolist(),
            velocities=self.velocities.tolist(),
            accelerations=self.accelerations.tolist(),
            gripper=self.gripper,
            segments=self.segments,
            tcp_positions=[tuple(p) for p in self.tcp_poses[:, :3, 3].tolist()],
            tcp_quaternions=[tuple(q) for q in matrix_to_quaternion(self.tcp_poses[:, :3, :3]).tolist()],
        )


def check_trajectory(trajectory: JointTrajectory, table_z: float = TABLE_Z_M) -> LimitReport:
    """Joint position, velocity and acceleration limits and fingertip height, on every sample."""
    return check_samples(
        np.asarray(trajectory.positions),
        np.asarray(trajectory.velocities),
        np.asarray(trajectory.accelerations),
        np.asarray(trajectory.tcp_positions)[:, 2],
        table_z,
    )


def _best_wrist_shift(path: FloatArray, ramp: FloatArray, quarter_turns: range) -> FloatArray:
    """``path`` with joint 7 turned by ``k · ramp · pi/2`` for the ``k`` that keeps joint 7 farthest
    from its limits (``ramp`` is 1 for a constant turn, 0 -> 1 to blend one in along a line).

    Only joint 7 differs between the candidates, so its margin ranks them; the other joints must be
    within their limits already.
    """
    arm_margin = np.minimum(path[:, :6] - Q_MIN[:6], Q_MAX[:6] - path[:, :6]).min(axis=0)
    if np.any(arm_margin < 0.0):
        joint = int(np.argmin(arm_margin)) + 1
        raise MotionError("joint_limits", f"the straight line needs joint {joint} beyond its limits")
    best_margin, best = -math.inf, path
    for k in quarter_turns:
        wrist = path[:, 6] + k * QUARTER_TURN * ramp
        margin = float(np.minimum(wrist - Q_MIN[6], Q_MAX[6] - wrist).min())
        if margin > best_margin:
            best_margin, best = margin, np.column_stack([path[:, :6], wrist])
    if best_margin < 0.0:
        raise MotionError("joint_limits", "no wrist angle keeps joint 7 within its limits")
    return best


def _nearest_symmetric_yaw(cube: float, reference: float) -> float:
    """The yaw ``cube + k·pi/2`` closest to ``reference``."""
    return cube + round((reference - cube) / QUARTER_TURN) * QUARTER_TURN


class PandaPickAndPlace:
    """Plans top-down pick-and-place motions for a Franka Panda with its hand.

    Options (all keyword, as the plugin registry passes them): ``table_z`` world height of the
    table top, ``cube_size`` edge (m), ``clearance`` (m) between the held cube and the tallest
    obstacle during transfer, ``sample_rate_hz`` of the returned trajectory, ``open_width`` and
    ``grasp_force`` of the gripper, ``gripper_time`` (s) held still while it closes or opens,
    ``limit_margin`` the fraction of the joint limits handed to toppra, ``speed`` default scales.
    """

    joint_names = JOINT_NAMES

    def __init__(
        self,
        table_z: float = TABLE_Z_M,
        cube_size: float = CUBE_EDGE_M,
        clearance: float = 0.05,
        sample_rate_hz: float = 250.0,
        open_width: float | None = None,
        grasp_force: float = 20.0,
        gripper_time: float = 0.5,
        limit_margin: float = 0.98,
        speed: SpeedScales | dict[str, float] | None = None,
    ) -> None:
        self.table_z = table_z
        self.cube_size = cube_size
        self.clearance = clearance
        self.sample_rate_hz = sample_rate_hz
        open_width = 2 * cube_size if open_width is None else open_width
        if not cube_size < open_width <= GRIPPER_MAX_WIDTH:
            raise ValueError(f"open_width must be in ({cube_size}, {GRIPPER_MAX_WIDTH}] m, got {open_width}")
        self.open_width = open_width
        self.grasp_force = grasp_force
        self.gripper_time = gripper_time
        self.limit_margin = limit_margin
        self.speed = SpeedScales.model_validate(speed or {})

    def plan(self, request: MotionRequest) -> JointTrajectory:
        """The whole pick-and-place as a ``JointTrajectory``; raises ``MotionError`` to refuse."""
        return self.plan_samples(request).to_message()

    def plan_samples(self, request: MotionRequest) -> SampledTrajectory:
        """``plan`` without the conversion to lists: the same trajectory as numpy arrays."""
        q_start = self._start_configuration(request.joint_positions)
        speed = request.speed or self.speed
        base = pose_matrix(np.asarray(request.base_pose.position), np.asarray(request.base_pose.orientation))
        to_base = np.linalg.inv(base)
        half = self.cube_size / 2
        pick = np.asarray(request.pick.position)
        place = np.asarray(request.place.position)
        for name, position in (("pick", pick), ("place", place)):
            if position[2] < self.table_z + half - 1e-6:
                raise MotionError("invalid_request", f"the {name} pose is below the table top")
        pick_yaw = cube_yaw(np.asarray(request.pick.orientation))
        place_yaw = cube_yaw(np.asarray(request.place.orientation))

        safe_z = self._safe_height(request)
        above_pick = np.array([pick[0], pick[1], safe_z])
        above_place = np.array([place[0], place[1], safe_z])

        # The arm's redundancy gives more than one way down to the cube; the best one that can also
        # carry it to the goal is used.
        refusals: list[MotionError] = []
        for descend in self._descents(q_start, above_pick, pick, pick_yaw, safe_z, base, to_base):
            try:
                transfer, descend_place = self._placing(
                    descend, above_pick, above_place, place, place_yaw, base, to_base
                )
            except MotionError as refusal:
                refusals.append(refusal)
                continue
            break
        else:
            raise refusals[0]

        segments = self._time_segments(
            q_start, descend, transfer, descend_place, speed, request.gripper_width
        )
        return self._sample(segments, base)

    # --- steps --------------------------------------------------------------------------------

    def _start_configuration(self, joint_positions: list[float]) -> FloatArray:
        if len(joint_positions) != 7:
            raise MotionError(
                "invalid_request", f"the Panda has 7 joints, got {len(joint_positions)} positions"
            )
        q = np.asarray(joint_positions, dtype=float)
        if np.any(q < Q_MIN - 1e-6) or np.any(q > Q_MAX + 1e-6):
            raise MotionError("joint_limits", "the current joint positions are outside the joint limits")
        return np.clip(q, Q_MIN, Q_MAX)

    def _safe_height(self, request: MotionRequest) -> float:
        """TCP height for moves between cubes: the held cube's bottom ``clearance`` above every top."""
        half = self.cube_size / 2
        tops = [request.pick.position[2] + half, request.place.position[2] - half]
        tops += [obstacle[2] + half for obstacle in request.obstacles]
        if request.clearance_z is not None:
            tops.append(request.clearance_z)
        return max(tops) + half + self.clearance

    def _descents(
        self,
        q_start: FloatArray,
        above_pick: FloatArray,
        pick: FloatArray,
        pick_yaw: float,
        safe_z: float,
        base: FloatArray,
        to_base: FloatArray,
    ) -> list[FloatArray]:
        """Joint paths of the descent onto the cube, best first; the first row is where ``pre_grasp`` goes.

        IK above the cube runs from the current configuration and from the ready pose turned towards
        the cube (damped least squares never pulls the redundant elbow back, so over many picks
        seeding only from the current configuration drifts towards the limits). The one with more
        joint margin (wrist excluded, it is chosen afterwards) comes first. The joint-space move to
        each must not dip: it stays above the lower of its two ends, less ``DIP``.
        """
        target_in_base = to_base @ np.append(above_pick, 1.0)
        ready = READY.copy()
        ready[0] = math.atan2(target_in_base[1], target_in_base[0])
        start_tcp = base @ forward_kinematics(q_start)
        candidates: list[tuple[float, FloatArray]] = []
        first_error: MotionError | None = None
        for seed in (q_start, ready):
            yaw = _nearest_symmetric_yaw(pick_yaw, yaw_of((base @ forward_kinematics(seed))[:3, :3]))
            try:
                q_above = solve_ik(to_base @ top_down_poses(above_pick[None], np.array([yaw]))[0], seed)
                descend = track_line(q_above, to_base @ line_waypoints(above_pick, pick, yaw, yaw))
                descend = _best_wrist_shift(descend, np.ones(len(descend)), range(-3, 4))
            except MotionError as error:
                first_error = first_error or error
                continue
            candidates.append((float(np.minimum(descend - Q_MIN, Q_MAX - descend)[:, :6].min()), descend))
        if not candidates:
            assert first_error is not None
            raise first_error
        lowest_allowed = min(start_tcp[2, 3], safe_z) - DIP
        fractions = np.linspace(0.0, 1.0, 50)[:, None]
        descents = []
        for _, descend in sorted(candidates, key=lambda candidate: -candidate[0]):
            approach = base @ forward_kinematics(q_start + fractions * (descend[0] - q_start))
            if approach[:, 2, 3].min() >= lowest_allowed:
                descents.append(descend)
        if descents:
            return descents
        raise MotionError("collision", "every joint-space approach to the cube dips towards the scene")

    @staticmethod
    def _placing(
        descend: FloatArray,
        above_pick: FloatArray,
        above_place: FloatArray,
        place: FloatArray,
        place_yaw: float,
        base: FloatArray,
        to_base: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Joint paths of the transfer and the descent onto the goal, from the top of ``descend``.

        Tracked for the goal yaw nearest the grasp's; the other quarter-turns are blended into the
        wrist along the transfer and the one with the most wrist margin is kept.
        """
        grasp_yaw = yaw_of((base @ forward_kinematics(descend[0]))[:3, :3])
        release_yaw = _nearest_symmetric_yaw(place_yaw, grasp_yaw)
        transfer = track_line(
            descend[0], to_base @ line_waypoints(above_pick, above_place, grasp_yaw, release_yaw)
        )
        descend_place = track_line(
            transfer[-1], to_base @ line_waypoints(above_place, place, release_yaw, release_yaw)
        )
        ramp = np.concatenate([np.linspace(0.0, 1.0, len(transfer)), np.ones(len(descend_place))])
        placing = _best_wrist_shift(np.concatenate([transfer, descend_place]), ramp, range(-2, 3))
        return placing[: len(transfer)], placing[len(transfer) :]

    def _time_segments(
        self,
        q_start: FloatArray,
        descend: FloatArray,
        transfer: FloatArray,
        descend_place: FloatArray,
        speed: SpeedScales,
        gripper_width: float,
    ) -> list[TimedSegment]:
        def timed(name: str, waypoints: FloatArray, scale: float) -> TimedSegment:
            return time_parametrize(name, waypoints, scale, self.limit_margin)

        pre_grasp = timed("pre_grasp", np.stack([q_start, descend[0]]), speed.pre_grasp)
        if gripper_width < self.open_width - 1e-3 and pre_grasp.duration < self.gripper_time:
            # The fingers must be open before they reach the cube.
            pre_grasp = (
                dwell("pre_grasp", q_start, self.gripper_time)
                if pre_grasp.path is None
                else pre_grasp.stretched(self.gripper_time / pre_grasp.duration)
            )
        down = timed("descend", descend, speed.descend)
        # Lifting retraces the descent; time-reversing a time-optimal profile is time-optimal.
        lift = (
            down.reversed("lift") if speed.lift == speed.descend else timed("lift", descend[::-1], speed.lift)
        )
        down_place = timed("descend_place", descend_place, speed.descend_place)
        retreat = (
            down_place.reversed("retreat")
            if speed.retreat == speed.descend_place
            else timed("retreat", descend_place[::-1], speed.retreat)
        )
        segments = [
            pre_grasp,
            down,
            dwell("close", descend[-1], self.gripper_time),
            lift,
            timed("transfer", transfer, speed.transfer),
            down_place,
            dwell("open", descend_place[-1], self.gripper_time),
            retreat,
        ]
        return [enforce_limits(segment, check_rate_hz=1000.0) for segment in segments]

    def _sample(self, segments: list[TimedSegment], base: FloatArray) -> SampledTrajectory:
        starts = np.concatenate([[0.0], np.cumsum([segment.duration for segment in segments])])
        total = float(starts[-1])
        times = np.append(np.arange(0.0, total, 1.0 / self.sample_rate_hz), total)
        # Sample k belongs to the last segment that starts at or before it (empty segments get none).
        owner = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(segments) - 1)
        positions, velocities, accelerations = (np.empty((len(times), 7)) for _ in range(3))
        for index, segment in enumerate(segments):
            mask = owner == index
            if np.any(mask):
                positions[mask], velocities[mask], accelerations[mask] = segment.evaluate(
                    times[mask] - starts[index]
                )
        tcp_poses = base @ forward_kinematics(positions)

        report = check_samples(positions, velocities, accelerations, tcp_poses[:, 2, 3], self.table_z)
        if report.min_tcp_z < self.table_z:
            raise MotionError("collision", f"the fingertips would reach z = {report.min_tcp_z:.3f} m")
        if not report.ok:
            raise MotionError("limits_exceeded", f"the timed trajectory breaks a joint limit: {report}")

        spans = [
            Segment(name=segment.name, t_start=float(starts[i]), t_end=float(starts[i + 1]))
            for i, segment in enumerate(segments)
        ]
        by_name = {span.name: span for span in spans}
        gripper = [
            GripperCommand(t=0.0, width=self.open_width),
            GripperCommand(t=by_name["close"].t_start, width=self.cube_size, force=self.grasp_force),
            GripperCommand(t=by_name["open"].t_start, width=self.open_width),
        ]
        return SampledTrajectory(times, positions, velocities, accelerations, tcp_poses, spans, gripper)
