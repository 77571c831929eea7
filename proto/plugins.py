"""Interfaces that backends implement (structural: no base class to inherit, no pickgraph import
beyond pickgraph.proto). Backends are found by entry point, see pickgraph.plugins.registry."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import SceneGraph
from pickgraph.proto.motion import ExecutionReport, FailureCode, JointTrajectory, MotionRequest


@runtime_checkable
class PerceptionPlugin(Protocol):
    """Turns one RGB-D frame into a scene graph of the cubes it sees.

    Conventions are those of ``pickgraph.proto.world``: positions are cube centres in the world
    frame in metres (use ``frame.camera.pose``, camera-to-world, OpenCV camera axes), orientations
    unit quaternions (w, x, y, z), ``type`` the integer class the policy was trained with. Entities
    may be of either kind: the service decides which become objects and which goals. Raise any
    exception to refuse a frame; the client gets ``perception_failed`` with its message.

    Registered under the entry-point group ``pickgraph.perception``; the entry point is a factory
    called with the plugin's options. ``perceive`` is called from one service thread at a time.
    """

    def perceive(self, frame: RgbdFrame) -> SceneGraph: ...


@runtime_checkable
class MotionPlugin(Protocol):
    """Plans one pick-and-place: a timed joint trajectory with gripper commands, or a refusal.

    Registered under ``pickgraph.motion``. Raise an exception with a ``code`` attribute (one of
    ``pickgraph.proto.motion.FailureCode``) to refuse a request.
    """

    def plan(self, request: MotionRequest) -> JointTrajectory: ...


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
class CellPlugin(Protocol):
    """A robot cell (a simulator, or the hardware behind a driver) that runs a closed loop.

    Registered under ``pickgraph.sim``. ``reset`` lays out a task: its objects are the cubes to
    move and its goals the goal configuration, which ``goal_configuration`` shows once (the
    one-shot picture); ``observe`` returns the cubes as they are now (kind ``object``);
    ``execute`` runs a trajectory and returns what happened.
    """

    def reset(self, task: SceneGraph) -> None: ...

    def goal_configuration(self) -> SceneGraph: ...

    def observe(self) -> SceneGraph: ...

    @property
    def joint_positions(self) -> list[float]: ...

    def execute(self, trajectory: JointTrajectory) -> ExecutionReport: ...

    def close(self) -> None: ...
