"""Looking again: when the scene the cameras give cannot be right, views from other wrist poses.

A scene cannot be right when a cube is cut by a picture's border (a stack's top out of view is
one) or when its counts per type differ from what is expected (the memorised goal configuration:
each goal needs one object of its type). Then ``look_again`` asks for pictures of the wrist camera
from poses around the place in doubt (a cut cube; else every stack, from behind and the sides,
where a taller stack may hide a cube from the fixed camera), fuses them with what was seen
(``pickgraph.plugins.perception.fusion``), and stops when nothing is in doubt or the poses run out.
It says what it did, one line per picture. The caller takes the pictures (a simulated camera, or
the arm moved to the pose) and may decline a pose it cannot reach.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pickgraph.plugins.motion.kinematics import MotionError
from pickgraph.plugins.perception.fusion import FusedCube, FusedScene, ViewsDisagree, fuse
from pickgraph.plugins.perception.hsv import HsvDepthPerception, Reading
from pickgraph.proto.cell import CellDescription, look_at, matrix_pose, pose_matrix
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import EntityMsg, Pose, SceneGraph

TakePicture = Callable[[str, Pose], RgbdFrame | None]
"""(camera name, world pose of its link) -> the picture from there, or None where the arm cannot go."""

AZIMUTHS_DEG = (90.0, 0.0, 180.0, 45.0, 135.0)
"""Where to look from, around the target (degrees from the world's x axis): behind first (+y, the
far side from the default fixed camera), then the sides."""


@dataclass
class LookResult:
    """The fused scene, what was done (one line per extra picture) and what is still in doubt."""

    scene: FusedScene
    looks: list[str] = field(default_factory=list)
    doubts: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not self.doubts


def floating_cubes(scene: FusedScene, cell: CellDescription) -> list[FusedCube]:
    """The seen cubes that rest on nothing seen (``Scene.floating``, the one stacking rule): the
    cubes under them are out of view."""
    if not scene.cubes:
        return []
    from pickgraph.policy.scene import Scene

    cubes = Scene.from_arrays(
        [f"c{k}" for k in range(len(scene.cubes))],
        len(scene.cubes),
        np.array([c.type for c in scene.cubes]),
        np.array([c.position for c in scene.cubes]),
        np.tile([1.0, 0.0, 0.0, 0.0], (len(scene.cubes), 1)),
        cell.cube_edge_m,
    )
    return [c for c, floating in zip(scene.cubes, cubes.floating(cell.table_z_m), strict=True) if floating]


def doubts_of(
    scene: FusedScene, expected: dict[int, int] | None, cell: CellDescription | None = None
) -> list[str]:
    """Why ``scene`` cannot be right: cut cubes, counts per type unlike ``expected``, and (with the
    ``cell``'s table) cubes that rest on nothing seen — the cubes under them are out of view."""
    out = [
        f"a type-{c.type} cube near ({', '.join(f'{x:.3f}' for x in c.position)}) is cut by {view!r}'s border"
        for view, c in scene.cut
    ]
    for c in floating_cubes(scene, cell) if cell is not None else []:
        where = ", ".join(f"{x:.3f}" for x in c.position)
        out.append(f"a type-{c.type} cube at ({where}) rests on nothing seen")
    if expected is not None:
        seen = Counter(c.type for c in scene.cubes)
        for t in sorted(set(seen) | set(expected)):
            if seen[t] != expected.get(t, 0):
                out.append(f"type {t}: {seen[t]} seen, {expected.get(t, 0)} expected")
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


def _targets(scene: FusedScene, cell: CellDescription) -> list[tuple[np.ndarray, float]]:
    """Where to look, with how far from: under each cube that rests on nothing seen (the middle of
    the column down to the table), each cut cube, then each stack (its middle; farther for taller
    stacks so that the picture holds it)."""
    targets = []
    for cube in floating_cubes(scene, cell):
        height = cube.position[2] - cell.table_z_m
        targets.append((np.array([*cube.position[:2], cell.table_z_m + height / 2]), 0.3 + height))
    targets += [(c.position.copy(), 0.3) for _, c in scene.cut]
    stacks: list[list[np.ndarray]] = []
    for cube in scene.cubes:
        for stack in stacks:
            if np.linalg.norm(stack[0][:2] - cube.position[:2]) < 0.5 * cell.cube_edge_m:
                stack.append(cube.position)
                break
        else:
            stacks.append([cube.position])
    for stack in stacks:
        low, high = min(p[2] for p in stack), max(p[2] for p in stack)
        middle = np.array([stack[0][0], stack[0][1], 0.5 * (low + high)])
        targets.append((middle, 0.3 + (high - low)))
    return targets


def look_again(
    perception: HsvDepthPerception,
    frames: list[tuple[str, RgbdFrame]],
    take: TakePicture,
    expected: dict[int, int] | None = None,
    camera: str = "wrist",
    max_looks: int = 8,
) -> LookResult:
    """Fuse the named ``frames``; while the scene is in doubt and fewer than ``max_looks`` extra
    pictures were taken, take one from the next wrist pose (see the module's docstring). The
    places to look at are chosen anew from what is known after each place's poses."""
    cell, edge = perception.cell, perception.cell.cube_edge_m
    readings: list[tuple[str, Reading]] = [(name, perception.read(frame)) for name, frame in frames]
    result = LookResult(fuse(readings, edge))
    result.doubts = doubts_of(result.scene, expected, cell)
    taken = 0
    looked_at: list[np.ndarray] = []  # the places looked at so far
    while not result.complete and taken < max_looks:
        fresh = [
            (target, distance)
            for target, distance in _targets(result.scene, cell)
            if all(np.linalg.norm(target - other) > edge for other in looked_at)
        ]
        if not fresh:
            break
        target, distance = fresh[0]
        looked_at.append(target)
        for pose in wrist_link_poses(cell, camera, target, distance):
            if result.complete or taken == max_looks:
                return result
            frame = take(camera, pose)
            where = f"toward ({', '.join(f'{x:.3f}' for x in target)})"
            if frame is None:
                result.looks.append(f"{camera}: pose {where} declined (out of reach)")
                continue
            taken += 1
            name = f"{camera}#{taken}"
            reading = (name, perception.read(frame))
            try:
                fused = fuse([*readings, reading], edge)
            except ViewsDisagree as exc:  # a picture that cannot be of this instant is left out
                result.looks.append(f"{name}: looked {where}: left out, {exc}")
                continue
            readings.append(reading)
            result.scene = fused
            result.doubts = doubts_of(result.scene, expected, cell)
            result.looks.append(
                f"{name}: looked {where}: {len(result.scene.cubes)} cubes, {len(result.doubts)} in doubt"
            )
    return result


PANDA_SHOULDER_M = (0.0, 0.0, 0.333)
PANDA_REACH_M = 0.8
"""The Panda reaches ~0.855 m from its shoulder; wrist poses beyond 0.8 m are declined."""


@dataclass
class Sight:
    """What the cell's cameras showed of one instant: the fixed camera's frame, and the scene fused
    from it and any wrist pictures taken because the fixed view could not be right."""

    frame: RgbdFrame
    result: LookResult

    @property
    def looked_again(self) -> bool:
        return bool(self.result.looks)


Camera = Callable[[str, Pose | None], RgbdFrame]
"""(camera name, world pose of its link; None for a fixed camera) -> the camera's picture: a cell's
renderer, or the ray caster of a scene graph (``CellCameras.ray_cast``)."""


@dataclass
class CellCameras:
    """A cell's cameras: the first fixed camera, and the wrist camera at any link pose within the
    Panda's reach above the table. Pictures are ray-cast from a scene graph (the cell description's
    cameras, with noise), or drawn by whatever ``Camera`` is given (a cell's renderer)."""

    cell: CellDescription
    perception: HsvDepthPerception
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
        by ``scene`` when it is a ``Camera``."""
        camera = self.ray_cast(scene) if isinstance(scene, SceneGraph) else scene

        def take(name: str, link_pose: Pose) -> RgbdFrame | None:
            position = np.asarray(link_pose.position)
            reach = np.linalg.norm(position - np.asarray(PANDA_SHOULDER_M))
            if reach > PANDA_REACH_M or position[2] < self.cell.table_z_m + 0.05:
                return None
            try:
                return camera(name, link_pose)
            except MotionError:  # a cell that moves the arm there found no way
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
        if not wrists:  # nothing to look again with: the fixed view is all there is
            return Sight(
                frame, LookResult(fuse([(first, self.perception.read(frame))], self.cell.cube_edge_m))
            )
        return Sight(frame, look_again(self.perception, [(first, frame)], take, expected, wrists[0].name))


def survey_pose(cell: CellDescription, camera: str) -> Pose:
    """The pose of a wrist camera's link from which the camera looks down at the centre of the
    workspace from 0.5 m above the table and 0.25 m towards the robot (63° below the horizon), so
    that stacks show their sides: the 0.4 x 0.4 m workspace fits a 640 x 480 picture of the default
    wrist camera (67° across), and the Panda reaches the pose (0.45 m from its shoulder). Of 40
    goal configurations of 3-12 cubes of 2.5 cm, it read all 40 from this picture alone; from
    0.55 m above, 0.12 m back, it needed 6 more pictures (tests/test_closed_loop.py checks 4)."""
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
