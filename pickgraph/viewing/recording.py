"""``EpisodeViewer`` (``demo --view FILE.rrd``): an episode's steps as a rerun recording.

Each step goes on the timeline ``step`` (one entry per step; the table is static), under these
entity paths:

    world                                   z up (static), the table and the workspace (static)
    world/cubes                             Boxes3D, coloured by the cell's palette, labelled by id
    world/goals/open, world/goals/filled    Boxes3D: wireframe where no cube of the goal's type is
                                            within half an edge, solid and translucent where one is
    world/scores/objects, world/scores/goals
                                            Points3D on each node's top, labelled with its score
    world/decision                          Arrows3D from the object to its target, labelled
    world/path                              LineStrips3D: the planned fingertip path
    world/cameras/CAMERA                    Transform3D of the camera (camera-to-world)
    world/cameras/CAMERA/image              Pinhole + the colour picture (JPEG)
    world/cameras/CAMERA/image/detections   Boxes2D: the seen cubes projected into the picture
    decisions                               TextLog: one line per step

rerun is imported only here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import DecideReply, EntityMsg, SceneGraph
from pickgraph.viewing.drawing import filled_goals, goal_id, move_label, outline, rgb_of
from pickgraph.viewing.viewer import ViewError

if TYPE_CHECKING:
    from pickgraph.proto.frames import RgbdFrame
    from pickgraph.proto.motion import JointTrajectory

APPLICATION_ID = "pickgraph_demo"
TIMELINE = "step"


class EpisodeViewer:
    """An episode as a rerun recording: saved to ``path`` (an .rrd file, no display needed), or with
    ``path`` None sent to a rerun viewer spawned for it. A context manager; the file is complete
    once ``close`` returns."""

    def __init__(self, path: Path | None, cell: CellDescription) -> None:
        try:
            import rerun as rr
        except ImportError as exc:  # the view extra is not installed
            raise ViewError(f"--view needs rerun-sdk: pip install 'pickgraph[view]' ({exc})") from None
        self.rr, self.path, self.cell = rr, path, cell
        self.edge = cell.cube_edge_m
        self._positions: dict[str, tuple[float, float, float]] = {}  # node id -> position, this step's
        self.stream = rr.RecordingStream(APPLICATION_ID)
        if path is None:
            self.stream.spawn()
        else:
            self.stream.save(path)
        self._static()

    def __enter__(self) -> EpisodeViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()  # the file sink writes its footer

    def _at(self, step: int) -> None:
        self.stream.set_time(TIMELINE, sequence=step)

    def _static(self) -> None:
        rr, cell = self.rr, self.cell
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        (tx0, tx1), (ty0, ty1), z = cell.table_x_m, cell.table_y_m, cell.table_z_m
        thickness = 0.01
        self.stream.log(
            "world/table",
            rr.Boxes3D(
                centers=[((tx0 + tx1) / 2, (ty0 + ty1) / 2, z - thickness / 2)],
                half_sizes=[((tx1 - tx0) / 2, (ty1 - ty0) / 2, thickness / 2)],
                colors=[(*cell.table_rgb, 255)],
                fill_mode="solid",
            ),
            static=True,
        )
        (x0, x1), (y0, y1) = cell.workspace_x_m, cell.workspace_y_m
        corners = [(x0, y0, z + 1e-4), (x1, y0, z + 1e-4), (x1, y1, z + 1e-4), (x0, y1, z + 1e-4)]
        self.stream.log(
            "world/workspace",
            rr.LineStrips3D([[*corners, corners[0]]], colors=[(255, 255, 255)], radii=[0.001]),
            static=True,
        )

    def _boxes(
        self,
        cubes: Sequence[EntityMsg],
        alpha: int,
        fill: Literal["solid", "majorwireframe"],
        labels: bool = True,
    ) -> Any:
        return self.rr.Boxes3D(
            centers=[c.position for c in cubes],
            half_sizes=[(self.edge / 2,) * 3 for _ in cubes],
            quaternions=[(*c.orientation[1:], c.orientation[0]) for c in cubes],  # rerun: xyzw
            colors=[(*rgb_of(self.cell, c.type), alpha) for c in cubes],
            labels=[c.id for c in cubes] if labels else None,
            fill_mode=fill,
        )

    def scene(self, step: int, cubes: SceneGraph, goals: SceneGraph) -> None:
        """The cubes and the goals, each goal drawn filled or open."""
        self._at(step)
        filled = filled_goals(cubes, goals, self.edge)
        full = [g for g, f in zip(goals.entities, filled, strict=True) if f]
        empty = [g for g, f in zip(goals.entities, filled, strict=True) if not f]
        self.stream.log("world/cubes", self._boxes(cubes.entities, 255, "solid"))
        self.stream.log("world/goals/open", self._boxes(empty, 255, "majorwireframe", labels=False))
        self.stream.log("world/goals/filled", self._boxes(full, 90, "solid", labels=False))
        self._positions = {c.id: c.position for c in cubes.entities}
        self._positions |= {goal_id(g): g.position for g in goals.entities}

    def decision(self, step: int, reply: DecideReply) -> None:
        """The scores on each node's top, the move as an arrow (cleared when there is none), one line
        of text. Scores are drawn for the nodes of the step's ``scene`` (call it first)."""
        rr = self.rr
        self._at(step)
        positions = self._positions
        for name, scores in (("objects", reply.object_scores), ("goals", reply.goal_scores)):
            known = [(i, s) for i, s in scores.items() if i in positions]
            self.stream.log(
                f"world/scores/{name}",
                rr.Points3D(
                    [np.add(positions[i], (0, 0, self.edge * 0.6)) for i, _ in known],
                    radii=[self.edge * (0.1 + 0.3 * s) for _, s in known],
                    labels=[f"{s:.2f}" for _, s in known],
                    colors=[(255, 255, 255) if name == "objects" else (255, 230, 120) for _ in known],
                ),
            )
        if reply.status == "ok" and reply.object is not None and reply.target is not None:
            start = np.asarray(reply.object.position)
            placed = reply.action == "place"
            self.stream.log(
                "world/decision",
                rr.Arrows3D(
                    origins=[start],
                    vectors=[np.asarray(reply.target.position) - start],
                    labels=[move_label(reply)],
                    colors=[(40, 200, 80) if placed else (255, 150, 30)],
                    radii=[0.002],
                ),
            )
        else:
            self.stream.log("world/decision", rr.Clear(recursive=False))
            self.stream.log("world/path", rr.Clear(recursive=False))
        level = "WARN" if reply.action == "set_aside" or reply.corrected else "INFO"
        note = f" [{reply.correction}]" if reply.correction else ""
        self.stream.log("decisions", rr.TextLog(f"step {step}: {move_label(reply)}{note}", level=level))

    def trajectory(self, step: int, trajectory: JointTrajectory) -> None:
        """The planned fingertip path."""
        self._at(step)
        self.stream.log(
            "world/path",
            self.rr.LineStrips3D([trajectory.tcp_positions], colors=[(255, 220, 0)], radii=[0.0015]),
        )

    def frame(self, step: int, frame: RgbdFrame, camera: str, seen: SceneGraph) -> None:
        """The camera where it was, its colour picture, and the seen cubes outlined in it."""
        rr = self.rr
        self._at(step)
        base = f"world/cameras/{camera}"
        pose, k = frame.camera.pose, frame.camera.intrinsics
        w, x, y, z = pose.orientation
        self.stream.log(base, rr.Transform3D(translation=pose.position, quaternion=(x, y, z, w)))
        self.stream.log(
            f"{base}/image",
            rr.Pinhole(
                focal_length=[k.fx, k.fy],
                principal_point=[k.cx, k.cy],
                width=frame.width,
                height=frame.height,
                camera_xyz=rr.ViewCoordinates.RDF,  # the frames' axes are OpenCV's
                image_plane_distance=0.1,
            ),
            rr.Image(frame.colour).compress(jpeg_quality=90),  # far fewer bytes than raw
        )
        boxes = [(c, outline(frame.camera, c, self.edge)) for c in seen.entities]
        shown = [(c, b) for c, b in boxes if b is not None]
        self.stream.log(
            f"{base}/image/detections",
            rr.Boxes2D(
                array=np.array([b for _, b in shown], dtype=float).reshape(-1, 4),
                array_format=rr.Box2DFormat.XYXY,
                colors=[rgb_of(self.cell, c.type) for c, _ in shown],
                labels=[c.id for c, _ in shown],
            ),
        )


# --- matplotlib: a GIF and a still ----------------------------------------------------------------
