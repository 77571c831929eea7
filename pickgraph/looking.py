"""Looking again: when the scene the cameras give cannot be right, views from other wrist poses.

A scene cannot be right when a cube is cut by a picture's border (a stack's top out of view is
one) or when its counts per type differ from what is expected (the memorised goal configuration:
each goal needs one object of its type). Then ``look_again`` asks for pictures of the wrist camera
from poses around the place in doubt (a cut cube; else every stack, from behind and the sides,
where a taller stack may hide a cube from the fixed camera), fuses them with what was seen (the
perception plugin's ``FusesViews``; a plugin without it reads the first picture only), and stops
when nothing is in doubt or the poses run out. Cut cubes are known where the plugin reports them
(``SeesCutCubes``). Any perception plugin works: only the Protocols of ``pickgraph.proto.plugins``
are used.
It says what it did, one line per picture. The caller takes the pictures (a simulated camera, or
the arm moved to the pose) and may decline a pose it cannot reach.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.cell import CellDescription, look_at, matrix_pose, pose_matrix
from pickgraph.proto.errors import CodedError
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph
from pickgraph.proto.motion import MotionRefusal
from pickgraph.proto.plugins import FusesViews, PerceptionPlugin, SeesCutCubes

TakePicture = Callable[[str, Pose], RgbdFrame | None]
"""(camera name, world pose of its link) -> the picture from there, or None where the arm cannot go."""

AZIMUTHS_DEG = (90.0, 0.0, 180.0, 45.0, 135.0)
"""Where to look from, around the target (degrees from the world's x axis): behind first (+y, the
far side from the default fixed camera), then the sides."""
SAME_CUBE_EDGES = 0.8
"""A cut cube this near (in edges) a whole cube of its type is that cube, seen whole elsewhere."""


class PerceptionFailed(Exception):
    """The perception plugin raised on one of the cameras' pictures (``call``, ``cause``)."""

    def __init__(self, call: str, cause: str) -> None:
        super().__init__(f"{call}() {cause}")
        self.call, self.cause = call, cause


@dataclass
class Seen:
    """What the views of one instant show: the whole cubes (``graph``), the cubes cut by a
    picture's border that no view saw whole (``cut``: view, cube), what was done (one line per
    extra picture) and what is still in doubt."""

    graph: SceneGraph
    cut: list[tuple[str, EntityMsg]] = field(default_factory=list)
    views: dict[str, list[str]] = field(default_factory=dict)
    """Entity id -> the views that saw it whole."""
    looks: list[str] = field(default_factory=list)
    doubts: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not self.doubts


def _where(position: Sequence[float] | np.ndarray) -> str:
    return ", ".join(f"{x:.3f}" for x in position)


def floating_cubes(graph: SceneGraph, cell: CellDescription) -> list[EntityMsg]:
    """The seen cubes that rest on nothing seen (``Scene.floating``, the one stacking rule): the
    cubes under them are out of view."""
    if not graph.entities:
        return []
    from pickgraph.policy.scene import Scene

    cubes = Scene.from_arrays(
        [e.id for e in graph.entities],
        len(graph.entities),
        np.array([e.type for e in graph.entities]),
        np.array([e.position for e in graph.entities]),
        np.tile([1.0, 0.0, 0.0, 0.0], (len(graph.entities), 1)),
        cell.cube_edge_m,
    )
    return [e for e, floating in zip(graph.entities, cubes.floating(cell.table_z_m), strict=True) if floating]


def doubts_of(seen: Seen, expected: dict[int, int] | None, cell: CellDescription | None = None) -> list[str]:
    """Why ``seen`` cannot be right: cut cubes, counts per type unlike ``expected``, and (with the
    ``cell``'s table) cubes that rest on nothing seen — the cubes under them are out of view."""
    out = [
        f"a type-{c.type} cube near ({_where(c.position)}) is cut by {view!r}'s border"
        for view, c in seen.cut
    ]
    for c in floating_cubes(seen.graph, cell) if cell is not None else []:
        out.append(f"a type-{c.type} cube at ({_where(c.position)}) rests on nothing seen")
    if expected is not None:
        counts = Counter(c.type for c in seen.graph.entities)
        for t in sorted(set(counts) | set(expected)):
            if counts[t] != expected.get(t, 0):
                out.append(f"type {t}: {counts[t]} seen, {expected.get(t, 0)} expected")
    return out


def wrist_link_poses(cell: CellDescription, camera: str, target: np.ndarray, distance: float) -> list[Pose]:
    """Poses of the wrist camera's link from which the camera looks at ``target`` from ``distance``
    metres, 55° above the horizon, from each of ``AZIMUTHS_DEG``."""
    spec = cell.camera(camera)
    if spec.mount_pose is None:
        raise ValueError(f"camera {camera!r} is not a wrist camera")
    camera_to_link = np.linalg.inv(pose_matrix(spec.mount_pose))
    elevation = math.radians(55.0)
    poses = []
    for azimuth in np.radians(AZIMUTHS_DEG):
        offset = distance * np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        position = tuple(float(v) for v in target + offset)
        camera_pose = look_at(position, tuple(float(v) for v in target))  # type: ignore[arg-type]
        poses.append(matrix_pose(pose_matrix(camera_pose) @ camera_to_link))
    return poses


def _targets(seen: Seen, cell: CellDescription) -> list[tuple[np.ndarray, float]]:
    """Where to look, with how far from: under each cube that rests on nothing seen (the middle of
    the column down to the table), each cut cube, then each stack (its middle; farther for taller
    stacks so that the picture holds it)."""
    targets = []
    for cube in floating_cubes(seen.graph, cell):
        height = cube.position[2] - cell.table_z_m
        targets.append((np.array([*cube.position[:2], cell.table_z_m + height / 2]), 0.3 + height))
    targets += [(np.array(c.position, dtype=float), 0.3) for _, c in seen.cut]
    stacks: list[list[np.ndarray]] = []
    for cube in seen.graph.entities:
        position = np.array(cube.position, dtype=float)
        for stack in stacks:
            if np.linalg.norm(stack[0][:2] - position[:2]) < 0.5 * cell.cube_edge_m:
                stack.append(position)
                break
        else:
            stacks.append([position])
    for stack in stacks:
        low, high = min(p[2] for p in stack), max(p[2] for p in stack)
        middle = np.array([stack[0][0], stack[0][1], 0.5 * (low + high)])
        targets.append((middle, 0.3 + (high - low)))
    return targets


@dataclass
class Reader:
    """The perception plugin as the cameras use it: one picture, or several fused (``FusesViews``);
    the cubes cut by a picture's border where the plugin says (``SeesCutCubes``). Its exceptions
    are ``PerceptionFailed``, but a fusion's ``views_disagree``, which leaves the new picture out."""

    perception: PerceptionPlugin
    edge: float

    @property
    def fuses(self) -> bool:
        return isinstance(self.perception, FusesViews)

    def read(self, name: str, frame: RgbdFrame) -> tuple[SceneGraph, list[tuple[str, EntityMsg]]]:
        """One picture: the whole cubes, and the cut ones by view."""
        try:
            if isinstance(self.perception, SeesCutCubes):
                whole, cut = self.perception.perceive_with_cut(frame)
            else:
                whole, cut = self.perception.perceive(frame), SceneGraph(entities=[])
        except Exception as exc:
            raise PerceptionFailed("perceive", f"raised {type(exc).__name__}: {exc}") from exc
        return whole, [(name, c) for c in cut.entities]

    def single(self, name: str, frame: RgbdFrame) -> Seen:
        """One picture as what was seen."""
        whole, cut = self.read(name, frame)
        views = {e.id: [name] for e in whole.entities}
        return Seen(whole, [(view, c) for view, c in cut if not self._seen_whole(whole, c)], views)

    def fuse(self, frames: list[tuple[str, RgbdFrame]], cut: list[tuple[str, EntityMsg]]) -> Seen:
        """Several pictures of one instant as one: the plugin's fusion, and the ``cut`` cubes no
        view saw whole. Raises the fusion's own exception where the views disagree."""
        assert isinstance(self.perception, FusesViews)
        try:
            graph, views = self.perception.perceive_views(frames)
        except Exception as exc:
            if isinstance(exc, CodedError) and exc.code == "views_disagree":
                raise
            raise PerceptionFailed("perceive_views", f"raised {type(exc).__name__}: {exc}") from exc
        return Seen(graph, [(view, c) for view, c in cut if not self._seen_whole(graph, c)], views)

    def _seen_whole(self, graph: SceneGraph, cube: EntityMsg) -> bool:
        for whole in graph.entities:
            gap = np.linalg.norm(np.subtract(whole.position, cube.position))
            if gap < 0.5 * self.edge or (whole.type == cube.type and gap < SAME_CUBE_EDGES * self.edge):
                return True
        return False


def look_again(
    perception: PerceptionPlugin,
    frames: list[tuple[str, RgbdFrame]],
    take: TakePicture,
    cell: CellDescription,
    expected: dict[int, int] | None = None,
    camera: str = "wrist",
    max_looks: int = 8,
) -> Seen:
    """Read the named ``frames`` with ``perception``; while the scene is in doubt and fewer than
    ``max_looks`` extra pictures were taken, take one from the next wrist pose (see the module's
    docstring) and fuse it in (a plugin without ``FusesViews`` reads the first frame only). The
    places to look at are chosen anew from what is known after each place's poses. Raises
    ``PerceptionFailed``."""
    edge = cell.cube_edge_m
    reader = Reader(perception, edge)
    if not reader.fuses:
        return reader.single(*frames[0])
    cut = [c for name, frame in frames for c in reader.read(name, frame)[1]]
    seen = reader.fuse(frames, cut) if len(frames) > 1 else reader.single(*frames[0])
    seen.doubts = doubts_of(seen, expected, cell)
    taken = 0
    looked_at: list[np.ndarray] = []  # the places looked at so far
    while not seen.complete and taken < max_looks:
        fresh = [
            (target, distance)
            for target, distance in _targets(seen, cell)
            if all(np.linalg.norm(target - other) > edge for other in looked_at)
        ]
        if not fresh:
            break
        target, distance = fresh[0]
        looked_at.append(target)
        for pose in wrist_link_poses(cell, camera, target, distance):
            if seen.complete or taken == max_looks:
                return seen
            frame = take(camera, pose)
            where = f"toward ({_where(target)})"
            if frame is None:
                seen.looks.append(f"{camera}: pose {where} declined (out of reach)")
                continue
            taken += 1
            name = f"{camera}#{taken}"
            new_cut = reader.read(name, frame)[1]
            try:
                fused = reader.fuse([*frames, (name, frame)], [*cut, *new_cut])
            except Exception as exc:  # a picture that cannot be of this instant is left out
                if not (isinstance(exc, CodedError) and exc.code == "views_disagree"):
                    raise
                seen.looks.append(f"{name}: looked {where}: left out, {exc}")
                continue
            frames, cut = [*frames, (name, frame)], [*cut, *new_cut]
            fused.looks, fused.doubts = seen.looks, doubts_of(fused, expected, cell)
            seen = fused
            seen.looks.append(
                f"{name}: looked {where}: {len(seen.graph.entities)} cubes, {len(seen.doubts)} in doubt"
            )
    return seen


PANDA_SHOULDER_M = (0.0, 0.0, 0.333)
PANDA_REACH_M = 0.8
"""The Panda reaches ~0.855 m from its shoulder; wrist poses beyond 0.8 m are declined."""


@dataclass
class Sight:
    """What the cell's cameras showed of one instant: the fixed camera's frame, and the scene read
    from it and any wrist pictures taken because the fixed view could not be right."""

    frame: RgbdFrame
    result: Seen

    @property
    def looked_again(self) -> bool:
        return bool(self.result.looks)


Camera = Callable[[str, Pose | None], RgbdFrame]
"""(camera name, world pose of its link; None for a fixed camera) -> the camera's picture: a cell's
renderer, or the ray caster of a scene graph (``CellCameras.ray_cast``)."""


@dataclass
class CellCameras:
    """A cell's cameras read by any perception plugin: the first fixed camera, and the wrist camera
    at any link pose within the Panda's reach above the table (only for a plugin that fuses views).
    Pictures are ray-cast from a scene graph (the cell description's cameras, with noise), or drawn
    by whatever ``Camera`` is given (a cell's renderer)."""

    cell: CellDescription
    perception: PerceptionPlugin
    colour_noise: float = 2.0
    depth_noise_m: float = 0.0005

    def ray_cast(self, graph: SceneGraph) -> Camera:
        """The cameras' pictures of ``graph`` (every entity drawn as a cube)."""
        from pickgraph.plugins.sim.camera import RayCastCamera

        def take(name: str, link_pose: Pose | None) -> RgbdFrame:
            camera = RayCastCamera.of(
                self.cell, name, link_pose, colour_noise=self.colour_noise, depth_noise_m=self.depth_noise_m
            )
            return camera.render(graph)

        return take

    def see(self, scene: SceneGraph | Camera, expected: dict[int, int] | None = None) -> Sight:
        """The fixed camera's picture (in a cell with a wrist camera only, the wrist's from
        ``survey_pose``), and wrist pictures while it is in doubt: of ``scene`` ray-cast, or taken
        by ``scene`` when it is a ``Camera``. Raises ``PerceptionFailed``."""
        camera = self.ray_cast(scene) if isinstance(scene, SceneGraph) else scene

        def take(name: str, link_pose: Pose) -> RgbdFrame | None:
            position = np.asarray(link_pose.position)
            reach = np.linalg.norm(position - np.asarray(PANDA_SHOULDER_M))
            if reach > PANDA_REACH_M or position[2] < self.cell.table_z_m + 0.05:
                return None
            try:
                return camera(name, link_pose)
            except MotionRefusal:  # a cell that moves the arm there found no way
                return None

        fixed, wrists = self.cell.fixed_cameras(), self.cell.wrist_cameras()
        if fixed:
            first = fixed[0].name
            frame = camera(first, None)
        elif wrists:
            first = wrists[0].name
            frame = camera(first, survey_pose(self.cell, first))
        else:
            raise ValueError("the cell description has no camera")
        if not wrists:  # nothing to look again with: the first view is all there is
            return Sight(frame, Reader(self.perception, self.cell.cube_edge_m).single(first, frame))
        return Sight(
            frame, look_again(self.perception, [(first, frame)], take, self.cell, expected, wrists[0].name)
        )


def survey_pose(cell: CellDescription, camera: str) -> Pose:
    """The pose of a wrist camera's link from which the camera looks down at the centre of the
    workspace from 0.5 m above the table and 0.25 m towards the robot (63° below the horizon), so
    that stacks show their sides: the 0.4 x 0.4 m workspace fits a 640 x 480 picture of the default
    wrist camera (67° across), and the Panda reaches the pose (0.45 m from its shoulder). How
    it reads goal configurations: docs/results.md, "Top-layer notes moved from docstrings (issue 23)"."""
    spec = cell.camera(camera)
    if spec.mount_pose is None:
        raise ValueError(f"camera {camera!r} is not a wrist camera")
    centre = np.array([sum(cell.workspace_x_m) / 2, sum(cell.workspace_y_m) / 2, cell.table_z_m], dtype=float)
    eye = centre + np.array([-0.25, 0.0, 0.5])
    camera_pose = look_at(tuple(float(v) for v in eye), tuple(float(v) for v in centre))  # type: ignore[arg-type]
    return matrix_pose(pose_matrix(camera_pose) @ np.linalg.inv(pose_matrix(spec.mount_pose)))


def infer_placed(
    graph: SceneGraph,
    expected: dict[int, int],
    placed: list[tuple[int, tuple[float, float, float]]],
    edge: float,
) -> list[EntityMsg]:
    """Cubes no view shows but the executed moves imply: for each type with fewer cubes seen than
    ``expected``, the places cubes of that type were put at (``placed``, in order) where no seen cube
    is, flagged ``inferred``, as many as are missing."""
    seen = Counter(e.type for e in graph.entities)
    positions = np.array([e.position for e in graph.entities]).reshape(-1, 3)
    out: list[EntityMsg] = []
    for t, want in sorted(expected.items()):
        missing = want - seen[t]
        for kind, where in placed:
            if missing <= 0:
                break
            if kind != t:
                continue
            if len(positions) and np.linalg.norm(positions - np.asarray(where), axis=1).min() < edge / 2:
                continue  # a cube is seen there
            out.append(
                EntityMsg(id=f"inferred{len(out)}", kind="object", type=t, position=where, inferred=True)
            )
            missing -= 1
    return out
