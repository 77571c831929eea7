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

Bounded by construction, whatever the frame holds: depth outside ``MIN_DEPTH_M``..``MAX_DEPTH_M``
(``pickgraph.proto.frames``) is no measurement; cube pixels are read up to ``MAX_LAYERS`` layers
over the table; every array is as long as the picture's pixels (or a fixed size), none sized by
the range of the depths or of the points' heights and places (histograms are sorted counts, the
footprint grid is sparse where a dense one would outgrow the points); and the work that grows
faster than the pixels (grouping pieces, splitting groups into cubes) has fixed budgets
(``MAX_CUBES``, ``MAX_MERGE_CHECKS``, ``MAX_CUBES_PER_GROUP``, ``MAX_KMEANS_POINTS``): a frame past
them is refused with ValueError (no scene of at most ``MAX_ENTITIES`` cubes looks like it). Memory
for one frame: at most ``MEMORY_BYTES_PER_PIXEL`` bytes per pixel beyond the frame's own arrays,
plus a few MiB; time: O(P log P) in the pixels P plus the fixed budgets.
"""

from __future__ import annotations

import itertools
import math
import weakref
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pickgraph.proto.cell import CellDescription, hue_gap_deg
from pickgraph.proto.frames import MAX_DEPTH_M, MIN_DEPTH_M, RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn, yaw_quaternion
from pickgraph.proto.messages import MAX_ENTITIES, EntityMsg, SceneGraph

MIN_TABLE_PIXELS = 100
"""Fewer pixels at the table's height than this (in the samples that measure its height and its
colour): no table in view."""
MAX_LAYERS = 32
"""Pixels higher over the table than this many cube edges are not cubes (0.64 m of 2 cm cubes:
taller than the task generator's 18-cube stacks and than any stack an arm builds). It bounds the
layers, each grouped on its own, that a frame's heights can make."""
MAX_CUBES = MAX_ENTITIES
"""More cubes than this in one frame, whole or cut (each group of at least ``min_pixels`` is one or,
split, several): ValueError. A scene graph holds at most MAX_ENTITIES; such a frame is noise."""
MAX_PIECES = 256
"""Of one type and layer, the largest this many groups are tried as pieces of one cube
(``_merge_pieces``); smaller ones stay apart (a group of fewer than ``min_pixels`` is dropped)."""
MAX_MERGE_CHECKS = 256
"""Pairs of groups near enough to be one cube's that ``_merge_pieces`` may try in one frame (a
table scene tries a few: a cube hidden in the middle is seen in two pieces); past it: ValueError."""
MAX_CUBES_PER_GROUP = 64
"""A group as long and wide as more cubes than this (8 x 8 side by side) is not split into cubes."""
MAX_KMEANS_POINTS = 4096
"""A group is split into cubes by k-means on at most this many of its points (evenly spread; a
cube's side face at 640x480 has a few hundred); the others go to the nearest centre."""
DENSE_GRID_CELLS = 1 << 16
DENSE_CELLS_PER_POINT = 8
"""``_footprints`` draws the points on a dense grid when its bounding box holds at most
max(DENSE_GRID_CELLS, DENSE_CELLS_PER_POINT x points) cells (64 cm square at 2.5 mm: cubes of a
type and layer spread over the workspace), else it links the occupied cells alone."""
CHUNK = 1 << 14
"""Pixels back-projected at a time, so that the temporaries stay a fixed size."""
MEMORY_BYTES_PER_PIXEL = 64
"""The most memory ``HsvDepthPerception.read`` allocates per pixel of the frame, beyond the
frame's own arrays and a few MiB of fixed-size work (chunks, the dense grid): about ten times a
frame's own 5 (uint16 depth) or 7 (float32) bytes a pixel, when every pixel is a cube's."""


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


RECENT_READINGS = 16
"""Frames whose readings ``read`` keeps (a look-again round fuses at most nine)."""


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
    _recent: dict[int, tuple[weakref.ref[RgbdFrame], Reading]] = field(
        default_factory=dict, init=False, repr=False
    )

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

    def perceive_with_cut(self, frame: RgbdFrame) -> tuple[SceneGraph, SceneGraph]:
        """The whole cubes, and apart the cubes cut by the picture's border (``SeesCutCubes``)."""
        reading = self.read(frame)
        cut = SceneGraph(entities=[c.entity(f"cut{n}") for n, c in enumerate(reading.cut)])
        return reading.graph(), cut

    def perceive_views(self, frames: list[tuple[str, RgbdFrame]]) -> tuple[SceneGraph, dict[str, list[str]]]:
        """Named frames of one instant fused into one scene graph, and per entity id the views that
        saw it (``pickgraph.plugins.perception.fusion``; raises ``ViewsDisagree``, code
        ``views_disagree``, for frames that cannot show one instant). The service calls this, where
        a plugin has it, for a FrameSet."""
        from pickgraph.plugins.perception.fusion import perceive_views

        fused = perceive_views(self, frames)
        return fused.graph(), fused.views()

    def read(self, frame: RgbdFrame) -> Reading:
        """Every cube the frame shows, the cut ones apart. ValueError for a frame with no table in
        view, or past the budgets (``MAX_CUBES``, ``MAX_MERGE_CHECKS``). Memory: at most
        ``MEMORY_BYTES_PER_PIXEL`` bytes per pixel and a few MiB; time O(P log P) in the pixels P
        and the budgets. The readings of the last ``RECENT_READINGS`` frame objects are kept, not
        the frames (a reading is found again while its caller holds the frame): a camera that
        looks again fuses the same frames anew with each new one."""
        key = id(frame)
        kept = self._recent.get(key)
        if kept is not None and kept[0]() is frame:
            return kept[1]
        reading = self._read(frame)
        # A weak reference, not the frame: a service's frame is a view of its request's payload
        # (up to 128 MiB), which must not outlive the request; a dead one never matches a new id.
        self._recent[key] = (weakref.ref(frame), reading)
        while len(self._recent) > RECENT_READINGS:
            self._recent.pop(next(iter(self._recent)))
        return reading

    def _read(self, frame: RgbdFrame) -> Reading:
        edge = self._edge
        budget = _Budget()
        pose = frame.camera.pose
        back = BackProjection.of(frame)
        # Heights (cheap: one row of the rotation) of every other pixel of every other row for the
        # table, its colour and where cubes are; of every pixel there; full points of cube pixels.
        half = (slice(None, None, 2), slice(None, None, 2))
        z = back.heights(*half)
        valid = np.isfinite(z)
        table_z = self.table_z if self.table_z is not None else table_height(z, valid, edge)
        with np.errstate(invalid="ignore"):
            above = _in_layers(z - table_z, edge)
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
            above = _in_layers(back.heights(*box) - table_z, edge)
        colour = np.ascontiguousarray(frame.colour[box])
        if self.white_balance:
            colour = balanced(colour, gains)
        hsv = cv2.cvtColor(colour, cv2.COLOR_RGB2HSV_FULL)
        candidates = (hsv[..., 1] >= self.min_saturation) & (hsv[..., 2] >= self.min_value) & above
        box_rows, box_cols = (index.astype(np.int32) for index in np.nonzero(candidates))
        if len(box_rows) == 0:
            return empty
        hue_deg = hsv[box_rows, box_cols, 0].astype(np.float32) * np.float32(360.0 / 256.0)
        del hsv, colour, candidates
        pixel_type, typed = _nearest_hue(hue_deg, self._hues, self._tolerances)
        del hue_deg
        # Arrays as long as the cube pixels are made one at a time and dropped as soon as they are
        # read (the memory bound); the indices as int32, the types as int16.
        pixel_rows, pixel_cols = box_rows[typed] + r0, box_cols[typed] + c0
        pixel_type = pixel_type[typed]
        del box_rows, box_cols, typed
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
        del rows, cols
        keep = is_top | ~on_boundary
        del on_boundary
        xy = points[keep, :2].astype(np.float64)
        del points
        pixel_rows = pixel_rows[keep]
        pixel_cols = pixel_cols[keep]
        pixel_type = pixel_type[keep]
        is_top = is_top[keep]
        level = level[keep]
        del keep
        if len(xy) == 0:  # cube-coloured pixels of no type, or only face edges
            return empty
        # A cube with pixels this near the border may be cut (the level test's reach, and one more).
        margin = baseline + 1
        border = (np.minimum(pixel_rows, frame.height - 1 - pixel_rows) < margin) | (
            np.minimum(pixel_cols, frame.width - 1 - pixel_cols) < margin
        )
        del pixel_rows, pixel_cols
        pixel_layer = np.where(is_top, np.round(level / edge) - 1, np.floor(level / edge)).astype(np.int32)
        del level
        camera_xy = np.asarray(pose.position[:2], dtype=float)
        cubes: list[SeenCube] = []
        # Each type and layer in turn (sorted by both), its pixels in their order.
        low = int(pixel_layer.min()) if len(pixel_layer) else 0
        span = int(pixel_layer.max()) - low + 1 if len(pixel_layer) else 1
        key = pixel_type.astype(np.int64) * span + (pixel_layer - low)
        del pixel_type, pixel_layer
        order = np.argsort(key, kind="stable")
        key = key[order]
        starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
        keys = key[starts]
        del key
        for k, a, b in zip(keys.tolist(), starts, [*starts[1:], len(order)], strict=True):
            t, layer = divmod(k, span)
            chosen = order[a:b]
            cubes += self._cubes_in(xy, is_top, border, chosen, layer + low, t, table_z, camera_xy, budget)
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
        budget: _Budget,
    ) -> list[SeenCube]:
        """The cubes of type ``t`` in one layer, from its pixels ``chosen`` (indices into the flat
        arrays: where they lie on the table, which are top faces, which on the border), grouped by
        place: two such cubes cannot overlap, while their faces seen from one camera need not touch
        in the image."""
        edge = self._edge
        out = []
        centre_z = table_z + (layer + 0.5) * edge
        groups = _merge_pieces([chosen[g] for g in _footprints(xy[chosen], edge)], xy, edge, budget)
        for members in groups:
            if len(members) < self.min_pixels:
                continue
            parts, group_yaw = _split_cubes(members, xy, edge, budget)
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
    mode = (_fullest(np.floor(sample * 1e3))[0] + 0.5) * 1e-3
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


def _merge_pieces(
    groups: list[np.ndarray], xy: np.ndarray, edge: float, budget: _Budget | None = None
) -> list[np.ndarray]:
    """Groups whose points fit together in one cube's footprint (1.15 edges along its axes) are
    pieces of one cube: a stack in front hid what joined them. Without this a side face split by
    an occluder became two cubes, the second 12-18 mm behind the first.

    Pairs are tried largest groups first, in order (the first pair that fits is merged, then the
    pairs are tried again); only pairs whose bounding boxes lie within a footprint's diagonal of
    each other (no farther apart than one cube's points can be), of the ``MAX_PIECES`` largest
    groups, each pair once while neither changes. Every pair tried is one of ``budget``'s."""
    groups = sorted(groups, key=len, reverse=True)
    tried, rest = groups[:MAX_PIECES], groups[MAX_PIECES:]
    if len(tried) < 2:
        return groups
    budget = budget or _Budget()
    low = np.array([xy[g].min(axis=0) for g in tried])
    high = np.array([xy[g].max(axis=0) for g in tried])
    reach = 1.15 * math.sqrt(2.0) * edge

    def near(i: int) -> np.ndarray:
        """Which groups' boxes lie within ``reach`` of group ``i``'s on both axes."""
        return np.all(np.maximum(low - high[i], low[i] - high) <= reach, axis=1)

    untried = np.triu(np.array([near(i) for i in range(len(tried))]), 1)
    while True:
        pending = np.flatnonzero(untried)  # row-major: pairs (i, j), i < j, in order
        if len(pending) == 0:
            break
        i, j = divmod(int(pending[0]), len(tried))
        budget.spend_check()
        union = np.concatenate([tried[i], tried[j]])
        points = xy[union]
        if not np.all(_extent(points, _side_yaw(points, edge)) <= 1.15 * edge):
            untried[i, j] = False
            continue
        tried[i] = union
        low[i], high[i] = np.minimum(low[i], low[j]), np.maximum(high[i], high[j])
        del tried[j]
        low, high = np.delete(low, j, axis=0), np.delete(high, j, axis=0)
        untried = np.delete(np.delete(untried, j, axis=0), j, axis=1)
        again = near(i)  # the merged group's pairs are all to be tried anew
        order = np.arange(len(tried))
        untried[i] = again & (order > i)
        untried[:, i] = again & (order < i)
    return tried + rest


def _split_cubes(
    members: np.ndarray, xy: np.ndarray, edge: float, budget: _Budget | None = None
) -> tuple[list[np.ndarray], float]:
    """One group's points per cube: as many cubes as its extent along the cubes' axes holds (one
    if more than MAX_CUBES_PER_GROUP); and the group's yaw (``_side_yaw`` of all its points). Each
    cube is one of ``budget``'s, spent before the k-means that splits them."""
    points = xy[members]
    yaw = _side_yaw(points, edge)
    k = int(np.prod(np.maximum(1, np.round(_extent(points, yaw) / edge))))
    if k == 1 or len(points) < 3 * k or k > MAX_CUBES_PER_GROUP:
        k = 1
    (budget or _Budget()).spend_cubes(k)
    if k == 1:
        return [members], yaw
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-6)
    step = -(-len(points) // MAX_KMEANS_POINTS)  # ceil: at most MAX_KMEANS_POINTS points
    sample = points[::step].astype(np.float32)
    _, labels, centres = cv2.kmeans(sample, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    if step > 1:
        labels = _nearest_centre(points.astype(np.float32), centres)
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
        fullest, count = _fullest(np.floor(along[:, k] / step))
        if count >= 0.25 * len(xy):
            face = (fullest + 0.5) * step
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
    for start in range(0, len(rows), CHUNK):  # a chunk at a time: a fixed amount of memory
        part = slice(start, start + CHUNK)
        for dr, dc in ((-b, 0), (b, 0), (0, -b), (0, b)):
            r, c = rows[part] + dr, cols[part] + dc
            inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
            step = back.points(np.clip(r, 0, height - 1), np.clip(c, 0, width - 1)) - points[part]
            with np.errstate(invalid="ignore"):
                flat = np.abs(step[:, 2]) < 0.5 * np.hypot(step[:, 0], step[:, 1]) + 2e-4
            level[part] &= flat | ~inside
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
        """The frame's projection; depth outside MIN_DEPTH_M..MAX_DEPTH_M is no measurement (NaN)."""
        k, pose = frame.camera.intrinsics, frame.camera.pose
        depth = frame.depth_m()
        depth[~((depth >= MIN_DEPTH_M) & (depth <= MAX_DEPTH_M))] = np.nan
        return cls(
            depth=depth,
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
        """World points [n, 3] (float32) of the pixels (``rows``, ``cols``), a chunk at a time
        (memory: the output and a fixed amount)."""
        out = np.empty((len(rows), 3), dtype=np.float32)
        for start in range(0, len(rows), CHUNK):
            r, c = rows[start : start + CHUNK], cols[start : start + CHUNK]
            d = self.depth[r, c]
            camera = np.stack([self.across[c] * d, self.down[r] * d, d], axis=-1)
            out[start : start + CHUNK] = camera @ self.rotation.T + self.origin
        return out


def median_of_histogram(histogram: np.ndarray) -> float:
    """The median of uint8 values from their histogram (cv2.calcHist: a tenth of np.median's time)."""
    cumulative = np.cumsum(histogram.ravel())
    return float(np.searchsorted(cumulative, cumulative[-1] / 2.0))


def _footprints(xy: np.ndarray, edge: float) -> list[np.ndarray]:
    """Indices of ``xy`` grouped into patches that touch on a grid of an eighth of an edge: cells
    within 3 of each other (along both axes) are one patch, as the 8-connected components of the
    grid dilated by 3 x 3. Patches in the order of their first cell (row-major), each one's indices
    ascending. Memory and time proportional to the points: a dense grid where its bounding box
    holds few cells per point (``DENSE_GRID_CELLS``), else the occupied cells linked alone."""
    cell = edge / 8
    # Clipped far beyond any table (2^40 cells): whatever the points, the cells are int64.
    cells = np.clip(np.floor(xy / cell), -(2.0**40), 2.0**40).astype(np.int64)
    cells -= cells.min(axis=0) - 1
    shape = cells.max(axis=0) + 2
    if int(shape[0]) * int(shape[1]) <= max(DENSE_GRID_CELLS, DENSE_CELLS_PER_POINT * len(cells)):
        grid = np.zeros(shape, dtype=np.uint8)
        grid[cells[:, 0], cells[:, 1]] = 1
        grid = cv2.dilate(grid, np.ones((3, 3), np.uint8))
        labels = cv2.connectedComponents(grid, connectivity=8)[1]
        # In the order of their first cells (OpenCV numbers them in its own scan order).
        count, of_point = _numbered_in_order(
            labels[cells[:, 0], cells[:, 1]], cells[:, 0] * shape[1] + cells[:, 1]
        )
    else:
        count, of_point = _sparse_patches(cells)
    order = np.argsort(of_point, kind="stable")
    starts = np.searchsorted(of_point[order], np.arange(1, count + 1))
    return [order[a:b] for a, b in itertools.pairwise(starts)]


_FORWARD = [(dr, dc) for dr in range(4) for dc in range(-3, 4) if dr > 0 or dc > 0]
"""The cells within 3 of a cell (along both axes) that come after it, row-major."""


def _sparse_patches(cells: np.ndarray) -> tuple[int, np.ndarray]:
    """``_footprints``' patches of the occupied ``cells`` (int64 [n, 2]) without a grid: the label
    (1, 2, ... in the order of the patches' first cells, row-major) of each point, and the count of
    labels plus one (as cv2.connectedComponents counts the background). Memory: a few dozen bytes
    per cell (the links are joined as soon as there are as many as cells)."""
    # Each axis's gaps of 4 cells or more (which no patch crosses) shrink to 4: the same patches,
    # on coordinates below 4 per distinct value, so that one int64 key holds a cell.
    packed = np.empty_like(cells)
    for axis in range(2):
        values, inverse = np.unique(cells[:, axis], return_inverse=True)
        at = np.concatenate([[0], np.cumsum(np.minimum(np.diff(values), 4))]) + 4
        packed[:, axis] = at[inverse.ravel()]
    width = int(packed[:, 1].max()) + 8
    keys, of_point = np.unique(packed[:, 0] * width + packed[:, 1], return_inverse=True)
    n = len(keys)
    label = np.arange(n)
    links: list[tuple[np.ndarray, np.ndarray]] = []
    pending = 0
    for k, (dr, dc) in enumerate(_FORWARD):
        target = keys + (dr * width + dc)
        at = np.minimum(np.searchsorted(keys, target), n - 1)
        hit = np.flatnonzero(keys[at] == target)
        links.append((hit, at[hit]))
        pending += len(hit)
        if pending and (pending >= n or k == len(_FORWARD) - 1):
            a, b = (np.concatenate(side) for side in zip(*links, strict=True))
            graph = coo_matrix((np.ones(len(a), np.int8), (label[a], label[b])), shape=(n, n))
            label = connected_components(graph, directed=False)[1][label]
            links, pending = [], 0
    count, numbered = _numbered_in_order(label, np.arange(n))
    return count, numbered[of_point.ravel()]


def _numbered_in_order(label: np.ndarray, key: np.ndarray) -> tuple[int, np.ndarray]:
    """``label`` renumbered 1, 2, ... in the order of each label's least ``key``; and the count of
    labels plus one."""
    _, first, inverse = np.unique(label, return_index=True, return_inverse=True)
    least = np.full(len(first), np.iinfo(np.int64).max)
    np.minimum.at(least, inverse.ravel(), key)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(least, kind="stable")] = np.arange(1, len(first) + 1)
    return len(first) + 1, rank[inverse.ravel()]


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
    """Per turn: how many points share the fullest ``step`` bin along each axis, summed (the
    longest run of one bin in each axis's sorted bins: no histogram as wide as the points' range)."""
    along = points @ turns  # [turns, point, axis]
    bins = np.sort(np.floor(along / step), axis=1)
    index = np.arange(bins.shape[1])[None, :, None]
    first = np.ones(bins.shape, dtype=bool)
    first[:, 1:] = bins[:, 1:] != bins[:, :-1]
    run = index - np.maximum.accumulate(np.where(first, index, 0), axis=1) + 1
    return run.max(axis=1).sum(axis=1)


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
        peak = (_fullest(np.floor(along[:, k] / step))[0] + 0.5) * step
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


def _fullest(bins: np.ndarray) -> tuple[float, int]:
    """The most common of ``bins`` (floored values; the lowest of equally common ones) and its
    count: by a histogram where it is at most a few times as wide as there are values, else by
    sorting (no array as wide as the values' range)."""
    low = float(bins.min())
    width = float(bins.max()) - low + 1
    if width <= 4 * len(bins) + 1024:
        counts = np.bincount((bins - low).astype(np.int64))
        k = int(np.argmax(counts))
        return low + k, int(counts[k])
    values, counts = np.unique(bins, return_counts=True)
    k = int(np.argmax(counts))
    return float(values[k]), int(counts[k])


def _in_layers(level: np.ndarray, edge: float) -> np.ndarray:
    """Which heights over the table (NaN: none) may be a cube's: above the table top's noise and
    within MAX_LAYERS layers."""
    return (level > 0.15 * edge) & (level < MAX_LAYERS * edge)


def _nearest_hue(
    hue_deg: np.ndarray, hues: np.ndarray, tolerances: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel the palette type nearest in hue (the first of equally near ones; int16), and
    whether it is within that type's tolerance (degrees), a chunk of pixels at a time."""
    nearest = np.empty(len(hue_deg), dtype=np.int16)
    within = np.empty(len(hue_deg), dtype=bool)
    for start in range(0, len(hue_deg), CHUNK):
        part = hue_deg[start : start + CHUNK]
        gap = np.abs((part[:, None] - hues + 180.0) % 360.0 - 180.0)
        best = np.argmin(gap, axis=1)
        nearest[start : start + CHUNK] = best
        within[start : start + CHUNK] = gap[np.arange(len(gap)), best] <= tolerances[best]
    return nearest, within


def _nearest_centre(points: np.ndarray, centres: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """The index of the nearest of ``centres`` to each point, a chunk of points at a time."""
    out = np.empty(len(points), dtype=np.int32)
    for start in range(0, len(points), chunk):
        part = points[start : start + chunk]
        out[start : start + chunk] = np.argmin(((part[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    return out


@dataclass
class _Budget:
    """What one frame may spend on work that grows faster than its pixels; ValueError past it."""

    checks: int = MAX_MERGE_CHECKS
    cubes: int = MAX_CUBES

    def spend_check(self) -> None:
        self.checks -= 1
        if self.checks < 0:
            raise ValueError(
                f"more than {MAX_MERGE_CHECKS} pairs of cube pieces near each other: not a table scene"
            )

    def spend_cubes(self, count: int) -> None:
        self.cubes -= count
        if self.cubes < 0:
            raise ValueError(f"more than {MAX_CUBES} cubes in one frame: not a table scene")
