"""A picture of every decision: an episode's steps logged for the rerun viewer, or drawn into a GIF.

``Episode`` calls one ``StepViewer`` (``open_views`` gathers the ones asked for) at every step::

    viewer.frame(step, frame, camera, seen)     # with --rgbd: the fixed camera's picture, the cubes read
    viewer.scene(step, cubes, goals)            # the cubes as the client knows them, the goals shown once
    viewer.decision(step, reply)                # the service's move (or done/deadlock) with its scores
    viewer.trajectory(step, trajectory)         # the planned move's fingertip path

``EpisodeViewer`` (``recording``) logs them to a rerun recording, ``StepAnimation`` (``animation``)
draws them into a GIF and a still.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager, ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import DecideReply, SceneGraph
from pickgraph.viewing.animation import StepAnimation
from pickgraph.viewing.recording import EpisodeViewer
from pickgraph.viewing.viewer import StepViewer, ViewError

if TYPE_CHECKING:
    from pickgraph.proto.frames import RgbdFrame
    from pickgraph.proto.motion import JointTrajectory


class Views:
    """The viewers an episode was asked for, as one ``StepViewer`` (each call goes to every one)."""

    def __init__(self, viewers: Sequence[StepViewer]) -> None:
        self.viewers = list(viewers)

    def __enter__(self) -> Views:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def frame(self, step: int, frame: RgbdFrame, camera: str, seen: SceneGraph) -> None:
        for viewer in self.viewers:
            viewer.frame(step, frame, camera, seen)

    def scene(self, step: int, cubes: SceneGraph, goals: SceneGraph) -> None:
        for viewer in self.viewers:
            viewer.scene(step, cubes, goals)

    def decision(self, step: int, reply: DecideReply) -> None:
        for viewer in self.viewers:
            viewer.decision(step, reply)

    def trajectory(self, step: int, trajectory: JointTrajectory) -> None:
        for viewer in self.viewers:
            viewer.trajectory(step, trajectory)

    def close(self) -> None:
        with ExitStack() as stack:  # every viewer closed, even when one fails
            for viewer in self.viewers:
                stack.callback(viewer.close)


def open_views(
    cell: CellDescription, *, view: Path | None = None, gif: Path | None = None, still: Path | None = None
) -> AbstractContextManager[Views]:
    """The viewers for ``--view`` (a rerun .rrd file), ``--gif`` and ``--still``, their outputs
    checked writable first. Raises ``ViewError``."""
    from pickgraph.cmdline.flags import FlagError, writable

    try:
        for flag, path in (("--view", view), ("--gif", gif), ("--still", still)):
            if path is not None:
                writable(path, flag)
    except FlagError as exc:
        raise ViewError(str(exc)) from None
    viewers: list[StepViewer] = []
    if view is not None:
        viewers.append(EpisodeViewer(view, cell))
    if gif is not None or still is not None:
        viewers.append(StepAnimation(cell, gif=gif, still=still))
    return Views(viewers)


__all__ = ["EpisodeViewer", "StepAnimation", "StepViewer", "ViewError", "Views", "open_views"]
