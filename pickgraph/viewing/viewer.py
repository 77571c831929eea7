"""What an episode shows at every step: the ``StepViewer`` protocol every viewer keeps."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from pickgraph.proto.messages import DecideReply, SceneGraph

if TYPE_CHECKING:
    from pickgraph.proto.frames import RgbdFrame
    from pickgraph.proto.motion import JointTrajectory


class ViewError(ValueError):
    """A viewer cannot start (rerun missing, an output that cannot be written): one line."""


class StepViewer(Protocol):
    """What an episode shows at every step (``step`` counts from 1; each call may come once per step)."""

    def frame(self, step: int, frame: RgbdFrame, camera: str, seen: SceneGraph) -> None: ...

    def scene(self, step: int, cubes: SceneGraph, goals: SceneGraph) -> None: ...

    def decision(self, step: int, reply: DecideReply) -> None: ...

    def trajectory(self, step: int, trajectory: JointTrajectory) -> None: ...

    def close(self) -> None: ...
