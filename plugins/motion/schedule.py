"""The timing glue of the pick-and-place primitive: its joint paths timed into pieces (TOPP-RA
motions, or double-S segments) with the gripper's waits between them (``Schedule.pieces``), and
those pieces sampled into a ``SampledTrajectory`` with its segments and gripper commands
(``Schedule.sample``)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pickgraph.plugins.motion.arm import Arm
from pickgraph.plugins.motion.gripper import GripperMotion
from pickgraph.plugins.motion.kinematics import FloatArray, MotionError
from pickgraph.plugins.motion.primitive import (
    TimedSegment,
    check_samples,
    dwell,
    enforce_limits,
    time_parametrize,
)
from pickgraph.plugins.motion.timing import JointPath, time_path
from pickgraph.plugins.motion.trajectory import SampledTrajectory, Timed
from pickgraph.proto.motion import GripperCommand, Segment, SpeedScales

CHECK_RATE_HZ = 1000.0  # where the TOPP-RA timing checks its limits


@dataclass
class Schedule:
    """How a planner times and samples its motions: ``timing`` (``toppra`` or ``double_s``) within
    ``limit_margin`` of ``arm``'s limits, the gripper's waits (``grasp_time`` from the grasp
    command until the lift, ``release_time`` held at the release, ``fingers`` their motion where
    known), the grasp commanded ``grasp_lead`` above the grasp, and the trajectory sampled at
    ``sample_rate_hz`` (its fingertips above ``table_z``; grasp commands to ``cube_size`` with
    ``grasp_force``, opening to ``open_width``)."""

    arm: Arm
    timing: str
    limit_margin: float
    grasp_time: float
    release_time: float
    fingers: GripperMotion | None
    grasp_lead: float
    open_width: float
    cube_size: float
    grasp_force: float
    sample_rate_hz: float
    table_z: float
    timed_cache: dict[tuple[bytes, tuple[tuple[str, float, float], ...]], Timed] = field(default_factory=dict)
    """TOPP-RA motions timed in this ``plan`` (the candidates share their approach and lift)."""

    def pieces(
        self,
        q_start: FloatArray,
        motions: list[list[JointPath | None]],
        descend: FloatArray,
        transfer: FloatArray,
        descend_place: FloatArray,
        speed: SpeedScales,
        gripper_width: float,
        base: FloatArray,
    ) -> tuple[list[Timed], float]:
        """The timed pieces of the motion, in order, and how long before the ``close`` segment the
        grasp command comes (the fingers start closing as the hand arrives)."""
        if self.timing == "double_s":
            return self.double_s_pieces(q_start, descend, transfer, descend_place, speed, gripper_width), 0.0

        def timed(path: JointPath | None, at: FloatArray) -> Timed:
            if path is None:
                return dwell("none", at, 0.0)
            key = (path.spline.c.tobytes(), path.marks)  # the waypoints, in effect
            if key not in self.timed_cache:
                name, _, scale = path.marks[0]
                try:
                    self.timed_cache[key] = time_path(
                        name, path, self.arm.limits, self.limit_margin, CHECK_RATE_HZ
                    )
                except RuntimeError:
                    if len(path.marks) > 1:
                        raise  # a rounded motion: the planner stops at the corners instead
                    # toppra's solver failed on every grid it was given: this one segment from
                    # rest to rest by the double-S, through the same waypoints.
                    segment = time_parametrize(
                        name, path(path.knots), scale, self.limit_margin, self.arm.limits
                    )
                    self.timed_cache[key] = enforce_limits(segment, 1000.0, arm=self.arm)
            return self.timed_cache[key]

        to_grasp = [timed(path, descend[0]) for path in motions[0]]
        carry = [timed(path, transfer[0]) for path in motions[1]]
        away = [timed(path, descend_place[0]) for path in motions[2]]
        before_descent = next(start for name, start, _ in spans(to_grasp) if name == "descend")
        opening = self.opening_time(gripper_width)
        if before_descent < opening:
            # The fingers must be open before the hand goes down to the cube.
            to_grasp.insert(0, dwell("pre_grasp", q_start, opening - before_descent))
        lead = min(self.arrival_lead(to_grasp[-1], base), self.grasp_time)
        segments = [
            *to_grasp,
            dwell("close", descend[-1], self.grasp_time - lead),
            *carry,
            dwell("open", descend_place[-1], self.release_time),
            *away,
        ]
        return segments, lead

    def opening_time(self, gripper_width: float) -> float:
        """How long the fingers take to open from ``gripper_width`` to ``open_width`` (none if they
        are within 1 mm of it; the fixed wait where the fingers' motion is not known)."""
        if gripper_width >= self.open_width - 1e-3:
            return 0.0
        if self.fingers is None:
            return self.grasp_time
        return self.fingers.travel_time(gripper_width, self.open_width)

    def arrival_lead(self, arriving: Timed, base: FloatArray) -> float:
        """How long before ``arriving`` ends its TCP comes within ``grasp_lead`` of where it ends
        (height, world frame), on a 1 kHz grid."""
        if self.grasp_lead <= 0.0 or arriving.duration <= 0.0:
            return 0.0
        times = np.linspace(max(0.0, arriving.duration - 1.0), arriving.duration, 1001)
        heights = (base @ self.arm.forward_kinematics(arriving.evaluate(times)[0]))[:, 2, 3]
        above = np.nonzero(heights > heights[-1] + self.grasp_lead)[0]
        return float(arriving.duration - times[above[-1] + 1]) if len(above) else float(times[-1] - times[0])

    def double_s_pieces(
        self,
        q_start: FloatArray,
        descend: FloatArray,
        transfer: FloatArray,
        descend_place: FloatArray,
        speed: SpeedScales,
        gripper_width: float,
    ) -> list[Timed]:
        """``pieces`` with ``timing="double_s"``: every segment from rest to rest, the grasp
        commanded once the hand has stopped."""

        def timed(name: str, waypoints: FloatArray, scale: float) -> TimedSegment:
            return time_parametrize(name, waypoints, scale, self.limit_margin, self.arm.limits)

        pre_grasp = timed("pre_grasp", np.stack([q_start, descend[0]]), speed.pre_grasp)
        opening = self.opening_time(gripper_width)
        if pre_grasp.duration < opening:
            # The fingers must be open before they reach the cube.
            pre_grasp = (
                dwell("pre_grasp", q_start, opening)
                if pre_grasp.path is None
                else pre_grasp.stretched(opening / pre_grasp.duration)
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
            dwell("close", descend[-1], self.grasp_time),
            lift,
            timed("transfer", transfer, speed.transfer),
            down_place,
            dwell("open", descend_place[-1], self.release_time),
            retreat,
        ]
        return [enforce_limits(segment, check_rate_hz=1000.0, arm=self.arm) for segment in segments]

    def sample(self, segments: list[Timed], base: FloatArray, close_lead: float = 0.0) -> SampledTrajectory:
        """``segments`` played one after another, sampled, with the grasp command ``close_lead``
        before the ``close`` segment; raises ``MotionError`` where the fingertips would go below the
        table or a joint limit is broken."""
        starts = np.concatenate([[0.0], np.cumsum([segment.duration for segment in segments])])
        total = float(starts[-1])
        times = np.append(np.arange(0.0, total, 1.0 / self.sample_rate_hz), total)
        # Sample k belongs to the last segment that starts at or before it (empty segments get none).
        owner = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(segments) - 1)
        dof = len(self.arm.joint_names)
        positions, velocities, accelerations, jerks = (np.empty((len(times), dof)) for _ in range(4))
        for index, segment in enumerate(segments):
            mask = owner == index
            if np.any(mask):
                positions[mask], velocities[mask], accelerations[mask], jerks[mask] = segment.evaluate(
                    times[mask] - starts[index]
                )
        tcp_poses = base @ self.arm.forward_kinematics(positions)

        report = check_samples(
            positions, velocities, accelerations, jerks, tcp_poses[:, 2, 3], self.table_z, self.arm
        )
        if report.min_tcp_z < self.table_z:
            raise MotionError("collision", f"the fingertips would reach z = {report.min_tcp_z:.3f} m")
        if not report.ok:
            raise MotionError("limits_exceeded", f"the timed trajectory breaks a joint limit: {report}")

        spans: list[Segment] = []
        for start, (name, t_start, t_end) in (
            (start, span) for start, segment in zip(starts, segments, strict=False) for span in segment.spans
        ):
            if spans and spans[-1].name == name:  # a wait before a motion is part of its segment
                spans[-1] = Segment(name=name, t_start=spans[-1].t_start, t_end=float(start + t_end))
            else:
                spans.append(Segment(name=name, t_start=float(start + t_start), t_end=float(start + t_end)))
        for earlier, later in itertools.pairwise(spans):  # one clock: no gaps from rounding
            later.t_start = earlier.t_end
        spans[-1].t_end = total
        by_name = {span.name: span for span in spans}
        gripper = [
            GripperCommand(t=0.0, width=self.open_width),
            GripperCommand(
                t=max(0.0, by_name["close"].t_start - close_lead),
                width=self.cube_size,
                force=self.grasp_force,
            ),
            GripperCommand(t=by_name["open"].t_start, width=self.open_width),
        ]
        return SampledTrajectory(
            times,
            positions,
            velocities,
            accelerations,
            jerks,
            tcp_poses,
            spans,
            gripper,
            segments,
            self.arm.joint_names,
        )


def spans(pieces: Sequence[Timed]) -> list[tuple[str, float, float]]:
    """The named segments of consecutive pieces, in the time of the first one's start."""
    out, start = [], 0.0
    for piece in pieces:
        out += [(name, start + t_start, start + t_end) for name, t_start, t_end in piece.spans]
        start += piece.duration
    return out
