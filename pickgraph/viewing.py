"""A picture of every decision: an episode's steps logged for the rerun viewer, or drawn into a GIF.

``Episode`` calls one ``StepViewer`` (``open_views`` gathers the ones asked for) at every step::

    viewer.frame(step, frame, camera, seen)     # with --rgbd: the fixed camera's picture, the cubes read
    viewer.scene(step, cubes, goals)            # the cubes as the client knows them, the goals shown once
    viewer.decision(step, reply)                # the service's move (or done/deadlock) with its scores
    viewer.trajectory(step, trajectory)         # the planned move's fingertip path

``EpisodeViewer`` (``demo --view FILE.rrd``) logs them to a rerun recording on the timeline
``step`` (one entry per step; the table is static), under these entity paths:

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

``StepAnimation`` (``demo --gif FILE.gif``, ``--still FILE.png``) draws the same content with
matplotlib, one picture per step: the camera's picture (with --rgbd the one the service read;
without, the fixed camera ray-cast from the cell's cubes) with the cubes outlined and the move
drawn, beside a top view of the stacks and goals with the scores. rerun is imported only by
``EpisodeViewer``, matplotlib and Pillow only by ``StepAnimation``.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from contextlib import AbstractContextManager, ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from pickgraph.proto.cell import CellDescription, pose_matrix
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import GOAL_ID_PREFIX, CameraInfo, DecideReply, EntityMsg, SceneGraph

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from PIL import Image as PILImage

    from pickgraph.proto.frames import RgbdFrame
    from pickgraph.proto.motion import JointTrajectory

APPLICATION_ID = "pickgraph_demo"
TIMELINE = "step"
GIF_WIDTH_PX = 640
"""The drawn step's width; its height follows from the camera's aspect."""
GIF_COLOURS = 64
"""Colours of each GIF frame (an adaptive palette, no dithering: flat areas compress well)."""
GIF_STEP_MS = 1200
"""How long each step shows; the last one three times as long."""
CUT_OFF_M = 1e-3
"""Points nearer the camera plane than this are not projected (behind the camera)."""


class ViewError(ValueError):
    """A viewer cannot start (rerun missing, an output that cannot be written): one line."""


class StepViewer(Protocol):
    """What an episode shows at every step (``step`` counts from 1; each call may come once per step)."""

    def frame(self, step: int, frame: RgbdFrame, camera: str, seen: SceneGraph) -> None: ...

    def scene(self, step: int, cubes: SceneGraph, goals: SceneGraph) -> None: ...

    def decision(self, step: int, reply: DecideReply) -> None: ...

    def trajectory(self, step: int, trajectory: JointTrajectory) -> None: ...

    def close(self) -> None: ...


# --- geometry both viewers share ----------------------------------------------------------------


def rgb_of(cell: CellDescription, cube_type: int) -> tuple[int, int, int]:
    """The palette colour of a type (types past the palette wrap round)."""
    return cell.palette[cube_type % len(cell.palette)].rgb


def goal_id(goal: EntityMsg) -> str:
    """A goal's id as the service names it in replies and ``goal_scores``."""
    return goal.id if goal.id.startswith(GOAL_ID_PREFIX) else GOAL_ID_PREFIX + goal.id


def filled_goals(cubes: SceneGraph, goals: SceneGraph, edge: float) -> list[bool]:
    """For each goal, whether a cube of its type lies within half an edge of it (how the episode's
    end counts a goal filled)."""
    at = [(np.asarray(c.position), c.type) for c in cubes.entities]
    return [
        any(t == g.type and np.linalg.norm(p - np.asarray(g.position)) < edge / 2 for p, t in at)
        for g in goals.entities
    ]


def cube_corners(cube: EntityMsg, edge: float) -> np.ndarray:
    """The 8 corners of a cube in the world, [8, 3]."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    rotation = quaternion_to_matrix(cube.orientation)
    return np.asarray(cube.position) + (signs * edge / 2) @ rotation.T


def project(camera: CameraInfo, points: np.ndarray) -> np.ndarray:
    """Pixel coordinates (u, v) of world ``points`` [N, 3]; NaN for points behind the camera."""
    world_to_camera = np.linalg.inv(pose_matrix(camera.pose))
    local = np.asarray(points, dtype=float) @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    k = camera.intrinsics
    z = np.where(local[:, 2] > CUT_OFF_M, local[:, 2], np.nan)
    return np.stack([k.fx * local[:, 0] / z + k.cx, k.fy * local[:, 1] / z + k.cy], axis=1)


def outline(camera: CameraInfo, cube: EntityMsg, edge: float) -> tuple[float, float, float, float] | None:
    """The box (u0, v0, u1, v1) round a cube's projected corners; None when it is behind the camera."""
    uv = project(camera, cube_corners(cube, edge))
    if np.isnan(uv).any():
        return None
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    return float(u0), float(v0), float(u1), float(v1)


def move_label(reply: DecideReply) -> str:
    """One line for a reply: the move, with the network's scores of the pair (a placement) or
    whose move it was (the guard's), or the status."""
    if reply.status != "ok" or reply.object is None:
        return {"done": "done: every goal filled"}.get(reply.status, reply.status)
    cube = f"{reply.object.id} (type {reply.object.type})"
    if reply.goal is None:
        return f"{cube} -> set aside (the guard's move)"
    scores = (reply.object_scores.get(reply.object.id), reply.goal_scores.get(reply.goal.id))
    scored = f", scores {scores[0]:.2f} / {scores[1]:.2f}" if None not in scores else ""
    guard = ", corrected by the guard" if reply.corrected else ""
    return f"{cube} -> {reply.goal.id}{scored}{guard}"


# --- rerun ----------------------------------------------------------------------------------------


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
            rr.Image(frame.colour).compress(jpeg_quality=90),  # a tenth of the raw bytes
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


@dataclass
class _Step:
    """What one step showed."""

    frame: RgbdFrame | None = None
    seen: SceneGraph | None = None
    cubes: SceneGraph | None = None
    goals: SceneGraph | None = None
    reply: DecideReply | None = None
    trajectory: JointTrajectory | None = None
    picture: RgbdFrame | None = None
    """What the drawing shows: ``frame``, or the cubes ray-cast (``source`` says which)."""
    source: str = ""


@dataclass
class StepAnimation:
    """Every step drawn (``GIF_WIDTH_PX`` wide) into the GIF ``gif`` and the first one into the PNG
    ``still``, both written by ``close``. Without a frame for a step the cell's first fixed camera is
    ray-cast from the step's cubes (without noise); a cell with no fixed camera gets the top view only."""

    cell: CellDescription
    gif: Path | None = None
    still: Path | None = None
    steps: dict[int, _Step] = field(default_factory=dict)
    crop: tuple[float, float, float, float] | None = None
    """The part of the pictures drawn (u0, v0, u1, v1): ``close`` sets one for every step, so that the
    GIF's pictures do not jump."""

    def __enter__(self) -> StepAnimation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _step(self, step: int) -> _Step:
        return self.steps.setdefault(step, _Step())

    def frame(self, step: int, frame: RgbdFrame, camera: str, seen: SceneGraph) -> None:
        self._step(step).frame, self._step(step).seen = frame, seen

    def scene(self, step: int, cubes: SceneGraph, goals: SceneGraph) -> None:
        self._step(step).cubes, self._step(step).goals = cubes, goals

    def decision(self, step: int, reply: DecideReply) -> None:
        self._step(step).reply = reply

    def trajectory(self, step: int, trajectory: JointTrajectory) -> None:
        self._step(step).trajectory = trajectory

    def close(self) -> None:
        """Draw the steps and write the files (nothing when no step was seen)."""
        if not self.steps:
            return
        for shown in self.steps.values():
            shown.picture, shown.source = self._picture(shown)
        with_picture = [shown for shown in self.steps.values() if shown.picture is not None]
        if with_picture:
            self.crop = self._crop(with_picture)
        if self.still is not None:
            first = self.draw(min(self.steps), self.steps[min(self.steps)])
            _quantised(first, 2 * GIF_COLOURS).save(self.still, format="PNG", optimize=True)
        if self.gif is not None:
            pictures = [_quantised(self.draw(n, s), GIF_COLOURS) for n, s in sorted(self.steps.items())]
            durations = [GIF_STEP_MS] * (len(pictures) - 1) + [3 * GIF_STEP_MS]
            pictures[0].save(
                self.gif,
                format="GIF",
                save_all=True,
                append_images=pictures[1:],
                duration=durations,
                loop=0,
                optimize=True,
            )

    def _picture(self, shown: _Step) -> tuple[RgbdFrame | None, str]:
        """The step's picture and what drew it."""
        if shown.frame is not None:
            return shown.frame, "the picture the service read"
        fixed = self.cell.fixed_cameras()
        if shown.cubes is None or not fixed:
            return None, ""
        from pickgraph.plugins.sim.camera import RayCastCamera

        camera = RayCastCamera.of(self.cell, fixed[0].name, colour_noise=0.0, depth_noise_m=0.0)
        return camera.render(shown.cubes), "ray-cast from the cell's cubes"

    def draw(self, step: int, shown: _Step) -> PILImage.Image:
        """One step as a picture: the camera's view beside the top view, the move in the title."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from PIL import Image

        if shown.picture is None:
            shown.picture, shown.source = self._picture(shown)
        picture = shown.picture
        aspect = picture.height / picture.width if picture is not None else 0.75
        panels = 2 if picture is not None else 1
        width_in = GIF_WIDTH_PX / 100
        figure = Figure(figsize=(width_in, width_in / panels * aspect + 0.45), dpi=100)
        FigureCanvasAgg(figure)
        top = 1 - 0.42 / figure.get_figheight()
        grid = figure.add_gridspec(1, panels, left=0.01, right=0.99, bottom=0.02, top=top, wspace=0.04)
        reply = shown.reply
        figure.text(
            0.5, 0.99, f"step {step}: {move_label(reply) if reply else ''}", ha="center", va="top", fontsize=8
        )
        if reply is not None and reply.correction:  # why the guard chose otherwise, or set aside
            why = textwrap.shorten(reply.correction, 150, placeholder=" ...")
            figure.text(0.5, 0.99 - 0.17 / figure.get_figheight(), why, ha="center", va="top", fontsize=5.5)
        if picture is not None:
            self._draw_picture(figure.add_subplot(grid[0, 0]), picture, shown)
        self._draw_top(figure.add_subplot(grid[0, panels - 1]), shown)
        figure.canvas.draw()
        rgba = np.asarray(figure.canvas.buffer_rgba())  # type: ignore[attr-defined]
        return Image.fromarray(rgba[..., :3].copy())

    def _draw_picture(self, ax: Axes, picture: RgbdFrame, shown: _Step) -> None:
        """The picture (``crop`` of it), each seen cube outlined in its type's colour and each stack
        in white, the fingertip path and the move."""
        from matplotlib.patches import FancyArrowPatch, Rectangle

        camera = picture.camera
        u0, v0, u1, v1 = self.crop or self._crop([shown])
        ax.imshow(picture.colour, interpolation="antialiased")
        ax.set_xlim(u0, u1)
        ax.set_ylim(v1, v0)
        ax.set_axis_off()
        where = (u0 + 0.01 * (u1 - u0), v1 - 0.02 * (v1 - v0))
        ax.text(*where, shown.source, fontsize=6, color="white", va="bottom")
        outlines = self._outlines(shown)
        boxes = {id(cube): box for cube, box in outlines}
        for stack in _stacks([cube for cube, _ in outlines], self.cell.cube_edge_m):
            # White round each stack so that it shows on any background; each cube in its type's colour.
            corners = np.array([boxes[id(cube)] for cube in stack])
            b0, c0 = corners[:, :2].min(axis=0) - 1.5
            b1, c1 = corners[:, 2:].max(axis=0) + 1.5
            ax.add_patch(Rectangle((b0, c0), b1 - b0, c1 - c0, fill=False, lw=1.0, ec="white"))
            for cube in stack:
                b0, c0, b1, c1 = boxes[id(cube)]
                colour = np.array(rgb_of(self.cell, cube.type)) / 255
                ax.add_patch(Rectangle((b0, c0), b1 - b0, c1 - c0, fill=False, lw=0.7, ec=colour))
        if shown.trajectory is not None and shown.trajectory.tcp_positions:
            uv = project(camera, np.array(shown.trajectory.tcp_positions))
            ax.plot(uv[:, 0], uv[:, 1], color="yellow", lw=1.0, alpha=0.9)
        reply = shown.reply
        if reply is not None and reply.object is not None and reply.target is not None:
            (a, b) = project(camera, np.array([reply.object.position, reply.target.position]))
            if not (np.isnan(a).any() or np.isnan(b).any()):
                colour = "lime" if reply.action == "place" else "orange"
                arrow = FancyArrowPatch(tuple(a), tuple(b), arrowstyle="-|>", mutation_scale=10, lw=1.6)
                arrow.set_color(colour)
                ax.add_patch(arrow)

    def _outlines(self, shown: _Step) -> list[tuple[EntityMsg, tuple[float, float, float, float]]]:
        """The seen cubes (the cell's, without a frame) in front of the camera, with their boxes."""
        seen = shown.seen if shown.seen is not None else shown.cubes
        if shown.picture is None or seen is None:
            return []
        boxes = [(c, outline(shown.picture.camera, c, self.cell.cube_edge_m)) for c in seen.entities]
        return [(c, b) for c, b in boxes if b is not None]

    def _crop(self, steps: Sequence[_Step]) -> tuple[float, float, float, float]:
        """The part of the pictures (u0, v0, u1, v1) that holds every cube outlined, goal and target
        of ``steps``, with a margin, at the pictures' aspect and at least a third of them across: the
        cubes are a few pixels in the whole picture."""
        points: list[np.ndarray] = []
        first = steps[0].picture
        assert first is not None
        for shown in steps:
            assert shown.picture is not None
            points += [p for _, b in self._outlines(shown) for p in (np.array(b[:2]), np.array(b[2:]))]
            goals = shown.goals.entities if shown.goals is not None else []
            corners = [cube_corners(g, self.cell.cube_edge_m) for g in goals]
            if shown.reply is not None and shown.reply.target is not None:
                corners.append(np.array([shown.reply.target.position]))
            if corners:
                uv = project(shown.picture.camera, np.concatenate(corners))
                points += [p for p in uv if not np.isnan(p).any()]
        width, height = first.width, first.height
        if not points:
            return 0.0, 0.0, float(width), float(height)
        (u0, v0), (u1, v1) = np.min(points, axis=0), np.max(points, axis=0)
        aspect = width / height
        half_w = max((u1 - u0) / 2 * 1.25, (v1 - v0) / 2 * 1.25 * aspect, width / 6)
        half_w = min(half_w, width / 2)
        half_h = half_w / aspect
        cu = float(np.clip((u0 + u1) / 2, half_w, width - half_w))
        cv = float(np.clip((v0 + v1) / 2, half_h, height - half_h))
        return cu - half_w, cv - half_h, cu + half_w, cv + half_h

    def _draw_top(self, ax: Axes, shown: _Step) -> None:
        """Each stack as a square split into bands, its lowest cube at the bottom: cube stacks solid,
        goal stacks dashed, a goal's band solid where a cube of its type fills it (that cube is not
        drawn again) and pale where none does; the score of the node a move could take beside each
        stack (a stack's top cube, a goal stack's lowest open goal); the chosen stacks ringed black."""
        from matplotlib.patches import FancyArrowPatch, Rectangle

        cell, edge = self.cell, self.cell.cube_edge_m
        cubes = list(shown.cubes.entities) if shown.cubes is not None else []
        goals = list(shown.goals.entities) if shown.goals is not None else []
        reply = shown.reply
        filled = filled_goals(SceneGraph(entities=cubes), SceneGraph(entities=goals), edge)
        in_goals = {
            id(c)
            for c in cubes
            for g, full in zip(goals, filled, strict=True)
            if full and c.type == g.type and math.dist(c.position, g.position) < edge / 2
        }
        scores = {**(reply.object_scores if reply else {}), **(reply.goal_scores if reply else {})}
        chosen = {reply.object.id} if reply is not None and reply.object is not None else set()
        chosen |= {reply.goal.id} if reply is not None and reply.goal is not None else set()
        side = 2.2 * edge  # drawn larger than life: a band per cube must show
        ax.set_facecolor(np.array(cell.table_rgb) / 255)
        (x0, x1), (y0, y1) = cell.workspace_x_m, cell.workspace_y_m
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="white", lw=0.6, ls=":"))
        loose = [c for c in cubes if id(c) not in in_goals]
        full_of = {id(g): f for g, f in zip(goals, filled, strict=True)}
        for nodes, is_goal in ((goals, True), (loose, False)):
            for stack in _stacks(nodes, edge):
                cx, cy = stack[0].position[:2]
                band = side / len(stack)
                for level, node in enumerate(stack):
                    colour = np.array(rgb_of(cell, node.type)) / 255
                    alpha = 1.0 if not is_goal or full_of[id(node)] else 0.3
                    ax.add_patch(
                        Rectangle(
                            (cx - side / 2, cy - side / 2 + level * band), side, band,
                            fc=(*colour, alpha), ec=(0, 0, 0, 0.35), lw=0.3,
                        )
                    )  # fmt: skip
                ids = [goal_id(n) if is_goal else n.id for n in stack]
                picked = bool(chosen & set(ids))
                ax.add_patch(
                    Rectangle(
                        (cx - side / 2, cy - side / 2), side, side, fill=False,
                        ec="black" if picked else "white", lw=1.4 if picked else 0.7,
                        ls="--" if is_goal else "-",
                    )
                )  # fmt: skip
                open_ids = [i for i, n in zip(ids, stack, strict=True) if not full_of.get(id(n), True)]
                takes = open_ids[:1] if is_goal else ids[-1:]
                if takes and takes[0] in scores:
                    ax.text(
                        cx + side / 2 + 0.003, cy, f"{scores[takes[0]]:.2f}", fontsize=5.5, va="center",
                        color="black", fontweight="bold" if takes[0] in chosen else "normal",
                    )  # fmt: skip
        if reply is not None and reply.object is not None and reply.target is not None:
            start, end = reply.object.position[:2], reply.target.position[:2]
            colour = "green" if reply.action == "place" else "darkorange"
            ax.add_patch(
                FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=9, lw=1.3, color=colour)
            )
            if reply.action == "set_aside":
                ax.plot(*end, marker="x", color=colour, ms=5)
        if shown.trajectory is not None and shown.trajectory.tcp_positions:
            path = np.array(shown.trajectory.tcp_positions)
            ax.plot(path[:, 0], path[:, 1], color="yellow", lw=0.7, alpha=0.9)
        everything = cubes + goals
        ax.set_xlim(*_span(cell.workspace_x_m, [n.position[0] for n in everything], cell.table_x_m))
        ax.set_ylim(*_span(cell.workspace_y_m, [n.position[1] for n in everything], cell.table_y_m))
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title("top view: stacks bottom-up, goals dashed; scores", fontsize=6, pad=2)


def _stacks(nodes: Sequence[EntityMsg], edge: float) -> list[list[EntityMsg]]:
    """The nodes grouped into stacks (within half an edge across), each listed bottom-up."""
    stacks: list[list[EntityMsg]] = []
    for node in sorted(nodes, key=lambda n: n.position[2]):
        for stack in stacks:
            if math.dist(stack[0].position[:2], node.position[:2]) < edge / 2:
                stack.append(node)
                break
        else:
            stacks.append([node])
    return stacks


def _span(
    base: tuple[float, float], values: Sequence[float], limit: tuple[float, float], margin: float = 0.05
) -> tuple[float, float]:
    """``base`` widened by ``margin`` and to hold ``values``, within ``limit``."""
    low = min([base[0] - margin, *(v - margin for v in values)])
    high = max([base[1] + margin, *(v + margin for v in values)])
    return max(low, limit[0]), min(high, limit[1])


def _quantised(picture: PILImage.Image, colours: int) -> PILImage.Image:
    from PIL import Image

    return picture.quantize(colors=colours, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)


# --- the episode's set --------------------------------------------------------------------------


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
