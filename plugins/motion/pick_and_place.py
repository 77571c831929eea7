"""The top-down pick-and-place motion backend: ``MotionRequest`` in, sampled ``JointTrajectory`` out.

``PickAndPlace`` plans for any ``arm.Arm`` (kinematics, limits and the collision model's sphere
cover come from it); ``PandaPickAndPlace`` is the Franka Panda's, entry point ``panda``. The
primitive, in segments:

    pre_grasp      joint-space move to above the cube, at the transfer height
    descend        straight down to the grasp
    close          hold while the fingers squeeze
    lift           straight up to the transfer height
    transfer       straight line at the transfer height to above the goal, turning the wrist
    descend_place  straight down to the goal
    open           hold while the fingers let go
    retreat        straight up to the transfer height

Timing (``timing="toppra"``, the default): the arm stops only where it must, at the grasp, the
release and the end. The approach and the descent are one motion, and so are the lift, the transfer
and the descent onto the goal: their joint path passes through the via points between the
straight lines with each corner rounded (``round_corner``: the TCP leaves the lines ``blend`` before
the corner; the corner is the approach's, the lift's or the descent's, so the transfer stays at its
height), and TOPP-RA times each motion within the arm's velocity and acceleration limits, its jerk
bounded as ``timing`` says. A rounded motion that does not keep clear is planned again with the arm
stopping at the corners (each segment from rest to rest): the motion the candidates' checks saw.
The fingers start closing as the hand arrives: the grasp command comes when the hand is
``grasp_lead`` above the grasp, and the arm holds still until ``grasp_time`` after that command
(the fingers' travel onto the cube at the gripper's speed and a settle, ``gripper.GripperMotion``);
at the release it holds ``release_time``, until the fingers are clear of the placed cube's faces,
and lifts away as they open on.
``timing="double_s"``: every segment from rest to rest with a double-S profile
(``primitive.DoubleS``), the grasp commanded once the hand has stopped. The transfer height puts
the held cube's bottom ``clearance`` above the tallest thing in the scene. Grasps are top-down, the
tool centre point ``grasp_lift`` above the cube's centre so that the fingertips stay clear of the
cube it stands on.

Keeping clear (``keeping_clear``): of the motions the primitive can make (two ways down to the
cube, the wrist angles that grasp it, those that release it at the goal's yaw: ``candidates``; two
transfer heights) the first whose sampled trajectory keeps clear is returned, ranked by joint-limit
margin; when none does, the refusal is ``no_clearance`` and names the cube most in the way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pickgraph.plugins.motion.arm import PANDA, Arm
from pickgraph.plugins.motion.candidates import descent_options, descent_paths, placing_paths
from pickgraph.plugins.motion.clearance import CLEAR, Clearance, held_cube_cover
from pickgraph.plugins.motion.keeping_clear import (
    ClearanceChecks,
    Surroundings,
    less_tight,
    surroundings,
)
from pickgraph.plugins.motion.kinematics import FloatArray, MotionError
from pickgraph.plugins.motion.primitive import cube_yaw
from pickgraph.plugins.motion.schedule import Schedule
from pickgraph.plugins.motion.trajectory import SampledTrajectory
from pickgraph.plugins.motion.via_points import joint_paths
from pickgraph.proto.cell import CellDescription, pose_matrix
from pickgraph.proto.motion import JointTrajectory, MotionRequest, MotionStage, SpeedScales
from pickgraph.proto.plugins import Reach
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

DEFAULT_SPEED = {"descend": 0.7}
"""Speed scales of the plugin where a request gives none: the straight descent onto the cube to
pick at 0.7 of full speed, so that an arm still settling from its joint-space approach meets a
cube seen slightly off without pushing the stack under it (docs/results.md, "#24 motion")."""
TRANSFER_RAISE = 0.06  # m: the second transfer height tried, above the first
RELEASE_DROP = 0.002
"""The held cube is let go this far above its goal: it drops onto the cube below rather than
pressing it down and sideways (docs/results.md, "Motion and cell notes moved from docstrings
(issue 23)")."""
SUPPORT_GAP = 0.004
"""The fingers' sphere cover ends this far above the grasped cube's bottom (the boxes: ~6 mm)."""
TIMINGS = ("toppra", "double_s")
FIXED_GRIPPER_S = 0.3
"""The wait for the fingers to close, and to open, of an arm that states no ``gripper_motion``."""
BLEND_M = 0.03
"""How far before and after a via point (m, along the TCP's path) a TOPP-RA motion leaves the
straight lines: the held cube dips at most this much below the transfer height, within this much
of the pick and the goal (and the clearance checks see it)."""
GRASP_LEAD_M = 0.002
"""The fingers start closing with the hand this far above the grasp: their tips are then 14 mm
below the top of a 2 cm cube, the fingers still 6 mm from its faces (and the TCP within the 8 mm
of the cube's centre that ``pickgraph plugin check`` asks of it at the grasp command)."""


def fingertip_reach(arm: Arm, finger_width: float) -> float:
    """How far below the tool centre point (along its z axis) the fingers' sphere cover reaches,
    the fingers ``finger_width`` apart (the Panda's: 9.5 mm)."""
    frames = arm.link_frames(arm.ready, finger_width)
    to_tcp = np.linalg.inv(arm.forward_kinematics(arm.ready))
    reach = -math.inf
    for link, local, radii, _ in arm.cover.by_link:
        if link in arm.finger_links:
            centres = local @ frames[link, :3, :3].T + frames[link, :3, 3]
            below = centres @ to_tcp[:3, :3].T + to_tcp[:3, 3]
            reach = max(reach, float((below[:, 2] + radii).max()))
    return reach


class PickAndPlace:
    """Plans top-down pick-and-place motions for an arm with a parallel gripper (``arm``: the
    Franka Panda with its hand by default; ``PandaPickAndPlace`` is the Panda's plugin).

    Options (all keyword, as the plugin registry passes them): ``cell``, a cell description whose
    table height and cube edge are used (else ``table_z`` world height of the table top and
    ``cube_size`` edge, m), ``clearance`` (m) between the held cube and the tallest
    obstacle during transfer, ``keep_clear`` (m) between the arm and every other cube,
    ``support_clearance`` (m) between the arm and the cubes under the pick and the goal,
    ``sample_rate_hz`` of the returned trajectory, ``open_width`` and ``grasp_force`` of the
    gripper, ``gripper_time`` (s) from a grasp command until the arm lifts, and held still while
    the fingers open (None: as the arm's ``gripper_motion`` takes, see ``grasp_time``, else
    ``FIXED_GRIPPER_S``), ``limit_margin`` the fraction of the joint limits the timing aims at,
    ``speed`` default scales, ``timing`` (``toppra`` or ``double_s``, see the module's docstring),
    ``blend`` (m) how far before and after each via point the TOPP-RA motions leave the straight
    lines (0: stop at every via point), ``grasp_lead`` (m) how high above the grasp the hand is when
    the fingers start closing (0: once it has stopped).
    """

    def __init__(
        self,
        table_z: float = TABLE_Z_M,
        cube_size: float = CUBE_EDGE_M,
        clearance: float = 0.03,
        keep_clear: float = 0.01,
        support_clearance: float = 0.0015,
        sample_rate_hz: float = 250.0,
        open_width: float | None = None,
        grasp_force: float = 20.0,
        gripper_time: float | None = None,
        limit_margin: float = 0.98,
        speed: SpeedScales | dict[str, float] | None = None,
        cell: CellDescription | None = None,
        timing: str = "toppra",
        blend: float = BLEND_M,
        grasp_lead: float = GRASP_LEAD_M,
        arm: Arm = PANDA,
    ) -> None:
        self.arm = arm
        if timing not in TIMINGS:
            raise ValueError(f"timing must be one of {', '.join(TIMINGS)}, got {timing!r}")
        if cell is not None:
            table_z, cube_size = cell.table_z_m, cell.cube_edge_m
        self.table_z = table_z
        self.cube_size = cube_size
        self.clearance = clearance
        self.keep_clear = keep_clear
        self.support_clearance = support_clearance
        self.sample_rate_hz = sample_rate_hz
        # 6 mm to spare on each side: wider fingers reach into the neighbouring stacks.
        open_width = cube_size + 0.012 if open_width is None else open_width
        widest = arm.gripper_max_width
        if not cube_size < open_width <= widest:
            raise ValueError(f"open_width must be in ({cube_size}, {widest}] m, got {open_width}")
        self.open_width = open_width
        self.grasp_force = grasp_force
        fingers = arm.gripper_motion if gripper_time is None else None
        fixed = FIXED_GRIPPER_S if gripper_time is None else gripper_time
        self.grasp_time = fixed if fingers is None else fingers.grasp_time(open_width, cube_size)
        """Seconds from the grasp command until the arm lifts the cube."""
        self.release_time = fixed if fingers is None else fingers.release_time()
        """Seconds the arm holds still at the release, from the open command."""
        self.limit_margin = limit_margin
        self.speed = SpeedScales.model_validate(speed or DEFAULT_SPEED)
        self.timing = timing
        self.blend = float(blend)
        self.grasp_lead = float(grasp_lead)
        # The fingers may swing down as they close (a linkage): the lower of open and on the cube.
        reach = max(fingertip_reach(arm, open_width), fingertip_reach(arm, cube_size))
        self.grasp_lift = max(0.0, reach + SUPPORT_GAP - cube_size / 2)
        """How far above the cube's centre the tool centre point grasps it."""
        self._checks = ClearanceChecks(
            arm, open_width, held_cube_cover(cube_size, self.grasp_lift, arm.hand, arm.tcp_in_hand)
        )
        self._schedule = Schedule(
            arm,
            timing,
            limit_margin,
            self.grasp_time,
            self.release_time,
            fingers,
            self.grasp_lead,
            open_width,
            cube_size,
            grasp_force,
            sample_rate_hz,
            table_z,
        )

    def can_reach(
        self, position: Sequence[float], orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
    ) -> Reach:
        """``ReachCheck``: whether ``plan`` could pick a cube at this pose if nothing else were in
        the way (the robot's base at the world origin, as in a request without ``base_pose``).

        The checks ``plan`` makes before its clearance checks, with its codes and its IK: the cube
        is above the table top and rests on a face, and the pose above it at the lowest transfer
        height (``clearance`` over the cube itself), with the straight descent onto it, is reached
        within the joint limits from the ready pose turned towards it, at some wrist angle.
        """
        pick = np.asarray(position, dtype=float)
        try:
            self._above_the_table("pick", pick)
            yaw = cube_yaw(np.asarray(orientation, dtype=float))
            grasp = pick + np.array([0.0, 0.0, self.grasp_lift])
            lowest = pick[2] + self.cube_size + self.clearance + self.grasp_lift  # _safe_height, alone
            above = np.array([grasp[0], grasp[1], lowest])
            descent_options(self.arm, self.arm.ready.copy(), above, grasp, yaw, np.eye(4), np.eye(4))
        except MotionError as refusal:
            return Reach(ok=False, code=refusal.code, reason=refusal.message)
        return Reach(ok=True)

    def plan(self, request: MotionRequest) -> JointTrajectory:
        """The whole pick-and-place as a ``JointTrajectory``; raises ``MotionError`` to refuse."""
        return self.plan_samples(request).to_message()

    def plan_samples(self, request: MotionRequest) -> SampledTrajectory:
        """``plan`` without the conversion to lists: the same trajectory as numpy arrays."""
        q_start = self._start_configuration(request.joint_positions)
        speed = request.speed or self.speed
        self._schedule.timed_cache.clear()
        base = pose_matrix(request.base_pose)
        to_base = np.linalg.inv(base)
        pick = np.asarray(request.pick.position)
        place = np.asarray(request.place.position)
        for name, position in (("pick", pick), ("place", place)):
            self._above_the_table(name, position)
        pick_yaw = cube_yaw(np.asarray(request.pick.orientation))
        place_yaw = cube_yaw(np.asarray(request.place.orientation))
        around = surroundings(
            request, pick, place, place_yaw, self.cube_size, self.keep_clear, self.support_clearance
        )
        lift = np.array([0.0, 0.0, self.grasp_lift])
        grasp, release = pick + lift, place + lift + np.array([0.0, 0.0, RELEASE_DROP])

        tightest: tuple[Clearance, str] | None = None  # the least bad clearance failure
        refusals: list[MotionError] = []
        picked = False  # some approach and descent onto the cube was clear: a refusal is at the place
        for transfer_z in (self._safe_height(request), self._safe_height(request) + TRANSFER_RAISE):
            above_pick = np.array([grasp[0], grasp[1], transfer_z])
            above_place = np.array([release[0], release[1], transfer_z])
            try:
                descents = descent_paths(
                    self.arm, q_start, above_pick, grasp, pick_yaw, transfer_z, base, to_base
                )
            except MotionError as refusal:
                refusal.stage = "pick"
                refusals.append(refusal)
                continue
            # Each candidate's approach, descent (and the lift that retraces it).
            approaches = [(np.stack([q_start, descend[0]]), descend) for descend in descents]
            for (_, descend), blocked in self._checks.ranked(approaches, around, placing=False):
                if not blocked.ok:
                    if not picked:
                        tightest = less_tight(tightest, blocked, around.names)
                    continue
                if not picked:  # from here on only failures at the place count
                    picked, tightest = True, None
                    refusals = [r for r in refusals if r.stage != "pick"]
                try:
                    placings = list(
                        placing_paths(
                            self.arm, descend, above_pick, above_place, release, place_yaw, base, to_base
                        )
                    )
                except MotionError as refusal:
                    refusal.stage = "place"
                    refusals.append(refusal)
                    continue
                # The retreat retraces the descent onto the goal, beside the placed cube (in ``arm``).
                for (transfer, descend_place), blocked in self._checks.ranked(placings, around, placing=True):
                    if blocked.ok:
                        samples, blocked = self._timed_clear(
                            q_start,
                            (descend, transfer, descend_place),
                            speed,
                            request.gripper_width,
                            base,
                            around,
                        )
                        if samples is not None:
                            return samples
                    tightest = less_tight(tightest, blocked, around.names)
        stage: MotionStage = "place" if picked else "pick"
        if tightest is not None:
            clearance, name = tightest
            raise MotionError(
                "no_clearance",
                f"every motion tried passes {1e3 * -clearance.margin:.1f} mm too close to {name} "
                f"(the {clearance.link}) at the {stage}",
                entity=name,
                stage=stage,
            )
        refusals[0].stage = refusals[0].stage or stage
        raise refusals[0]

    # --- steps --------------------------------------------------------------------------------

    def _start_configuration(self, joint_positions: list[float]) -> FloatArray:
        dof = len(self.arm.joint_names)
        if len(joint_positions) != dof:
            raise MotionError(
                "invalid_request",
                f"the {self.arm.name} has {dof} joints, got {len(joint_positions)} positions",
            )
        q = np.asarray(joint_positions, dtype=float)
        if np.any(q < self.arm.q_min - 1e-6) or np.any(q > self.arm.q_max + 1e-6):
            raise MotionError("joint_limits", "the current joint positions are outside the joint limits")
        return np.clip(q, self.arm.q_min, self.arm.q_max)

    def _above_the_table(self, name: str, position: FloatArray) -> None:
        # A millimetre of slack: cubes settled by a physics engine (or seen) sink a hair.
        if position[2] < self.table_z + self.cube_size / 2 - 1e-3:
            raise MotionError("invalid_request", f"the {name} pose is below the table top")

    def _safe_height(self, request: MotionRequest) -> float:
        """TCP height for moves between cubes: the held cube's bottom ``clearance`` above every top."""
        half = self.cube_size / 2
        tops = [request.pick.position[2] + half, request.place.position[2] - half]
        tops += [obstacle[2] + half for obstacle in request.obstacles]
        if request.clearance_z is not None:
            tops.append(request.clearance_z)
        return max(tops) + half + self.clearance + self.grasp_lift

    def _timed_clear(
        self,
        q_start: FloatArray,
        lines: tuple[FloatArray, FloatArray, FloatArray],
        speed: SpeedScales,
        gripper_width: float,
        base: FloatArray,
        around: Surroundings,
    ) -> tuple[SampledTrajectory | None, Clearance]:
        """The sampled trajectory along the descent, transfer and descent onto the goal (``lines``),
        if it keeps clear, else None and its clearance. With TOPP-RA timing the corners are rounded
        first; that path is checked before it is timed (the rounding is all that changed), and if
        it does not keep clear the arm stops at the corners: the motion the checks before saw."""
        variants = (True, False) if self.timing == "toppra" and self.blend > 0 else (False,)
        clearance = CLEAR
        for rounded in variants:
            motions = joint_paths(self.arm, self.blend, q_start, *lines, speed, base, rounded)
            if rounded:
                clearance = self._checks.motions_clearance(motions, around)
                if not clearance.ok:
                    continue
            try:
                segments, lead = self._schedule.pieces(q_start, motions, *lines, speed, gripper_width, base)
            except RuntimeError:  # toppra failed on a rounded motion: stop at its corners instead
                continue
            samples = self._schedule.sample(segments, base, lead)
            clearance = self._checks.sampled_clearance(samples, around)
            if clearance.ok:
                return samples, clearance
        return None, clearance
