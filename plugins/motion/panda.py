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

Keeping clear: the arm, hand and fingers (``kinematics``' collision model) and the held cube keep
``keep_clear`` from every cube but the picked one, through the whole motion; only the cubes under
the pick and under the goal (which the held cube stands on, and beside which the fingers reach
down) get ``support_clearance`` from the arm, and none from the held cube; on the lift, neither do
the cubes wholly below the held cube's bottom (lifted straight up, it only moves away from them:
a cube dropped beside a stack does not pin the stack's top). Of the motions the
primitive can make (two ways down to the cube, the wrist angles that grasp it, those that release
it at the goal's yaw, two transfer heights) the first whose sampled trajectory keeps clear is
returned, ranked by joint-limit margin; when none does, the refusal is ``no_clearance`` and names
the cube most in the way. A cube looks the same every 90° about z and the TCP sits on the last
joint's axis (the Panda's 7th), so a quarter turn of it gives another exact IK solution of the
same line.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from pickgraph.plugins.motion.arm import PANDA, Arm, solve_ik
from pickgraph.plugins.motion.clearance import (
    CLEAR,
    Clearance,
    Cubes,
    SphereCover,
    densify,
    held_cube_cover,
    pieces_clearance,
)
from pickgraph.plugins.motion.kinematics import (
    CAPSULES,
    FINGER_BOXES,
    JOINT_NAMES,
    FloatArray,
    MotionError,
)
from pickgraph.plugins.motion.primitive import (
    LimitReport,
    TimedSegment,
    check_samples,
    cube_yaw,
    dwell,
    enforce_limits,
    joint_line,
    line_waypoints,
    round_corner,
    time_parametrize,
    top_down_poses,
    track_line,
    yaw_of,
)
from pickgraph.plugins.motion.timing import JointPath, TimedPath, time_path
from pickgraph.proto.cell import CellDescription, pose_matrix
from pickgraph.proto.geometry import matrix_to_quaternion, quaternion_to_matrix
from pickgraph.proto.motion import (
    GripperCommand,
    JointTrajectory,
    MotionRequest,
    MotionStage,
    Segment,
    SpeedScales,
)
from pickgraph.proto.plugins import Reach
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

Timed: TypeAlias = TimedSegment | TimedPath
"""A timed piece of the primitive: a double-S segment or a wait, or a TOPP-RA motion."""
QUARTER_TURN = math.pi / 2
DIP = 0.01  # m the joint-space approach may sink below the lower of its ends
COARSE_STEP = 0.02  # rad between joint samples of a first clearance check of a candidate path
CHECK_STEP = 0.004  # rad between them when the first check failed
CHECK_MARGIN = 0.0005
"""The fingers and the held cube are planned clear by this much more than ``keep_clear`` (m), so
that an independent check of the played trajectory on samples of their surfaces
(tests/clearance_check.py, 1 kHz, 1 mm grid, which understates distances by up to 0.7 mm) finds
them clear too. The capsules (hand and links) get none: the planner's distance to a capsule is
exact. Why these values: docs/results.md, "#24 motion"."""
DEFAULT_SPEED = {"descend": 0.7}
"""Speed scales of the plugin where a request gives none: the straight descent onto the cube to
pick at 0.7 of full speed, so that an arm still settling from its joint-space approach meets a
cube seen slightly off without pushing the stack under it (docs/results.md, "#24 motion")."""
TRANSFER_RAISE = 0.06  # m: the second transfer height tried, above the first
RELEASE_DROP = 0.002
"""The held cube is let go this far above its goal: it drops onto the cube below rather than
pressing it down and sideways (pressed, a support slid 3.7 mm in the SAPIEN cell)."""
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
APPROACH_STEP = 0.05  # rad between waypoints of the joint-space approach
CHECK_RATE_HZ = 1000.0  # where the TOPP-RA timing checks its limits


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


def _wrist_shifts(
    path: FloatArray, ramp: FloatArray, quarter_turns: range, arm: Arm = PANDA
) -> list[FloatArray]:
    """``path`` with the last joint (the Panda's 7) turned by ``k · ramp · pi/2``, for every ``k``
    that keeps it within its limits, the one farthest from them first (``ramp`` is 1 for a constant
    turn, 0 -> 1 to blend one in along a line).

    Only the last joint differs between the candidates, so its margin ranks them; the other joints
    must be within their limits already.
    """
    low, high = arm.q_min, arm.q_max
    arm_margin = np.minimum(path[:, :-1] - low[:-1], high[:-1] - path[:, :-1]).min(axis=0)
    if np.any(arm_margin < 0.0):
        joint = int(np.argmin(arm_margin)) + 1
        raise MotionError("joint_limits", f"the straight line needs joint {joint} beyond its limits")
    ranked = []
    for k in quarter_turns:
        wrist = path[:, -1] + k * QUARTER_TURN * ramp
        margin = float(np.minimum(wrist - low[-1], high[-1] - wrist).min())
        if margin >= 0.0:
            ranked.append((margin, np.column_stack([path[:, :-1], wrist])))
    if not ranked:
        raise MotionError("joint_limits", f"no wrist angle keeps joint {len(low)} within its limits")
    return [candidate for _, candidate in sorted(ranked, key=lambda pair: -pair[0])]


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


def _nearest_symmetric_yaw(cube: float, reference: float) -> float:
    """The yaw ``cube + k·pi/2`` closest to ``reference``."""
    return cube + round((reference - cube) / QUARTER_TURN) * QUARTER_TURN


@dataclass(frozen=True)
class _Surroundings:
    """The cubes a motion keeps clear of: ``arm`` with the arm's required clearances, ``placed``
    the same and the placed cube (after the release), ``held`` for the held cube (the columns under
    the pick and the goal left out), ``lifted`` for it on the lift (also the cubes wholly below it
    at the pick); ``names`` of ``placed``'s cubes. ``held_index`` and ``lifted_index`` give each
    of their cubes' index in ``arm``."""

    arm: Cubes
    placed: Cubes
    held: Cubes
    lifted: Cubes
    held_index: np.ndarray
    lifted_index: np.ndarray
    names: list[str]

    def named_as_arm(self, clearance: Clearance, lifting: bool) -> Clearance:
        """A clearance of ``lifted`` (``lifting``) or ``held`` with its cube numbered as in ``arm``."""
        if clearance.cube < 0:
            return clearance
        index = self.lifted_index if lifting else self.held_index
        return dataclasses.replace(clearance, cube=int(index[clearance.cube]))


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
        self._fingers = fingers
        self.limit_margin = limit_margin
        self.speed = SpeedScales.model_validate(speed or DEFAULT_SPEED)
        self.timing = timing
        self.blend = float(blend)
        self.grasp_lead = float(grasp_lead)
        # The fingers may swing down as they close (a linkage): the lower of open and on the cube.
        reach = max(fingertip_reach(arm, open_width), fingertip_reach(arm, cube_size))
        self.grasp_lift = max(0.0, reach + SUPPORT_GAP - cube_size / 2)
        """How far above the cube's centre the tool centre point grasps it."""
        self._held = held_cube_cover(cube_size, self.grasp_lift, arm.hand, arm.tcp_in_hand)
        self._timed_cache: dict[tuple[bytes, tuple[tuple[str, float, float], ...]], Timed] = {}
        """TOPP-RA motions timed in this ``plan`` (the candidates share their approach and lift)."""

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
            self._descent_options(self.arm.ready.copy(), above, grasp, yaw, np.eye(4), np.eye(4))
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
        self._timed_cache.clear()
        base = pose_matrix(request.base_pose)
        to_base = np.linalg.inv(base)
        pick = np.asarray(request.pick.position)
        place = np.asarray(request.place.position)
        for name, position in (("pick", pick), ("place", place)):
            self._above_the_table(name, position)
        pick_yaw = cube_yaw(np.asarray(request.pick.orientation))
        place_yaw = cube_yaw(np.asarray(request.place.orientation))
        around = self._surroundings(request, pick, place, place_yaw)
        lift = np.array([0.0, 0.0, self.grasp_lift])
        grasp, release = pick + lift, place + lift + np.array([0.0, 0.0, RELEASE_DROP])

        tightest: tuple[Clearance, str] | None = None  # the least bad clearance failure
        refusals: list[MotionError] = []
        picked = False  # some approach and descent onto the cube was clear: a refusal is at the place
        for transfer_z in (self._safe_height(request), self._safe_height(request) + TRANSFER_RAISE):
            above_pick = np.array([grasp[0], grasp[1], transfer_z])
            above_place = np.array([release[0], release[1], transfer_z])
            try:
                descents = self._descents(q_start, above_pick, grasp, pick_yaw, transfer_z, base, to_base)
            except MotionError as refusal:
                refusal.stage = "pick"
                refusals.append(refusal)
                continue
            # Each candidate's approach, descent (and the lift that retraces it).
            approaches = [(np.stack([q_start, descend[0]]), descend) for descend in descents]
            for (_, descend), blocked in self._ranked(approaches, around, placing=False):
                if not blocked.ok:
                    if not picked:
                        tightest = _less_tight(tightest, blocked, around.names)
                    continue
                if not picked:  # from here on only failures at the place count
                    picked, tightest = True, None
                    refusals = [r for r in refusals if r.stage != "pick"]
                try:
                    placings = list(
                        self._placings(descend, above_pick, above_place, release, place_yaw, base, to_base)
                    )
                except MotionError as refusal:
                    refusal.stage = "place"
                    refusals.append(refusal)
                    continue
                # The retreat retraces the descent onto the goal, beside the placed cube (in ``arm``).
                for (transfer, descend_place), blocked in self._ranked(placings, around, placing=True):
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
                    tightest = _less_tight(tightest, blocked, around.names)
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

    # --- what to keep clear of ---------------------------------------------------------------

    def _surroundings(
        self, request: MotionRequest, pick: FloatArray, place: FloatArray, place_yaw: float
    ) -> _Surroundings:
        """The obstacles as cubes, less the picked one (and with the placed cube, for after the
        release): the columns under the pick and the goal, and the placed cube, get
        ``support_clearance`` from the arm and none from the held cube."""
        centres = np.asarray(request.obstacles, dtype=float).reshape(-1, 3)
        yaws = np.full(len(centres), np.nan)
        for k, quaternion in enumerate(request.obstacle_orientations):
            rotation = quaternion_to_matrix(np.asarray(quaternion))
            if abs(rotation[2, 2]) > math.cos(math.radians(10.0)):  # resting on a face: yaw known
                yaws[k] = yaw_of(rotation)
        names = list(request.obstacle_ids) or [
            "the cube at ({:.3f}, {:.3f}, {:.3f})".format(*centre) for centre in centres
        ]
        half = self.cube_size / 2
        keep = np.linalg.norm(centres - pick, axis=1) >= half  # the picked cube is no obstacle
        centres, yaws = centres[keep], yaws[keep]
        names = [name for name, kept in zip(names, keep, strict=True) if kept] + ["the cube just placed"]

        def under(spot: FloatArray) -> np.ndarray:
            return (np.linalg.norm(centres[:, :2] - spot[:2], axis=1) < half) & (centres[:, 2] < spot[2])

        support = under(pick) | under(place)
        # A millimetre of slack, as for the table: settled cubes sink a hair.
        below = centres[:, 2] + half <= pick[2] - half + 1e-3
        required = np.where(support, self.support_clearance, self.keep_clear)
        arm = Cubes(centres, yaws, self.cube_size, required)
        placed = Cubes(
            np.vstack([centres, place]),
            np.append(yaws, place_yaw),
            self.cube_size,
            np.append(required, self.support_clearance),
        )
        held, lifted = ~support, ~support & ~below

        def only(mask: np.ndarray) -> Cubes:
            return Cubes(centres[mask], yaws[mask], self.cube_size, required[mask])

        return _Surroundings(
            arm, placed, only(held), only(lifted), np.nonzero(held)[0], np.nonzero(lifted)[0], names
        )

    def _clearances(
        self, candidates: list[list[FloatArray]], cubes: Cubes, held: SphereCover | None
    ) -> list[Clearance]:
        """The worst clearance of each candidate (a list of joint paths, densified to ``CHECK_STEP``),
        all checked at once; ``held``: of the held cube alone. The fingers count as open: closed,
        they are inside the held cube's place."""
        out = self._clearances_at(candidates, cubes, held, COARSE_STEP)
        # A coarse check pads each sample by the motion to its neighbours: re-check what it failed.
        failed = [k for k, clearance in enumerate(out) if not clearance.ok]
        if failed:
            finer = self._clearances_at([candidates[k] for k in failed], cubes, held, CHECK_STEP)
            for k, clearance in zip(failed, finer, strict=True):
                out[k] = clearance
        return out

    def _held_clearances(
        self, candidates: list[list[FloatArray]], around: _Surroundings, lifting: bool
    ) -> list[Clearance]:
        """``_clearances`` of the held cube (on the lift: ``lifting``), its cubes numbered as in
        ``around.arm``."""
        cubes = around.lifted if lifting else around.held
        return [around.named_as_arm(c, lifting) for c in self._clearances(candidates, cubes, self._held)]

    def _clearances_at(
        self, candidates: list[list[FloatArray]], cubes: Cubes, held: SphereCover | None, step: float
    ) -> list[Clearance]:
        pieces = [densify(path, step) for paths in candidates for path in paths]
        results = pieces_clearance(
            pieces, cubes, self.open_width, held, held is None, CHECK_MARGIN, robot=self.arm
        )
        out, k = [], 0
        for paths in candidates:
            out.append(
                min(results[k : k + len(paths)], key=lambda clearance: clearance.margin, default=CLEAR)
            )
            k += len(paths)
        return out

    def _ranked(
        self, candidates: list[tuple[FloatArray, FloatArray]], around: _Surroundings, placing: bool
    ) -> Iterator[tuple[tuple[FloatArray, FloatArray], Clearance]]:
        """Each candidate (two joint paths, in order) with its worst clearance: of the arm on both
        (the second of a ``placing`` beside the placed cube: the retreat retraces it), and of the
        held cube on the descent (the lift retraces it) or on both paths of a placing. The first
        candidate is checked alone (it is the best ranked, and usually clear); the rest together,
        in one pass through numpy. The first placing is not checked here at all: the check of the
        sampled trajectory, which every plan gets, is the same check, and the first is usually clear."""
        if placing and candidates:
            yield candidates[0], CLEAR
        for batch in (candidates[:0] if placing else candidates[:1], candidates[1:]):
            if not batch:
                continue
            if placing:
                checks = [
                    self._clearances([[first] for first, _ in batch], around.arm, None),
                    self._clearances([[second] for _, second in batch], around.placed, None),
                    self._held_clearances([[first, second] for first, second in batch], around, False),
                ]
            else:
                checks = [
                    self._clearances([[first, second] for first, second in batch], around.arm, None),
                    self._held_clearances([[second] for _, second in batch], around, True),
                ]
            for k, candidate in enumerate(batch):
                yield candidate, min((check[k] for check in checks), key=lambda clearance: clearance.margin)

    def _sampled_clearance(self, samples: SampledTrajectory, around: _Surroundings) -> Clearance:
        """The clearance of the trajectory as sampled: the arm throughout (beside the placed cube
        after the release), the held cube from the lift to the release. First on the samples
        ``COARSE_STEP`` apart in joint space (the padding for the motion between them covers the
        rest); only if that fails, on every sample."""
        return self._clearance_of(samples.positions, samples.during, around, thin=True)

    def _clearance_of(
        self, positions: FloatArray, during: Callable[..., np.ndarray], around: _Surroundings, thin: bool
    ) -> Clearance:
        """``_sampled_clearance`` of joint samples ``positions`` whose segments ``during`` masks;
        ``thin``: first on the samples ``COARSE_STEP`` apart."""
        lifting = during("lift")
        carried = during("transfer", "descend_place")
        released = during("open", "retreat")
        checks = (
            (~released, around.arm, None),
            (released, around.placed, None),
            (lifting, around.lifted, self._held),
            (carried, around.held, self._held),
        )

        def worst(rows: np.ndarray) -> Clearance:
            results = [
                pieces_clearance(
                    [positions[rows & mask]],
                    cubes,
                    self.open_width,
                    held,
                    held is None,
                    CHECK_MARGIN,
                    robot=self.arm,
                )[0]
                for mask, cubes, held in checks
            ]
            results[2] = around.named_as_arm(results[2], lifting=True)
            results[3] = around.named_as_arm(results[3], lifting=False)
            return min(results, key=lambda clearance: clearance.margin)

        every = np.ones(len(positions), dtype=bool)
        if not thin:
            return worst(every)
        travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(positions, axis=0)).max(axis=1))])
        milestone = np.floor(travel / COARSE_STEP)
        thinned = np.concatenate([[True], milestone[1:] != milestone[:-1]])
        thinned[-1] = True
        coarse = worst(thinned)
        return coarse if coarse.ok else worst(every)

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

    def _descents(
        self,
        q_start: FloatArray,
        above_pick: FloatArray,
        grasp: FloatArray,
        pick_yaw: float,
        safe_z: float,
        base: FloatArray,
        to_base: FloatArray,
    ) -> list[FloatArray]:
        """Joint paths of the descent onto the cube, best first; the first row is where ``pre_grasp`` goes.

        The candidates are ``_descent_options``'; the joint-space move to each must not dip: it
        stays above the lower of its two ends, less ``DIP``.
        """
        start_tcp = base @ self.arm.forward_kinematics(q_start)
        lowest_allowed = min(start_tcp[2, 3], safe_z) - DIP
        fractions = np.linspace(0.0, 1.0, 50)[:, None]
        descents = []
        for shifts in self._descent_options(q_start, above_pick, grasp, pick_yaw, base, to_base):
            for descend in shifts:
                approach = base @ self.arm.forward_kinematics(q_start + fractions * (descend[0] - q_start))
                if approach[:, 2, 3].min() >= lowest_allowed:
                    descents.append(descend)
        if descents:
            return descents
        raise MotionError("collision", "every joint-space approach to the cube dips towards the scene")

    def _descent_options(
        self,
        q_start: FloatArray,
        above_pick: FloatArray,
        grasp: FloatArray,
        pick_yaw: float,
        base: FloatArray,
        to_base: FloatArray,
    ) -> list[list[FloatArray]]:
        """The straight descents from ``above_pick`` onto the cube, per IK seed (the one with more
        joint margin, wrist excluded, first), each as its wrist angles within the limits (the
        farthest from them first). Raises the first seed's ``MotionError`` when no seed gives one.

        IK above the cube runs from the current configuration and from the ready pose turned towards
        the cube (damped least squares never pulls the redundant elbow back, so over many picks
        seeding only from the current configuration drifts towards the limits).
        """
        target_in_base = to_base @ np.append(above_pick, 1.0)
        ready = self.arm.ready.copy()
        ready[0] = math.atan2(target_in_base[1], target_in_base[0])
        candidates: list[tuple[float, list[FloatArray]]] = []
        first_error: MotionError | None = None
        for seed in (q_start, ready):
            yaw = _nearest_symmetric_yaw(pick_yaw, yaw_of((base @ self.arm.forward_kinematics(seed))[:3, :3]))
            try:
                q_above = solve_ik(
                    self.arm, to_base @ top_down_poses(above_pick[None], np.array([yaw]))[0], seed
                )
                descend = track_line(q_above, to_base @ line_waypoints(above_pick, grasp, yaw, yaw), self.arm)
                shifts = _wrist_shifts(descend, np.ones(len(descend)), range(-3, 4), self.arm)
            except MotionError as error:
                first_error = first_error or error
                continue
            margins = np.minimum(descend - self.arm.q_min, self.arm.q_max - descend)[:, :-1]
            candidates.append((float(margins.min()), shifts))
        if not candidates:
            assert first_error is not None
            raise first_error
        return [shifts for _, shifts in sorted(candidates, key=lambda candidate: -candidate[0])]

    def _placings(
        self,
        descend: FloatArray,
        above_pick: FloatArray,
        above_place: FloatArray,
        release: FloatArray,
        place_yaw: float,
        base: FloatArray,
        to_base: FloatArray,
    ) -> Iterator[tuple[FloatArray, FloatArray]]:
        """Joint paths of the transfer and the descent onto the goal, from the top of ``descend``,
        one per release wrist angle within the limits, the one with most wrist margin first.

        Tracked for the goal yaw nearest the grasp's; the other quarter-turns are blended into the
        wrist along the transfer.
        """
        grasp_yaw = yaw_of((base @ self.arm.forward_kinematics(descend[0]))[:3, :3])
        release_yaw = _nearest_symmetric_yaw(place_yaw, grasp_yaw)
        transfer = track_line(
            descend[0], to_base @ line_waypoints(above_pick, above_place, grasp_yaw, release_yaw), self.arm
        )
        descend_place = track_line(
            transfer[-1], to_base @ line_waypoints(above_place, release, release_yaw, release_yaw), self.arm
        )
        ramp = np.concatenate([np.linspace(0.0, 1.0, len(transfer)), np.ones(len(descend_place))])
        for placing in _wrist_shifts(np.concatenate([transfer, descend_place]), ramp, range(-2, 3), self.arm):
            yield placing[: len(transfer)], placing[len(transfer) :]

    def _timed_clear(
        self,
        q_start: FloatArray,
        lines: tuple[FloatArray, FloatArray, FloatArray],
        speed: SpeedScales,
        gripper_width: float,
        base: FloatArray,
        around: _Surroundings,
    ) -> tuple[SampledTrajectory | None, Clearance]:
        """The sampled trajectory along the descent, transfer and descent onto the goal (``lines``),
        if it keeps clear, else None and its clearance. With TOPP-RA timing the corners are rounded
        first; that path is checked before it is timed (the rounding is all that changed), and if
        it does not keep clear the arm stops at the corners: the motion the checks before saw."""
        variants = (True, False) if self.timing == "toppra" and self.blend > 0 else (False,)
        clearance = CLEAR
        for rounded in variants:
            motions = self._motions(q_start, *lines, speed, base, rounded)
            if rounded:
                clearance = self._motions_clearance(motions, around)
                if not clearance.ok:
                    continue
            try:
                segments, lead = self._time_segments(q_start, motions, *lines, speed, gripper_width, base)
            except RuntimeError:  # toppra failed on a rounded motion: stop at its corners instead
                continue
            samples = self._sample(segments, base, lead)
            clearance = self._sampled_clearance(samples, around)
            if clearance.ok:
                return samples, clearance
        return None, clearance

    def _motions(
        self,
        q_start: FloatArray,
        descend: FloatArray,
        transfer: FloatArray,
        descend_place: FloatArray,
        speed: SpeedScales,
        base: FloatArray,
        rounded: bool,
    ) -> list[list[JointPath | None]]:
        """The joint paths of the motions to the grasp, to the release and away (three lists, each
        of the paths played one after another, each from rest to rest; None: no motion), with their
        segments marked. ``rounded``: one path to the grasp and one to the release, through the
        via points with the corners rounded; else a path per segment. Unused with ``double_s``."""

        def tcp_of(q: FloatArray) -> FloatArray:
            return (base @ self.arm.forward_kinematics(q))[:, :3, 3]

        def single(name: str, waypoints: FloatArray, scale: float) -> JointPath | None:
            return JointPath.through(waypoints, [(name, len(waypoints) - 1, scale)])

        approach = joint_line(q_start, descend[0], APPROACH_STEP)
        if not rounded:
            return [
                [single("pre_grasp", approach, speed.pre_grasp), single("descend", descend, speed.descend)],
                [
                    single("lift", descend[::-1], speed.lift),
                    single("transfer", transfer, speed.transfer),
                    single("descend_place", descend_place, speed.descend_place),
                ],
                [single("retreat", descend_place[::-1], speed.retreat)],
            ]
        path, _, joined = round_corner(approach, descend, self.blend, tcp_of)
        to_grasp = JointPath.through(
            path, [("pre_grasp", joined, speed.pre_grasp), ("descend", len(path) - 1, speed.descend)]
        )
        # The rounded corners are the lift's and the descent's: the transfer stays at its height,
        # and keeps a fifth of its length straight between them.
        level_line = tcp_of(transfer)
        reach = min(self.blend, 0.4 * float(np.linalg.norm(np.diff(level_line, axis=0), axis=1).sum()))
        up, _, level = round_corner(descend[::-1], transfer, reach, tcp_of)
        path, down, _ = round_corner(up, descend_place, reach, tcp_of)
        carry = JointPath.through(
            path,
            [
                ("lift", level, speed.lift),
                ("transfer", down, speed.transfer),
                ("descend_place", len(path) - 1, speed.descend_place),
            ],
        )
        return [[to_grasp], [carry], [single("retreat", descend_place[::-1], speed.retreat)]]

    def _motions_clearance(self, motions: list[list[JointPath | None]], around: _Surroundings) -> Clearance:
        """``_sampled_clearance`` of the untimed paths: each sampled ``COARSE_STEP`` apart along its
        chord length (so at most that far apart in every joint), and where that fails
        ``CHECK_STEP`` apart, as the candidates' own checks are; a sample at a segment's boundary
        belongs to both."""
        paths = [path for paths in motions for path in paths if path is not None]
        clearance = CLEAR
        for step in (COARSE_STEP, CHECK_STEP):
            rows: list[FloatArray] = []
            spans: list[tuple[str, int, int]] = []
            for path in paths:
                s = np.linspace(0.0, path.length, max(2, math.ceil(path.length / step) + 1))
                s = np.union1d(s, [end for _, end, _ in path.marks])  # every segment has its ends
                start = sum(len(r) for r in rows)
                rows.append(path(s))
                begins = [0.0] + [end for _, end, _ in path.marks]
                for (name, end, _), begin in zip(path.marks, begins, strict=False):
                    inside = np.nonzero((s >= begin - 1e-12) & (s <= end + 1e-12))[0]
                    spans.append((name, start + int(inside[0]), start + int(inside[-1])))
            positions = np.concatenate(rows)
            release = next(last for name, _, last in spans if name == "descend_place")
            spans.append(("open", release, release))  # the placed cube is there from the release on

            def during(
                *names: str, marked: list[tuple[str, int, int]] = spans, count: int = len(positions)
            ) -> np.ndarray:
                mask = np.zeros(count, dtype=bool)
                for name, first, last in marked:
                    if name in names:
                        mask[first : last + 1] = True
                return mask

            clearance = self._clearance_of(positions, during, around, thin=False)
            if clearance.ok:
                break
        return clearance

    def _time_segments(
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
            return self._double_s_segments(
                q_start, descend, transfer, descend_place, speed, gripper_width
            ), 0.0

        def timed(path: JointPath | None, at: FloatArray) -> Timed:
            if path is None:
                return dwell("none", at, 0.0)
            key = (path.spline.c.tobytes(), path.marks)  # the waypoints, in effect
            if key not in self._timed_cache:
                name, _, scale = path.marks[0]
                try:
                    self._timed_cache[key] = time_path(
                        name, path, self.arm.limits, self.limit_margin, CHECK_RATE_HZ
                    )
                except RuntimeError:
                    if len(path.marks) > 1:
                        raise  # a rounded motion: _timed_clear stops at the corners instead
                    # toppra's solver failed on every grid it was given: this one segment from
                    # rest to rest by the double-S, through the same waypoints.
                    segment = time_parametrize(
                        name, path(path.knots), scale, self.limit_margin, self.arm.limits
                    )
                    self._timed_cache[key] = enforce_limits(segment, 1000.0, arm=self.arm)
            return self._timed_cache[key]

        to_grasp = [timed(path, descend[0]) for path in motions[0]]
        carry = [timed(path, transfer[0]) for path in motions[1]]
        away = [timed(path, descend_place[0]) for path in motions[2]]
        before_descent = next(start for name, start, _ in _spans(to_grasp) if name == "descend")
        opening = self._opening_time(gripper_width)
        if before_descent < opening:
            # The fingers must be open before the hand goes down to the cube.
            to_grasp.insert(0, dwell("pre_grasp", q_start, opening - before_descent))
        lead = min(self._arrival_lead(to_grasp[-1], base), self.grasp_time)
        segments = [
            *to_grasp,
            dwell("close", descend[-1], self.grasp_time - lead),
            *carry,
            dwell("open", descend_place[-1], self.release_time),
            *away,
        ]
        return segments, lead

    def _opening_time(self, gripper_width: float) -> float:
        """How long the fingers take to open from ``gripper_width`` to ``open_width`` (none if they
        are within 1 mm of it; the fixed wait where the fingers' motion is not known)."""
        if gripper_width >= self.open_width - 1e-3:
            return 0.0
        if self._fingers is None:
            return self.grasp_time
        return self._fingers.travel_time(gripper_width, self.open_width)

    def _arrival_lead(self, arriving: Timed, base: FloatArray) -> float:
        """How long before ``arriving`` ends its TCP comes within ``grasp_lead`` of where it ends
        (height, world frame), on a 1 kHz grid."""
        if self.grasp_lead <= 0.0 or arriving.duration <= 0.0:
            return 0.0
        times = np.linspace(max(0.0, arriving.duration - 1.0), arriving.duration, 1001)
        heights = (base @ self.arm.forward_kinematics(arriving.evaluate(times)[0]))[:, 2, 3]
        above = np.nonzero(heights > heights[-1] + self.grasp_lead)[0]
        return float(arriving.duration - times[above[-1] + 1]) if len(above) else float(times[-1] - times[0])

    def _double_s_segments(
        self,
        q_start: FloatArray,
        descend: FloatArray,
        transfer: FloatArray,
        descend_place: FloatArray,
        speed: SpeedScales,
        gripper_width: float,
    ) -> list[Timed]:
        def timed(name: str, waypoints: FloatArray, scale: float) -> TimedSegment:
            return time_parametrize(name, waypoints, scale, self.limit_margin, self.arm.limits)

        pre_grasp = timed("pre_grasp", np.stack([q_start, descend[0]]), speed.pre_grasp)
        opening = self._opening_time(gripper_width)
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

    def _sample(self, segments: list[Timed], base: FloatArray, close_lead: float = 0.0) -> SampledTrajectory:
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


def _spans(pieces: Sequence[Timed]) -> list[tuple[str, float, float]]:
    """The named segments of consecutive pieces, in the time of the first one's start."""
    out, start = [], 0.0
    for piece in pieces:
        out += [(name, start + t_start, start + t_end) for name, t_start, t_end in piece.spans]
        start += piece.duration
    return out


class PandaPickAndPlace(PickAndPlace):
    """Entry point ``panda`` of ``pickgraph.motion``: ``PickAndPlace`` for the Franka Panda with its
    hand (options as ``PickAndPlace``'s), with the room its hand needs (``StatesHandRoom``) from
    Franka's collision model."""

    def __init__(self, **options: Any) -> None:
        super().__init__(arm=PANDA, **options)

    # The registry reads a factory's signature for what to pass it: PickAndPlace's, less ``arm``.
    __init__.__signature__ = inspect.signature(PickAndPlace.__init__).replace(  # type: ignore[attr-defined]
        parameters=[
            p for p in inspect.signature(PickAndPlace.__init__).parameters.values() if p.name != "arm"
        ]
    )

    @property
    def footprint_radius_m(self) -> float:
        """How far from a pick or place site (in the table's plane) a cube can be in the hand's way:
        the hand's capsule reaches 9 cm from its axis, plus the clearance kept and a cube's
        half-diagonal. Taller neighbours within it can wall a site in."""
        hand = next(c for c in CAPSULES if c.link == "panda_hand")
        return hand.length / 2 + hand.radius + self.keep_clear + self.cube_size / math.sqrt(2)

    @property
    def stack_room_m(self) -> float:
        """How far apart (in the table's plane) two stack centres must be for the fingers to reach
        down beside a cube of one at any yaws of both: the open fingers' widest box (the screw
        mount, 4.2 cm from the hand's axis at the default opening), plus the clearance kept and a
        cube's half-diagonal; 6.7 cm with 2 cm cubes. A neighbour along the other axis needs less,
        but two neighbours can take both. Measured with this planner (2 cm cubes, a cube on the
        table between two neighbours 5-6 cm away at random yaws): 18 of 60 picks were refused;
        6-7 cm away: none."""
        reach = max(
            self.open_width / 2
            + box.centre[1]
            + abs(box.half_size[1] * math.cos(box.roll))
            + abs(box.half_size[2] * math.sin(box.roll))
            for box in FINGER_BOXES
            if box.link == "panda_finger_left"
        )
        return reach + self.keep_clear + CHECK_MARGIN + self.cube_size / math.sqrt(2)


def _less_tight(
    tightest: tuple[Clearance, str] | None, clearance: Clearance, names: list[str]
) -> tuple[Clearance, str]:
    """Keep the failure with the largest margin: the motion that came closest to keeping clear."""
    if tightest is not None and tightest[0].margin >= clearance.margin:
        return tightest
    index = clearance.cube
    name = names[index] if 0 <= index < len(names) else "the cube just placed"
    return clearance, name
