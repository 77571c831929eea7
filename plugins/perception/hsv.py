"""HSV colour + depth pose estimation of cubes: entry point ``hsv`` of ``pickgraph.perception``.

1. Every pixel with a depth is back-projected to the world (pinhole intrinsics, camera-to-world pose,
   OpenCV axes). The table is the median height of the unsaturated pixels (or ``table_z``).
2. Cube pixels are saturated, bright and above the table; each takes the type whose colour
   (``pickgraph.proto.world.TYPE_COLOURS_RGB``) is nearest in hue, if within ``hue_tolerance_deg``.
3. Cubes rest on the table or on each other, so a pixel's height tells which layer of cubes it lies
   in (a level pixel on a layer boundary is a top face, of the layer below). Pixels of one type in
   one layer are grouped by where they lie on the table, and a group as long or wide as several
   cubes (cubes side by side, as in a pyramid) is split into that many.
4. A cube whose top face is seen is placed at that face's centre, half an edge lower, turned by the
   face's yaw (modulo a quarter turn). A cube under another shows only side faces: its yaw is the
   one that lines them up, its centre half an edge behind them.

The estimator sees what one view shows: a cube hidden behind a taller stack is not reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn, yaw_quaternion
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.world import CUBE_EDGE_M, TYPE_COLOURS_RGB


def _hue_deg(rgb: tuple[int, int, int]) -> float:
    hsv = cv2.cvtColor(np.array([[rgb]], dtype=np.uint8), cv2.COLOR_RGB2HSV_FULL)[0, 0]
    return float(hsv[0]) * 360.0 / 256.0


@dataclass
class _Cube:
    type: int
    position: np.ndarray
    yaw: float


@dataclass
class HsvDepthPerception:
    """Options (all keyword): ``types`` (how many of the world's type colours to look for),
    ``hue_tolerance_deg``, ``min_saturation`` and ``min_value`` (0..255), ``min_pixels`` (smaller
    groups are noise), ``table_z`` (metres; None: measured in each frame)."""

    types: int = len(TYPE_COLOURS_RGB)
    hue_tolerance_deg: float = 11.0
    min_saturation: int = 90
    min_value: int = 40
    min_pixels: int = 12
    table_z: float | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.types <= len(TYPE_COLOURS_RGB):
            raise ValueError(f"types must be 1..{len(TYPE_COLOURS_RGB)}, got {self.types}")
        self._hues = np.array([_hue_deg(c) for c in TYPE_COLOURS_RGB[: self.types]])

    def perceive(self, frame: RgbdFrame) -> SceneGraph:
        points, valid = self._world_points(frame)
        hsv = cv2.cvtColor(frame.colour, cv2.COLOR_RGB2HSV_FULL)
        vivid = (hsv[..., 1] >= self.min_saturation) & (hsv[..., 2] >= self.min_value) & valid
        table_z = self.table_z if self.table_z is not None else self._table_height(points, valid & ~vivid)
        candidates = vivid & (points[..., 2] - table_z > 0.15 * CUBE_EDGE_M)
        if not candidates.any():
            return SceneGraph(entities=[])
        # The rest looks only at the box around the candidate pixels (a margin for _flat's stencil).
        rows, cols = np.flatnonzero(candidates.any(axis=1)), np.flatnonzero(candidates.any(axis=0))
        box = (slice(max(rows[0] - 3, 0), rows[-1] + 4), slice(max(cols[0] - 3, 0), cols[-1] + 4))
        points, candidates, hue = points[box], candidates[box], hsv[box][..., 0]
        height = points[..., 2] - table_z
        hue_deg = hue[candidates].astype(float) * 360.0 / 256.0
        gap = np.abs((hue_deg[:, None] - self._hues + 180.0) % 360.0 - 180.0)
        typed = candidates.copy()
        typed[candidates] = gap.min(axis=1) <= self.hue_tolerance_deg
        nearest = np.zeros(candidates.shape, dtype=np.int64)
        nearest[candidates] = np.argmin(gap, axis=1)
        # A top face lies on a layer boundary and belongs to the cube below it; a side face lies
        # within its layer. Pixels near a boundary that are not level (face edges) could be either:
        # they are left out.
        on_boundary = np.abs(height - np.round(height / CUBE_EDGE_M) * CUBE_EDGE_M) < 0.15 * CUBE_EDGE_M
        top = typed & on_boundary & _flat(points, baseline=max(2, round(frame.width / 320)))
        typed &= top | ~on_boundary
        camera_xy = np.asarray(frame.camera.pose.position[:2], dtype=float)
        # From here on only the cube pixels, as flat arrays.
        xy, is_top, pixel_type, level = points[typed][:, :2], top[typed], nearest[typed], height[typed]
        pixel_layer = np.where(is_top, np.round(level / CUBE_EDGE_M) - 1, np.floor(level / CUBE_EDGE_M))
        pixel_layer = pixel_layer.astype(int)
        cubes: list[_Cube] = []
        for t, k in sorted(set(zip(pixel_type.tolist(), pixel_layer.tolist(), strict=True))):
            chosen = (pixel_type == t) & (pixel_layer == k)
            cubes += self._cubes_in(xy[chosen], is_top[chosen], k, t, table_z, camera_xy)
        cubes.sort(key=lambda c: (round(c.position[0], 3), round(c.position[1], 3), c.position[2]))
        return SceneGraph(
            entities=[
                EntityMsg(
                    id=f"c{n}",
                    kind="object",
                    type=c.type,
                    position=tuple(float(x) for x in c.position),  # type: ignore[arg-type]
                    orientation=yaw_quaternion(c.yaw),
                )
                for n, c in enumerate(cubes)
            ]
        )

    @staticmethod
    def _world_points(frame: RgbdFrame) -> tuple[np.ndarray, np.ndarray]:
        """World points [H, W, 3] (float32: a 4K frame stays a few hundred MB) and where depth is valid."""
        k, pose = frame.camera.intrinsics, frame.camera.pose
        depth = frame.depth_m()
        valid = np.isfinite(depth) & (depth > 0)
        across = ((np.arange(frame.width, dtype=np.float32) - k.cx) / k.fx)[None, :]
        down = ((np.arange(frame.height, dtype=np.float32) - k.cy) / k.fy)[:, None]
        camera = np.stack([across * depth, down * depth, depth], axis=-1)
        rotation = quaternion_to_matrix(pose.orientation).astype(np.float32)
        return camera @ rotation.T + np.asarray(pose.position, dtype=np.float32), valid

    @staticmethod
    def _table_height(points: np.ndarray, background: np.ndarray) -> float:
        if background.sum() < 100:
            raise ValueError("cannot find the table: too few background pixels with depth")
        return float(np.median(points[..., 2][background]))

    def _cubes_in(
        self, xy: np.ndarray, is_top: np.ndarray, layer: int, t: int, table_z: float, camera_xy: np.ndarray
    ) -> list[_Cube]:
        """The cubes of type ``t`` in one layer, from its pixels (where they lie on the table, and which
        are top faces), grouped by place: two such cubes cannot overlap, while their faces seen from
        one camera need not touch in the image."""
        out = []
        centre_z = table_z + (layer + 0.5) * CUBE_EDGE_M
        for members in _footprints(xy):
            if len(members) < self.min_pixels:
                continue
            parts, group_yaw = _split_cubes(members, xy)
            for part in parts:
                face = xy[part][is_top[part]]
                if len(face) >= self.min_pixels and _area(face) > 0.5 * CUBE_EDGE_M**2:
                    centre, yaw = face.mean(axis=0), _face_yaw(face)
                else:  # under another cube (or a corner of its top face showing): its sides tell
                    yaw = group_yaw if len(parts) == 1 else _side_yaw(xy[part])
                    centre = _centre_behind_faces(xy[part], yaw, camera_xy)
                out.append(_Cube(t, np.array([*centre, centre_z]), yaw))
        return out


def _axes(yaw: float) -> np.ndarray:
    """Columns: a cube's horizontal axes at ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _split_cubes(members: np.ndarray, xy: np.ndarray) -> tuple[list[np.ndarray], float]:
    """One group's points per cube: as many cubes as its extent along the cubes' axes holds; and
    the group's yaw (``_side_yaw`` of all its points)."""
    points = xy[members]
    yaw = _side_yaw(points)
    along = points @ _axes(yaw)
    low, high = np.percentile(along, [2, 98], axis=0)
    k = int(np.prod(np.maximum(1, np.round((high - low) / CUBE_EDGE_M))))
    if k == 1 or len(points) < 3 * k:
        return [members], yaw
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-6)
    _, labels, _ = cv2.kmeans(points.astype(np.float32), k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    return [members[labels.ravel() == j] for j in range(k)], yaw


def _centre_behind_faces(xy: np.ndarray, yaw: float, camera_xy: np.ndarray) -> np.ndarray:
    """The centre of a cube from points of its side faces. Along each of the cube's axes, a face
    seen squarely shows as many points at one coordinate: the centre is half an edge behind it, away
    from the camera. Along an axis no face shows that way, the middle of the points' extent."""
    axes = _axes(yaw)
    along = xy @ axes
    toward_camera = (camera_xy - xy.mean(axis=0)) @ axes
    centre = np.empty(2)
    for k in range(2):
        bins = np.floor(along[:, k] / 1e-3).astype(int)
        counts = np.bincount(bins - bins.min())
        if counts.max() >= 0.25 * len(xy):
            face = (np.argmax(counts) + bins.min() + 0.5) * 1e-3
            centre[k] = face - math.copysign(0.5 * CUBE_EDGE_M, toward_camera[k])
        else:
            low, high = np.percentile(along[:, k], [2, 98])
            centre[k] = 0.5 * (low + high)
    return axes @ centre


def _flat(points: np.ndarray, baseline: int) -> np.ndarray:
    """Pixels where the surface is level (a top face): to each of the points ``baseline`` pixels up,
    down, left and right in the image the height changes by less than half the horizontal distance
    (plus 0.2 mm of depth noise). On a side face it changes by more than the horizontal distance,
    however near or far. Each neighbour counts on its own, so that a stencil reaching over an edge
    onto another surface cannot make a steep pixel look level. ``baseline`` grows with the image so
    that it spans about the same angle (2 pixels at 640 wide)."""
    b = baseline
    padded = np.pad(np.nan_to_num(points, nan=-1.0), ((b, b), (b, b), (0, 0)), "edge")
    centre = padded[b:-b, b:-b]
    level = np.ones(points.shape[:2], dtype=bool)
    height, width = points.shape[:2]
    for rows, cols in (
        (slice(0, height), slice(b, b + width)),
        (slice(2 * b, None), slice(b, b + width)),
        (slice(b, b + height), slice(0, width)),
        (slice(b, b + height), slice(2 * b, None)),
    ):
        step = padded[rows, cols] - centre
        level &= np.abs(step[..., 2]) < 0.5 * np.hypot(step[..., 0], step[..., 1]) + 2e-4
    return level


def _footprints(xy: np.ndarray) -> list[np.ndarray]:
    """Indices of ``xy`` grouped into patches that touch on a grid of an eighth of an edge."""
    cell = CUBE_EDGE_M / 8
    cells = np.floor(xy / cell).astype(int)
    cells -= cells.min(axis=0) - 1
    grid = np.zeros(cells.max(axis=0) + 2, dtype=np.uint8)
    grid[cells[:, 0], cells[:, 1]] = 1
    grid = cv2.dilate(grid, np.ones((3, 3), np.uint8))
    count, labels = cv2.connectedComponents(grid, connectivity=8)
    of_point = labels[cells[:, 0], cells[:, 1]]
    return [np.flatnonzero(of_point == label) for label in range(1, count)]


def _area(xy: np.ndarray) -> float:
    """The table area that points ``xy`` cover, on a grid of a tenth of an edge."""
    cell = CUBE_EDGE_M / 10
    return len(np.unique(np.floor(xy / cell).astype(int), axis=0)) * cell * cell


def _face_yaw(xy: np.ndarray) -> float:
    """The yaw of a square face from its points, in [-pi/4, pi/4). Over a filled square turned by
    ``yaw``, the fourth-order moment sum (z - mean)^4 (z = x + iy) points along -exp(4i yaw)
    (for yaw 0 it is sum x^4 - 6 x^2 y^2 + y^4 < 0): the yaw is the angle of minus it, over four."""
    z = (xy[:, 0] - xy[:, 0].mean()) + 1j * (xy[:, 1] - xy[:, 1].mean())
    return wrap_quarter_turn(float(np.angle(-np.sum(z**4))) / 4.0)


_TURN_YAWS = np.radians(np.arange(-45.0, 45.0, 1.0))
_TURNS = np.stack([np.stack([np.cos(_TURN_YAWS), -np.sin(_TURN_YAWS)], -1),
                   np.stack([np.sin(_TURN_YAWS), np.cos(_TURN_YAWS)], -1)], -2)  # fmt: skip
"""The yaws ``_side_yaw`` tries, a quarter turn in 1° steps, and their rotations [turns, 2, 2]."""


def _side_yaw(xy: np.ndarray) -> float:
    """The yaw of a cube from points of its side faces: seen from above they lie on one or two
    perpendicular lines, which collapse to single values along the cube's own axes. The yaw (modulo
    a quarter turn, in 1° steps) is the one that packs the points into the fewest 1 mm bins."""
    if len(xy) < 5:
        return 0.0
    along = (xy - xy.mean(axis=0)) @ _TURNS  # [turns, point, axis]
    bins = np.floor(along * 1e3).astype(np.int64)  # 1 mm bins
    bins -= bins.min(axis=1, keepdims=True)
    width = int(bins.max()) + 1
    rows = np.arange(bins.shape[0] * 2).reshape(-1, 1, 2)  # one histogram per turn and axis
    counts = np.bincount((bins + rows * width).ravel(), minlength=rows.size * width)
    score = counts.reshape(-1, 2, width).max(axis=2).sum(axis=1)
    return float(_TURN_YAWS[np.argmax(score)])
