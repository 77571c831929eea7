"""HSV colour + depth pose estimation of cubes: entry point ``hsv`` of ``pickgraph.perception``.

The cell description (``pickgraph.proto.cell``) gives the cube edge, the type palette and the
table's colour; nothing here keeps its own copy.

1. Each pixel's height above the world's floor comes from its depth (pinhole intrinsics,
   camera-to-world pose, OpenCV axes). The table is the most common height (or ``table_z``).
2. White balance: the table pixels' median colour is mapped onto the cell's ``table_rgb`` by one
   gain per channel, which undoes the colour and brightness of the light (a camera's sRGB values
   are a power of linear light, so a gain on linear light is a gain on them too).
3. Cube pixels are saturated, bright and above the table; each takes the palette type nearest in
   hue, if within the tolerance (at most half the hue gap to the next palette colour).
4. Cubes rest on the table or on each other, so a pixel's height tells which layer of cubes it lies
   in (a level pixel on a layer boundary is a top face, of the layer below). Pixels of one type in
   one layer are grouped by where they lie on the table; groups that fit in one cube's footprint
   together are one cube seen in pieces (a stack in front hides its middle), and a group as long
   or wide as several cubes (cubes side by side, as in a pyramid) is split into that many.
5. A cube whose top face is seen is placed at that face's centre, half an edge lower, turned by the
   face's yaw (modulo a quarter turn). A cube under another shows only side faces: its yaw is the
   one that lines them up, its centre half an edge behind them.
6. A cube with a pixel on the picture's border may lie partly outside it: its pose cannot be
   trusted, so it is left out of the scene graph and reported in ``Reading.cut``.

The estimator sees what one view shows: a cube hidden behind a taller stack is not reported
(``pickgraph.plugins.perception.fusion`` merges several views).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from pickgraph.proto.cell import CellDescription, hue_gap_deg
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn, yaw_quaternion
from pickgraph.proto.messages import EntityMsg, SceneGraph

MIN_TABLE_PIXELS = 100
"""Fewer pixels at the table's height than this (in the samples that measure its height and its
colour): no table in view."""


@dataclass(frozen=True)
class SeenCube:
    """One cube read from a frame: its type, centre (world, metres), yaw (modulo a quarter turn),
    how many pixels showed it, and whether it touches the picture's border (``cut``)."""

    type: int
    position: np.ndarray
    yaw: float
    pixels: int
    cut: bool = False

    def entity(self, name: str) -> EntityMsg:
        return EntityMsg(
            id=name,
            kind="object",
            type=self.type,
            position=tuple(float(x) for x in self.position),  # type: ignore[arg-type]
            orientation=yaw_quaternion(self.yaw),
        )


@dataclass(frozen=True)
class Reading:
    """What one frame shows: the whole cubes, the cubes cut by the border, the table height and
    the white-balance gains (RGB) that were applied."""

    cubes: list[SeenCube]
    cut: list[SeenCube]
    table_z: float
    gains: tuple[float, float, float]

    def graph(self) -> SceneGraph:
        return SceneGraph(entities=[c.entity(f"c{n}") for n, c in enumerate(self.cubes)])


@dataclass
class HsvDepthPerception:
    """Options (all keyword): ``cell`` (the cell description; default today's world), ``n_types``
    (how many palette types the model knows; default all; ``types`` is its old name),
    ``hue_tolerance_deg`` (at most; each type's is also at most half its hue gap to the next
    palette colour), ``min_saturation`` and ``min_value`` (0..255, after white balance),
    ``min_pixels`` (smaller groups are noise), ``table_z`` (metres; None: measured in each frame),
    ``white_balance`` (from the table; default on)."""

    cell: CellDescription = field(default_factory=CellDescription.default)
    n_types: int | None = None
    types: int | None = None
    hue_tolerance_deg: float = 11.0
    min_saturation: int = 90
    min_value: int = 40
    min_pixels: int = 12
    table_z: float | None = None
    white_balance: bool = True

    def __post_init__(self) -> None:
        if self.types is not None and self.n_types is not None and self.types != self.n_types:
            raise ValueError(f"types ({self.types}) is the old name of n_types ({self.n_types}): give one")
        count = self.n_types if self.n_types is not None else self.types
        palette = self.cell.palette
        count = len(palette) if count is None else count
        if not 1 <= count <= len(palette):
            raise ValueError(f"types must be 1..{len(palette)} (the cell's palette), got {count}")
        self.n_types = count
        hues = [c.hue_deg for c in palette]
        self._hues = np.array(hues[:count])
        self._tolerances = np.array(
            [
                min(
                    [self.hue_tolerance_deg] + [0.5 * hue_gap_deg(h, o) for j, o in enumerate(hues) if j != i]
                )
                for i, h in enumerate(hues[:count])
            ]
        )
        self._edge = self.cell.cube_edge_m
        self._table_rgb = np.array(self.cell.table_rgb, dtype=np.float64)

    def perceive(self, frame: RgbdFrame) -> SceneGraph:
        return self.read(frame).graph()

    def perceive_views(self, frames: list[tuple[str, RgbdFrame]]) -> tuple[SceneGraph, dict[str, list[str]]]:
        """Named frames of one instant fused into one scene graph, and per entity id the views that
        saw it (``pickgraph.plugins.perception.fusion``; raises ``ViewsDisagree``, code
        ``views_disagree``, for frames that cannot show one instant). The service calls this, where
        a plugin has it, for a FrameSet."""
        from pickgraph.plugins.perception.fusion import perceive_views

        fused = perceive_views(self, frames)
        return fused.graph(), fused.views()

    def read(self, frame: RgbdFrame) -> Reading:
        """Every cube the frame shows, the cut ones apart."""
        edge = self._edge
        pose = frame.camera.pose
        back = BackProjection.of(frame)
        # Heights (cheap: one row of the rotation) of every other pixel of every other row for the
        # table, its colour and where cubes are; of every pixel there; full points of cube pixels.
        half = (slice(None, None, 2), slice(None, None, 2))
        z = back.heights(*half)
        valid = np.isfinite(z)
        table_z = self.table_z if self.table_z is not None else table_height(z, valid, edge)
        with np.errstate(invalid="ignore"):
            above = z - table_z > 0.15 * edge
            on_table = np.abs(z - table_z) < 0.15 * edge
        if self.white_balance:
            gains = white_balance_gains(np.ascontiguousarray(frame.colour[half]), on_table, self._table_rgb)
        else:
            gains = np.ones(3)
        gain_tuple = (float(gains[0]), float(gains[1]), float(gains[2]))
        empty = Reading([], [], table_z, gain_tuple)
        if not above.any():
            return empty
        # Colours only in the box around the pixels above the table (a sample's step of margin).
        rows, cols = np.flatnonzero(above.any(axis=1)), np.flatnonzero(above.any(axis=0))
        r0, c0 = max(2 * int(rows[0]) - 2, 0), max(2 * int(cols[0]) - 2, 0)
        box = (slice(r0, 2 * int(rows[-1]) + 3), slice(c0, 2 * int(cols[-1]) + 3))
        with np.errstate(invalid="ignore"):
            above = back.heights(*box) - table_z > 0.15 * edge
        colour = np.ascontiguousarray(frame.colour[box])
        if self.white_balance:
            colour = balanced(colour, gains)
        hsv = cv2.cvtColor(colour, cv2.COLOR_RGB2HSV_FULL)
        candidates = (hsv[..., 1] >= self.min_saturation) & (hsv[..., 2] >= self.min_value) & above
        box_rows, box_cols = np.nonzero(candidates)
        if len(box_rows) == 0:
            return empty
        hue_deg = hsv[box_rows, box_cols, 0].astype(np.float32) * np.float32(360.0 / 256.0)
        gap = np.abs((hue_deg[:, None] - self._hues + 180.0) % 360.0 - 180.0)
        pixel_type = np.argmin(gap, axis=1)
        typed = gap[np.arange(len(gap)), pixel_type] <= self._tolerances[pixel_type]
        pixel_rows, pixel_cols, pixel_type = box_rows[typed] + r0, box_cols[typed] + c0, pixel_type[typed]
        points = back.points(pixel_rows, pixel_cols)
        level = points[:, 2] - table_z
        # A top face lies on a layer boundary and belongs to the cube below it; a side face lies
        # within its layer. Pixels near a boundary that are not level (face edges) could be either:
        # they are left out.
        on_boundary = np.abs(level - np.round(level / edge) * edge) < 0.15 * edge
        baseline = max(2, round(frame.width / 320))
        is_top = np.zeros(len(points), dtype=bool)
        rows, cols = pixel_rows[on_boundary], pixel_cols[on_boundary]
        is_top[on_boundary] = _level(back, rows, cols, points[on_boundary], baseline)
        keep = is_top | ~on_boundary
        pixel_rows, pixel_cols, pixel_type = pixel_rows[keep], pixel_cols[keep], pixel_type[keep]
        xy, is_top, level = points[keep, :2].astype(np.float64), is_top[keep], level[keep]
        # A cube with pixels this near the border may be cut (the level test's reach, and one more).
        margin = baseline + 1
        border = (np.minimum(pixel_rows, frame.height - 1 - pixel_rows) < margin) | (
            np.minimum(pixel_cols, frame.width - 1 - pixel_cols) < margin
        )
        pixel_layer = np.where(is_top, np.round(level / edge) - 1, np.floor(level / edge)).astype(int)
        camera_xy = np.asarray(pose.position[:2], dtype=float)
        cubes: list[SeenCube] = []
        for t, layer in sorted(set(zip(pixel_type.tolist(), pixel_layer.tolist(), strict=True))):
            chosen = np.flatnonzero((pixel_type == t) & (pixel_layer == layer))
            cubes += self._cubes_in(xy, is_top, border, chosen, layer, t, table_z, camera_xy)
        cubes.sort(key=lambda c: (round(c.position[0], 3), round(c.position[1], 3), c.position[2]))
        return Reading([c for c in cubes if not c.cut], [c for c in cubes if c.cut], table_z, gain_tuple)

    def _cubes_in(
        self,
        xy: np.ndarray,
        is_top: np.ndarray,
        border: np.ndarray,
        chosen: np.ndarray,
        layer: int,
        t: int,
        table_z: float,
        camera_xy: np.ndarray,
    ) -> list[SeenCube]:
        """The cubes of type ``t`` in one layer, from its pixels ``chosen`` (indices into the flat
        arrays: where they lie on the table, which are top faces, which on the border), grouped by
        place: two such cubes cannot overlap, while their faces seen from one camera need not touch
        in the image."""
        edge = self._edge
        out = []
        centre_z = table_z + (layer + 0.5) * edge
        groups = _merge_pieces([chosen[g] for g in _footprints(xy[chosen], edge)], xy, edge)
        for members in groups:
            if len(members) < self.min_pixels:
                continue
            parts, group_yaw = _split_cubes(members, xy, edge)
            for part in parts:
                face = xy[part][is_top[part]]
                if len(face) >= self.min_pixels and _area(face, edge) > 0.5 * edge**2:
                    centre, yaw = face.mean(axis=0), _face_yaw(face)
                else:  # under another cube (or a corner of its top face showing): its sides tell
                    yaw = group_yaw if len(parts) == 1 else _side_yaw(xy[part], edge)
                    centre = _centre_behind_faces(xy[part], yaw, camera_xy, edge)
                cut = bool(border[part].any())
                out.append(SeenCube(t, np.array([*centre, centre_z]), yaw, len(part), cut))
        return out


def white_balance_gains(colour: np.ndarray, on_table: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-channel gains that make the median colour of the pixels ``on_table`` the ``reference``
    (the cell's ``table_rgb``); no gain without enough table in view."""
    if np.count_nonzero(on_table) < MIN_TABLE_PIXELS:
        return np.ones(3)
    mask = on_table.view(np.uint8)
    median = np.array(
        [median_of_histogram(cv2.calcHist([colour], [c], mask, [256], [0, 256])) for c in range(3)]
    )
    return np.asarray(np.clip(reference / np.maximum(median, 1.0), 0.2, 8.0))


def balanced(colour: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``colour`` (uint8 RGB, contiguous) times per-channel ``gains``, clipped (one table lookup)."""
    lut = np.clip(np.round(np.arange(256.0)[:, None] * gains[None, :]), 0, 255).astype(np.uint8)
    return np.asarray(cv2.LUT(colour, lut.reshape(1, 256, 3)))


def table_height(z: np.ndarray, valid: np.ndarray, edge: float) -> float:
    """The table's height from heights ``z`` (a sample of the picture): the most common one (1 mm
    bins; the table is the largest level surface in view), refined by the median within a tenth of
    an edge."""
    sample = z[::2, ::2][valid[::2, ::2]]
    if len(sample) < MIN_TABLE_PIXELS:
        raise ValueError("cannot find the table: too few pixels with depth")
    bins = np.floor(sample * 1e3).astype(np.int64)
    low = bins.min()
    mode = (np.argmax(np.bincount(bins - low)) + low + 0.5) * 1e-3
    near = sample[np.abs(sample - mode) < 0.1 * edge]
    if len(near) < MIN_TABLE_PIXELS:
        raise ValueError("cannot find the table: no level surface in view")
    return float(np.median(near))


def _axes(yaw: float) -> np.ndarray:
    """Columns: a cube's horizontal axes at ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _extent(points: np.ndarray, yaw: float) -> np.ndarray:
    """The 2nd-98th percentile extent of points along a cube's two axes."""
    low, high = np.percentile(points @ _axes(yaw), [2, 98], axis=0)
    return np.asarray(high - low)


def _merge_pieces(groups: list[np.ndarray], xy: np.ndarray, edge: float) -> list[np.ndarray]:
    """Groups whose points fit together in one cube's footprint (1.15 edges along its axes) are
    pieces of one cube: a stack in front hid what joined them. Without this a side face split by
    an occluder became two cubes, the second 12-18 mm behind the first."""
    groups = sorted(groups, key=len, reverse=True)
    merged = True
    while merged and len(groups) > 1:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                union = np.concatenate([groups[i], groups[j]])
                points = xy[union]
                if np.all(_extent(points, _side_yaw(points, edge)) <= 1.15 * edge):
                    groups[i] = union
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    return groups


def _split_cubes(members: np.ndarray, xy: np.ndarray, edge: float) -> tuple[list[np.ndarray], float]:
    """One group's points per cube: as many cubes as its extent along the cubes' axes holds; and
    the group's yaw (``_side_yaw`` of all its points)."""
    points = xy[members]
    yaw = _side_yaw(points, edge)
    k = int(np.prod(np.maximum(1, np.round(_extent(points, yaw) / edge))))
    if k == 1 or len(points) < 3 * k:
        return [members], yaw
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-6)
    _, labels, _ = cv2.kmeans(points.astype(np.float32), k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    return [members[labels.ravel() == j] for j in range(k)], yaw


def _centre_behind_faces(xy: np.ndarray, yaw: float, camera_xy: np.ndarray, edge: float) -> np.ndarray:
    """The centre of a cube from points of its side faces. Along each of the cube's axes, a face
    seen squarely shows as many points at one coordinate: the centre is half an edge behind it, away
    from the camera. Along an axis no face shows that way, the middle of the points' extent."""
    axes = _axes(yaw)
    along = xy @ axes
    toward_camera = (camera_xy - xy.mean(axis=0)) @ axes
    centre = np.empty(2)
    step = edge / 20  # 1 mm bins for 2 cm cubes
    for k in range(2):
        bins = np.floor(along[:, k] / step).astype(int)
        counts = np.bincount(bins - bins.min())
        if counts.max() >= 0.25 * len(xy):
            face = (np.argmax(counts) + bins.min() + 0.5) * step
            centre[k] = face - math.copysign(0.5 * edge, toward_camera[k])
        else:
            low, high = np.percentile(along[:, k], [2, 98])
            centre[k] = 0.5 * (low + high)
    return axes @ centre


def _level(
    back: BackProjection, rows: np.ndarray, cols: np.ndarray, points: np.ndarray, b: int
) -> np.ndarray:
    """Which of the pixels (``rows``, ``cols``, world ``points``) lie where the surface is level (a
    top face): to each of the points ``b`` pixels up, down, left and right in the image the height
    changes by less than half the horizontal distance (plus 0.2 mm of depth noise). On a side face
    it changes by more than the horizontal distance, however near or far. Each neighbour counts on
    its own, so that a stencil reaching over an edge onto another surface cannot make a steep pixel
    look level; a neighbour without depth is not level, one off the picture is not asked (so that
    a top face cut by the border keeps its pixels there and is known to be cut). ``b`` grows with
    the image so that it spans about the same angle (2 pixels at 640 wide)."""
    level = np.ones(len(rows), dtype=bool)
    height, width = back.depth.shape
    for dr, dc in ((-b, 0), (b, 0), (0, -b), (0, b)):
        r, c = rows + dr, cols + dc
        inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
        step = back.points(np.clip(r, 0, height - 1), np.clip(c, 0, width - 1)) - points
        with np.errstate(invalid="ignore"):
            flat = np.abs(step[:, 2]) < 0.5 * np.hypot(step[:, 0], step[:, 1]) + 2e-4
        level &= flat | ~inside
    return level


@dataclass(frozen=True)
class BackProjection:
    """A frame's pixels as world points: pinhole rays (OpenCV axes) scaled by depth, then
    camera-to-world."""

    depth: np.ndarray
    across: np.ndarray
    down: np.ndarray
    rotation: np.ndarray
    origin: np.ndarray

    @classmethod
    def of(cls, frame: RgbdFrame) -> BackProjection:
        k, pose = frame.camera.intrinsics, frame.camera.pose
        return cls(
            depth=frame.depth_m(),
            across=(np.arange(frame.width, dtype=np.float32) - np.float32(k.cx)) / np.float32(k.fx),
            down=(np.arange(frame.height, dtype=np.float32) - np.float32(k.cy)) / np.float32(k.fy),
            rotation=quaternion_to_matrix(pose.orientation).astype(np.float32),
            origin=np.asarray(pose.position, dtype=np.float32),
        )

    def heights(self, rows: slice, cols: slice) -> np.ndarray:
        """World z of the pixels of a slice of rows and of columns (NaN without depth)."""
        r = self.rotation[2]
        rays_z = r[0] * self.across[None, cols] + r[1] * self.down[rows, None] + r[2]
        return np.asarray(rays_z * self.depth[rows, cols] + self.origin[2])

    def points(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World points [n, 3] of the pixels (``rows``, ``cols``)."""
        d = self.depth[rows, cols]
        camera = np.stack([self.across[cols] * d, self.down[rows] * d, d], axis=-1)
        return camera @ self.rotation.T + self.origin


def median_of_histogram(histogram: np.ndarray) -> float:
    """The median of uint8 values from their histogram (cv2.calcHist: a tenth of np.median's time)."""
    cumulative = np.cumsum(histogram.ravel())
    return float(np.searchsorted(cumulative, cumulative[-1] / 2.0))


def _footprints(xy: np.ndarray, edge: float) -> list[np.ndarray]:
    """Indices of ``xy`` grouped into patches that touch on a grid of an eighth of an edge."""
    cell = edge / 8
    cells = np.floor(xy / cell).astype(int)
    cells -= cells.min(axis=0) - 1
    grid = np.zeros(cells.max(axis=0) + 2, dtype=np.uint8)
    grid[cells[:, 0], cells[:, 1]] = 1
    grid = cv2.dilate(grid, np.ones((3, 3), np.uint8))
    count, labels = cv2.connectedComponents(grid, connectivity=8)
    of_point = labels[cells[:, 0], cells[:, 1]]
    order = np.argsort(of_point, kind="stable")
    starts = np.searchsorted(of_point[order], np.arange(1, count + 1))
    return [order[a:b] for a, b in itertools.pairwise(starts)]


def _area(xy: np.ndarray, edge: float) -> float:
    """The table area that points ``xy`` cover, on a grid of a tenth of an edge."""
    cell = edge / 10
    return len(np.unique(np.floor(xy / cell).astype(int), axis=0)) * cell * cell


def _face_yaw(xy: np.ndarray) -> float:
    """The yaw of a square face from its points, in [-pi/4, pi/4). Over a filled square turned by
    ``yaw``, the fourth-order moment sum (z - mean)^4 (z = x + iy) points along -exp(4i yaw)
    (for yaw 0 it is sum x^4 - 6 x^2 y^2 + y^4 < 0): the yaw is the angle of minus it, over four."""
    z = (xy[:, 0] - xy[:, 0].mean()) + 1j * (xy[:, 1] - xy[:, 1].mean())
    return wrap_quarter_turn(float(np.angle(-np.sum(z**4))) / 4.0)


def _turns(degrees: np.ndarray) -> np.ndarray:
    """Rotations [turns, 2, 2] by the given yaws."""
    yaw = np.radians(degrees)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


_COARSE_DEG = np.arange(-45.0, 45.0, 5.0)
_COARSE = _turns(_COARSE_DEG)
_FINE_STEPS_DEG = np.arange(-4.0, 5.0, 1.0)
MAX_YAW_POINTS = 400
"""``_side_yaw`` looks at this many points of a group at most (evenly spread): the 1 mm histograms
of 400 points find the same yaw as of all, and a tall side face has thousands."""


def _packing(points: np.ndarray, turns: np.ndarray, step: float) -> np.ndarray:
    """Per turn: how many points share the fullest ``step`` bin along each axis, summed."""
    along = points @ turns  # [turns, point, axis]
    bins = np.floor(along / step).astype(np.int64)
    bins -= bins.min(axis=1, keepdims=True)
    width = int(bins.max()) + 1
    rows = np.arange(bins.shape[0] * 2).reshape(-1, 1, 2)  # one histogram per turn and axis
    counts = np.bincount((bins + rows * width).ravel(), minlength=rows.size * width)
    return counts.reshape(-1, 2, width).max(axis=2).sum(axis=1)


def _side_yaw(xy: np.ndarray, edge: float) -> float:
    """The yaw of a cube from points of its side faces: seen from above they lie on one or two
    perpendicular lines, which collapse to single values along the cube's own axes. The yaw (modulo
    a quarter turn, in 1° steps) is the one that packs the points into the fewest bins of a
    twentieth of an edge: found on a 5° grid, then refined in 1° steps around the best (27 turns
    tried instead of 90; the benchmark's yaw errors stay the same)."""
    if len(xy) < 5:
        return 0.0
    points = xy[:: max(1, len(xy) // MAX_YAW_POINTS)] - xy.mean(axis=0)
    step = edge / 20
    coarse = _COARSE_DEG[np.argmax(_packing(points, _COARSE, step))]
    fine = coarse + _FINE_STEPS_DEG
    best = math.radians(float(fine[np.argmax(_packing(points, _turns(fine), step))]))
    return wrap_quarter_turn(_line_yaw(xy - xy.mean(axis=0), best, step))


def _line_yaw(xy: np.ndarray, yaw: float, step: float) -> float:
    """``yaw`` refined by the lines the side faces make: the points within 1.5 bins of each axis's
    fullest bin are one face; the direction of its points' principal axis, modulo a quarter turn,
    is the yaw. The faces' estimates are averaged on the quarter-turn circle, weighted by their
    points. The histogram alone is blind to a few degrees (a 2 cm face turned by 4° still fills
    only two 1 mm bins), which left yaw errors up to 5° under a camera looking down steeply."""
    along = xy @ _axes(yaw)
    total = 0j
    for k in range(2):
        bins = np.floor(along[:, k] / step).astype(np.int64)
        peak = (np.argmax(np.bincount(bins - bins.min())) + bins.min() + 0.5) * step
        face = xy[np.abs(along[:, k] - peak) < 1.5 * step]
        if len(face) < 5:
            continue
        centred = face - face.mean(axis=0)
        cxx, cyy, cxy = (
            (centred[:, 0] ** 2).sum(),
            (centred[:, 1] ** 2).sum(),
            (centred[:, 0] * centred[:, 1]).sum(),
        )
        direction = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)  # of the face's line, along it
        total += len(face) * complex(math.cos(4.0 * direction), math.sin(4.0 * direction))
    if total == 0:
        return yaw
    refined = math.atan2(total.imag, total.real) / 4.0
    # Keep the histogram's answer if the lines disagree with it by more than its blind spot.
    return refined if abs(wrap_quarter_turn(refined - yaw)) < math.radians(6.0) else yaw
