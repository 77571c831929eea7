"""The plugin contract: what a perception, motion or cell backend must do, and what it may offer.

Structural typing: a backend inherits nothing and imports nothing from pickgraph beyond
``pickgraph.proto``. Each kind has one required Protocol (``PerceptionPlugin``, ``MotionPlugin``,
``CellPlugin``); each optional capability is its own small Protocol, which the closed loop reads
with ``isinstance`` (they are runtime-checkable), never by probing a concrete class. Backends are
found by entry point (``pickgraph.plugins.registry``); the factory behind an entry point is called
with the plugin's options (``--perception-option K=V`` and the like), and with ``cell`` (the
``CellDescription``) and ``n_types`` when it takes them. docs/plugins.md walks through one of each.

Conventions everywhere (``pickgraph.proto.world``): world frame, z up, metres, seconds, radians;
positions are cube centres; quaternions are unit (w, x, y, z); cube ``type`` is the integer class
the policy was trained with. Camera axes are OpenCV's (x right, y down, z forward); a camera pose
is camera-to-world.

Faults are told apart by kind: a motion plugin refuses a request by raising
``pickgraph.proto.motion.MotionRefusal``; any other exception, a return of the wrong type, or a
call over its time budget is a *plugin failure*: the closed loop stops at once, naming the plugin,
the call and the cause.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from pickgraph.proto.errors import CodedError
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import Pose, SceneGraph
from pickgraph.proto.motion import ExecutionReport, FailureCode, JointTrajectory, MotionRequest

# --- perception -----------------------------------------------------------------------------------


@runtime_checkable
class PerceptionPlugin(Protocol):
    """Turns one RGB-D frame into a scene graph of the cubes it sees.

    ``frame.colour`` is uint8 [h, w, 3] RGB; ``frame.depth_m()`` gives metres (0 or NaN: no
    measurement); ``frame.camera`` has the pinhole intrinsics (pixels) and the camera-to-world pose.
    The frame has passed the protocol's checks (sizes, units, plausible depth, intrinsics) before
    the plugin sees it. Return every cube seen, kind ``object``, at its centre in the world frame;
    the service decides which become goals. What is returned is checked like a client's scene
    graph, on the cell's table (no floating, sunk, tilted or interpenetrating cubes), before
    anything is planned on it. Raise any exception to refuse the frame (the client gets
    ``perception_failed`` with its message). Work within memory proportional to the frame's pixels.

    Registered under the entry-point group ``pickgraph.perception``. ``perceive`` is called from one
    service thread at a time; it should answer within a second for a 640x480 frame.
    """

    def perceive(self, frame: RgbdFrame) -> SceneGraph: ...


class ViewsDisagree(CodedError, ValueError):
    """Raised by ``FusesViews.perceive_views`` for frames that cannot show one instant (two types
    at one place, tables at two heights): code ``views_disagree``. ``views`` names the two that
    disagree."""

    def __init__(self, message: str, views: tuple[str, ...] = ()) -> None:
        self.views = views
        super().__init__("views_disagree", message)

    def describe(self) -> str:
        return f"{self.code}: {self.message}"


@runtime_checkable
class FusesViews(Protocol):
    """Optional: several named frames of one instant (a fixed camera and wrist looks) into one
    scene graph, a cube seen in several views being one cube. Returns the graph and, per entity
    id, the names of the views that saw it. Raise ``ViewsDisagree`` (or any ``CodedError``
    whose ``code`` is ``"views_disagree"``) when the frames cannot show one instant. With it, the closed
    loop looks again with a wrist camera when a view cannot be right."""

    def perceive_views(
        self, frames: list[tuple[str, RgbdFrame]]
    ) -> tuple[SceneGraph, dict[str, list[str]]]: ...


@runtime_checkable
class SeesCutCubes(Protocol):
    """Optional: ``perceive_with_cut(frame)`` returns ``(whole, cut)``: the cubes ``perceive``
    returns, and apart those cut by the picture's border (positions as well as the visible part
    tells). The closed loop looks again at a cut cube instead of missing it."""

    def perceive_with_cut(self, frame: RgbdFrame) -> tuple[SceneGraph, SceneGraph]: ...


# --- motion ---------------------------------------------------------------------------------------


@runtime_checkable
class MotionPlugin(Protocol):
    """Plans one pick-and-place: a timed joint trajectory with gripper commands, or a refusal.

    ``request.pick`` is the cube's pose, ``request.place`` where to put it (a goal's pose or a
    table spot), ``request.joint_positions`` the arm's joints now, ``request.obstacles`` the other
    cubes (centres, with ``obstacle_orientations`` and ``obstacle_ids``) to keep clear of. The
    trajectory (``JointTrajectory``) is sampled: ``times`` from 0 and increasing, one row of
    ``positions``/``velocities``/``accelerations`` per sample, starting at
    ``request.joint_positions``; ``tcp_positions``/``tcp_quaternions`` are the fingertip pose at
    each sample (cells without the robot's kinematics move cubes along it). ``gripper`` commands
    are timed in the same clock: a command with ``force`` (newtons) is a grasp — close and keep
    squeezing — one without opens the fingers to ``width`` (metres), which releases the held cube.

    Refuse by raising ``pickgraph.proto.motion.MotionRefusal`` (code, message, entity, stage).
    Registered under ``pickgraph.motion``; ``plan`` should answer within a few seconds.
    """

    def plan(self, request: MotionRequest) -> JointTrajectory: ...


@runtime_checkable
class StatesHandRoom(Protocol):
    """Optional: how much room the hand needs, so that tasks are drawn for it and placements that
    would wall a refused cube in are deferred.

    ``stack_room_m``: the least distance (table plane, metres) between two stack centres at which
    the hand reaches down between them. ``footprint_radius_m``: how far (table plane) from a
    cube's centre the open hand reaches as it takes the cube.
    """

    @property
    def stack_room_m(self) -> float: ...

    @property
    def footprint_radius_m(self) -> float: ...


@dataclass(frozen=True)
class Reach:
    """Whether a top-down pick of a cube is possible; if not, ``code`` (a ``FailureCode``) and a
    ``reason`` for people."""

    ok: bool
    code: FailureCode | None = None
    reason: str = ""


@runtime_checkable
class ReachCheck(Protocol):
    """An optional capability of a motion plugin: can the arm pick a cube at a pose at all?

    ``can_reach`` answers for the arm alone, in the empty cell (world frame, the cube's centre and
    its orientation, w x y z): whether some top-down grasp of the cube there, and the straight
    descent onto it, lie within the arm's reach and joint limits. A cube that does not rest on a
    face (tilted) cannot be grasped from above. Other cubes in the hand's way are not considered:
    they can be moved, and ``plan`` refuses such a motion itself (``no_clearance``). A client leaves
    a cube that cannot be reached out of the scenes it asks about.
    """

    def can_reach(
        self, position: Sequence[float], orientation: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
    ) -> Reach: ...


@runtime_checkable
class StatesReadyJoints(Protocol):
    """An optional capability of a motion plugin: joints its arm may start a motion from (radians,
    in the plugin's own joint order; the fingers pointing down, clear of the workspace). Checks
    that have no cell of this arm plan from them (``pickgraph plugin check``)."""

    @property
    def ready_joints(self) -> tuple[float, ...]: ...


# --- cells ----------------------------------------------------------------------------------------


@runtime_checkable
class CellPlugin(Protocol):
    """A robot cell (a simulator, or the hardware behind a driver) that runs a closed loop.

    Registered under ``pickgraph.sim``. ``reset(task)`` lays out a task: its objects are the cubes
    to move and its goals the goal configuration, which ``goal_configuration`` shows once (the
    one-shot picture, entities of kind ``goal`` or ``object``). ``observe`` returns the cubes as
    they are now (kind ``object``, ids stable over the episode). ``joint_positions`` are the arm's
    joints now (the next motion starts there). ``execute(trajectory)`` runs a motion plugin's
    trajectory to its end and returns an ``ExecutionReport``: the cube carried, those that moved
    without being picked (``knocked``), where the carried one came to rest, the robot time.

    A cell must settle a released cube on what is under it: on the table top or on the cube below
    (its centre one edge above), never left in the air where the fingers opened. Otherwise the next
    scene is refused (``floating``). ``close`` frees the cell; it is called once, also after a
    failure. Raise an exception only for a fault of the cell itself: the loop stops on it.
    """

    def reset(self, task: SceneGraph) -> None: ...

    def goal_configuration(self) -> SceneGraph: ...

    def observe(self) -> SceneGraph: ...

    @property
    def joint_positions(self) -> list[float]: ...

    def execute(self, trajectory: JointTrajectory) -> ExecutionReport: ...

    def close(self) -> None: ...


@runtime_checkable
class RendersPictures(Protocol):
    """Optional: a cell that draws its cameras' pictures (``demo --render``).

    ``picture(camera, goal, link_pose)``: an RGB-D frame from the cell description's camera
    ``camera`` — of the cubes as they are, or (``goal``) of the goal configuration; a wrist camera
    from where its link is, or from ``link_pose`` (world frame; raise ``MotionRefusal`` where
    the arm cannot put the camera there). ``renderer`` names what draws them.
    """

    @property
    def renderer(self) -> str: ...

    def picture(
        self, camera: str = "fixed", goal: bool = False, link_pose: Pose | None = None
    ) -> RgbdFrame: ...


@runtime_checkable
class InjectsFaults(Protocol):
    """Optional: a cell that can be made to fail, for ``demo --fault``.

    ``knock()`` pushes a stack's top cube off and lets everything settle; it returns the ids of the
    cubes that moved. ``drop_next()`` makes the next ``execute`` open the fingers on the way, so
    the carried cube falls where it is.
    """

    def knock(self) -> list[str]: ...

    def drop_next(self) -> None: ...
