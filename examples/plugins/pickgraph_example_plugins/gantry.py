"""A motion plugin for a Cartesian gantry: entry point ``gantry`` of ``pickgraph.motion``.

The robot: three prismatic joints ``x``, ``y``, ``z`` over the table, carrying a gripper that
points straight down. The joint positions *are* the fingertip position in the world frame, so
there is no inverse kinematics; the gripper has no wrist, so a cube keeps its yaw.

The motion: rise to the transfer height, fly above the cube, descend, close, lift, fly above the
place, descend, open, retreat. Each straight move is timed with a trapezoidal velocity profile
(accelerate at ``max_acceleration``, cruise at ``max_speed``, brake) and starts and ends at rest.

Template: to adapt it to your robot, change the joint names, the travel (``__init__``) and the
waypoints (``plan``); keep the refusals (``MotionRefusal`` with a stable code) for what your robot
cannot do, and let every other exception mean a bug.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import TILT_TOL_DEG
from pickgraph.proto.motion import (
    GripperCommand,
    JointTrajectory,
    MotionRefusal,
    MotionRequest,
    MotionStage,
    Segment,
)
from pickgraph.proto.plugins import Reach

JOINT_NAMES = ("x", "y", "z")
DOWN = (0.0, 1.0, 0.0, 0.0)
"""The fingertip's orientation: a half turn about x, so the gripper's z axis points down."""
FINGER_THICKNESS_M = 0.01
"""How far a finger reaches past the opened jaw (the hand's room, ``StatesHandRoom``)."""


class GantryPickAndPlace:
    """Plans top-down pick-and-place motions for a three-axis gantry.

    Options (keywords, as ``--motion-option`` or the registry gives them): ``cell`` (the cell
    description: table, cube edge; given by pickgraph), ``height_m`` (the z travel above the table
    top), ``max_speed`` (m/s) and ``max_acceleration`` (m/s²) of every axis together,
    ``clearance`` (m) between the held cube's bottom and the tallest cube on the way,
    ``sample_rate_hz``, ``gripper_time`` (s held still while the fingers close or open),
    ``grasp_force`` (N).

    Capabilities: ``StatesHandRoom`` (``stack_room_m``, ``footprint_radius_m``) and ``ReachCheck``
    (``can_reach``). Refusals: ``invalid_request`` (not three joints, or a start outside the
    travel), ``unreachable`` (a cube outside the travel, tilted, or a transfer above it).
    """

    def __init__(
        self,
        cell: CellDescription | None = None,
        height_m: float = 0.45,
        max_speed: float = 0.5,
        max_acceleration: float = 2.0,
        clearance: float = 0.02,
        sample_rate_hz: float = 100.0,
        gripper_time: float = 0.3,
        grasp_force: float = 20.0,
    ) -> None:
        # A wrong option is a ValueError: the registry names it (e.g. ``--motion-option max_speed=-1``).
        for name, value in (("height_m", height_m), ("max_speed", max_speed)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if not max_acceleration > 0 or not sample_rate_hz > 0:
            raise ValueError("max_acceleration and sample_rate_hz must be positive")
        self.cell = cell or CellDescription.default()
        self.edge = self.cell.cube_edge_m
        # CHANGE: your robot's travel. This one covers the whole table top.
        table = self.cell.table_z_m
        self.travel = np.array([self.cell.table_x_m, self.cell.table_y_m, (table, table + height_m)])
        self.max_speed = max_speed
        self.max_acceleration = max_acceleration
        self.clearance = clearance
        self.sample_rate_hz = sample_rate_hz
        self.gripper_time = gripper_time
        self.grasp_force = grasp_force
        self.open_width = self.edge + 0.012  # 6 mm to spare on each side of the cube

    # --- capabilities (optional Protocols of pickgraph.proto.plugins) -------------------------

    @property
    def footprint_radius_m(self) -> float:
        """How far from a cube's centre the open fingers reach (table plane)."""
        return self.open_width / 2 + FINGER_THICKNESS_M

    @property
    def stack_room_m(self) -> float:
        """The least distance between two stack centres at which the fingers reach down between
        them: the fingers' reach and the neighbour's half-diagonal, with 5 mm to spare."""
        return self.footprint_radius_m + self.edge / math.sqrt(2) + 0.005

    def can_reach(
        self, position: Sequence[float], orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
    ) -> Reach:
        """Whether a cube at this pose could be picked in the empty cell."""
        try:
            self._check_cube("pick", np.asarray(position, dtype=float), orientation)
            self._check_height("pick", float(position[2]) + self.edge + self.clearance)
        except MotionRefusal as refusal:
            return Reach(ok=False, code=refusal.code, reason=refusal.message)
        return Reach(ok=True)

    # --- the contract: plan ----------------------------------------------------------------------

    def plan(self, request: MotionRequest) -> JointTrajectory:
        """The pick-and-place as a sampled trajectory, or ``MotionRefusal``."""
        start = np.asarray(request.joint_positions, dtype=float)
        if start.shape != (3,):
            raise MotionRefusal(
                "invalid_request", f"the gantry has joints {JOINT_NAMES}; got {len(start)} joint positions"
            )
        if not self._inside(start, 1e-6):
            raise MotionRefusal(
                "invalid_request", f"the start {start.round(3).tolist()} is outside the travel"
            )
        pick, place = np.asarray(request.pick.position), np.asarray(request.place.position)
        self._check_cube("pick", pick, request.pick.orientation)
        self._check_cube("place", place, request.place.orientation)
        # The held cube's bottom flies `clearance` above the tallest cube (and above `clearance_z`).
        tops = [pick[2], place[2], *(o[2] for o in request.obstacles)]
        floor = max(max(tops) + self.edge / 2, request.clearance_z or -math.inf)
        transfer = floor + self.clearance + self.edge / 2  # the fingertip holds the cube's centre
        self._check_height("place", transfer)
        high = max(transfer, start[2])

        def at(point: np.ndarray, z: float) -> np.ndarray:
            return np.array([point[0], point[1], z])

        # CHANGE: your robot's waypoints. (name, from, to); equal ends: a dwell of gripper_time.
        moves = [
            ("rise", start, at(start, high)),
            ("pre_grasp", at(start, high), at(pick, high)),
            ("descend", at(pick, high), pick),
            ("close", pick, pick),
            ("lift", pick, at(pick, transfer)),
            ("transfer", at(pick, transfer), at(place, transfer)),
            ("descend_place", at(place, transfer), place),
            ("open", place, place),
            ("retreat", place, at(place, transfer)),
        ]
        return self._sampled(moves)

    # --- helpers ---------------------------------------------------------------------------------

    def _inside(self, point: np.ndarray, tolerance: float = 0.0) -> bool:
        return bool(
            np.all(point >= self.travel[:, 0] - tolerance) and np.all(point <= self.travel[:, 1] + tolerance)
        )

    def _check_cube(self, stage: MotionStage, centre: np.ndarray, orientation: Sequence[float]) -> None:
        """Refuse a cube the fingers cannot take from above: outside the travel, or tilted."""
        if not self._inside(centre) or centre[2] < self.travel[2, 0] + self.edge / 2 - 1e-3:
            where = ", ".join(f"{v:.3f}" for v in centre)
            raise MotionRefusal(
                "unreachable", f"the {stage} ({where}) is outside the gantry's travel", stage=stage
            )
        up = quaternion_to_matrix(np.asarray(orientation, dtype=float))[:, 2]
        if np.max(np.abs(up)) < math.cos(math.radians(TILT_TOL_DEG)):  # no face points up
            raise MotionRefusal("unreachable", f"the cube at the {stage} is tilted", stage=stage)

    def _check_height(self, stage: MotionStage, z: float) -> None:
        if z > self.travel[2, 1]:
            message = (
                f"the transfer at z = {z:.3f} m is above the gantry's travel ({self.travel[2, 1]:.3f} m)"
            )
            raise MotionRefusal("unreachable", message, stage=stage)

    def _profile(self, distance: float) -> float:
        """The duration of a trapezoidal move over ``distance`` (a triangle when it is short)."""
        v, a = self.max_speed, self.max_acceleration
        if distance >= v * v / a:
            return distance / v + v / a
        return 2.0 * math.sqrt(distance / a)

    def _along(self, distance: float, duration: float, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Distance, speed and acceleration along a trapezoidal move at times ``t``."""
        a = self.max_acceleration
        ramp = min(self.max_speed / a, duration / 2)  # time spent accelerating
        peak = a * ramp
        t = np.clip(t, 0.0, duration)
        down = np.maximum(t - (duration - ramp), 0.0)  # time spent braking so far
        up = np.minimum(t, ramp)
        s = 0.5 * a * up**2 + peak * np.maximum(np.minimum(t, duration - ramp) - ramp, 0.0)
        s = s + peak * down - 0.5 * a * down**2
        speed = a * up - a * down
        accel = np.where(t < ramp, a, np.where(t > duration - ramp, -a, 0.0))
        return np.minimum(s, distance), speed, accel

    def _sampled(self, moves: list[tuple[str, np.ndarray, np.ndarray]]) -> JointTrajectory:
        spans: list[tuple[str, float, float, np.ndarray, np.ndarray]] = []
        t = 0.0
        for name, a, b in moves:
            length = float(np.linalg.norm(b - a))
            if name in ("close", "open"):
                duration = self.gripper_time
            elif length < 1e-9:
                continue  # e.g. no rise when the start is high enough
            else:
                duration = self._profile(length)
            spans.append((name, t, t + duration, a, b))
            t += duration
        times = np.append(np.arange(0.0, t, 1.0 / self.sample_rate_hz), t)
        positions, velocities, accelerations = (np.zeros((len(times), 3)) for _ in range(3))
        for k, (_, t0, t1, a, b) in enumerate(spans):
            last = k == len(spans) - 1
            mask = (times >= t0) & ((times <= t1) if last else (times < t1))
            length = float(np.linalg.norm(b - a))
            if length < 1e-9:
                positions[mask] = a
                continue
            s, speed, accel = self._along(length, t1 - t0, times[mask] - t0)
            direction = (b - a) / length
            positions[mask] = a + s[:, None] * direction
            velocities[mask] = speed[:, None] * direction
            accelerations[mask] = accel[:, None] * direction
        starts = {name: t0 for name, t0, _, _, _ in spans}
        return JointTrajectory(
            joint_names=list(JOINT_NAMES),
            times=times.tolist(),
            positions=positions.tolist(),
            velocities=velocities.tolist(),
            accelerations=accelerations.tolist(),
            gripper=[
                GripperCommand(t=0.0, width=self.open_width),
                GripperCommand(t=starts["close"], width=self.edge, force=self.grasp_force),
                GripperCommand(t=starts["open"], width=self.open_width),
            ],
            segments=[Segment(name=name, t_start=t0, t_end=t1) for name, t0, t1, _, _ in spans],
            tcp_positions=[(p[0], p[1], p[2]) for p in positions.tolist()],  # the joints are the fingertip
            tcp_quaternions=[DOWN] * len(times),
        )
