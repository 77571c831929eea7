"""``HsvDepthPerception``, the ``hsv`` plugin: a frame's cubes read in steps (see the package's docstring)."""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import cv2
import numpy as np

from pickgraph.plugins.perception.hsv.colour import balanced, nearest_hue, white_balance_gains
from pickgraph.plugins.perception.hsv.depth import BackProjection, in_layers, level_pixels, table_height
from pickgraph.plugins.perception.hsv.grouping import Budget, footprints, merge_pieces, split_cubes
from pickgraph.plugins.perception.hsv.pose import area, centre_behind_faces, face_yaw, side_yaw
from pickgraph.proto.cell import CellDescription, hue_gap_deg
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.messages import EntityMsg, SceneGraph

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
        budget = Budget()
        back = BackProjection.of(frame)
        table_z, gains, above = self._table(frame, back)
        gain_tuple = (float(gains[0]), float(gains[1]), float(gains[2]))
        empty = Reading([], [], table_z, gain_tuple)
        if not above.any():
            return empty
        typed = self._typed_pixels(frame, back, above, table_z, gains)
        del above
        if typed is None:
            return empty
        pixel_rows, pixel_cols, pixel_type = typed
        del typed
        # Arrays as long as the cube pixels are made one at a time and dropped as soon as they are
        # read (the memory bound); the indices as int32, the types as int16.
        points = back.points(pixel_rows, pixel_cols)
        level = points[:, 2] - table_z
        # A top face lies on a layer boundary and belongs to the cube below it; a side face lies
        # within its layer. Pixels near a boundary that are not level (face edges) could be either:
        # they are left out.
        on_boundary = np.abs(level - np.round(level / edge) * edge) < 0.15 * edge
        baseline = max(2, round(frame.width / 320))
        is_top = np.zeros(len(points), dtype=bool)
        rows, cols = pixel_rows[on_boundary], pixel_cols[on_boundary]
        is_top[on_boundary] = level_pixels(back, rows, cols, points[on_boundary], baseline)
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
        camera_xy = np.asarray(frame.camera.pose.position[:2], dtype=float)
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

    def _table(self, frame: RgbdFrame, back: BackProjection) -> tuple[float, np.ndarray, np.ndarray]:
        """The table's height (``table_z``, or measured), the white-balance gains (ones without
        ``white_balance``), and which pixels of every other row and column lie over the table where
        cubes may be."""
        edge = self._edge
        # Heights (cheap: one row of the rotation) of every other pixel of every other row for the
        # table, its colour and where cubes are.
        half = (slice(None, None, 2), slice(None, None, 2))
        z = back.heights(*half)
        valid = np.isfinite(z)
        table_z = self.table_z if self.table_z is not None else table_height(z, valid, edge)
        with np.errstate(invalid="ignore"):
            above = in_layers(z - table_z, edge)
            on_table = np.abs(z - table_z) < 0.15 * edge
        if self.white_balance:
            gains = white_balance_gains(np.ascontiguousarray(frame.colour[half]), on_table, self._table_rgb)
        else:
            gains = np.ones(3)
        return table_z, gains, above

    def _typed_pixels(
        self, frame: RgbdFrame, back: BackProjection, above: np.ndarray, table_z: float, gains: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The cube pixels (rows and columns as int32, palette types as int16): saturated, bright,
        over the table and within a type's hue tolerance; None without any. ``above``: ``_table``'s
        sample, whose box is read whole (heights of every pixel there)."""
        edge = self._edge
        # Colours only in the box around the pixels above the table (a sample's step of margin).
        rows, cols = np.flatnonzero(above.any(axis=1)), np.flatnonzero(above.any(axis=0))
        r0, c0 = max(2 * int(rows[0]) - 2, 0), max(2 * int(cols[0]) - 2, 0)
        box = (slice(r0, 2 * int(rows[-1]) + 3), slice(c0, 2 * int(cols[-1]) + 3))
        with np.errstate(invalid="ignore"):
            above_in_box = in_layers(back.heights(*box) - table_z, edge)
        colour = np.ascontiguousarray(frame.colour[box])
        if self.white_balance:
            colour = balanced(colour, gains)
        hsv = cv2.cvtColor(colour, cv2.COLOR_RGB2HSV_FULL)
        candidates = (hsv[..., 1] >= self.min_saturation) & (hsv[..., 2] >= self.min_value) & above_in_box
        box_rows, box_cols = (index.astype(np.int32) for index in np.nonzero(candidates))
        if len(box_rows) == 0:
            return None
        hue_deg = hsv[box_rows, box_cols, 0].astype(np.float32) * np.float32(360.0 / 256.0)
        del hsv, colour, candidates
        pixel_type, typed = nearest_hue(hue_deg, self._hues, self._tolerances)
        del hue_deg
        return box_rows[typed] + r0, box_cols[typed] + c0, pixel_type[typed]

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
        budget: Budget,
    ) -> list[SeenCube]:
        """The cubes of type ``t`` in one layer, from its pixels ``chosen`` (indices into the flat
        arrays: where they lie on the table, which are top faces, which on the border), grouped by
        place: two such cubes cannot overlap, while their faces seen from one camera need not touch
        in the image."""
        edge = self._edge
        out = []
        centre_z = table_z + (layer + 0.5) * edge
        groups = merge_pieces([chosen[g] for g in footprints(xy[chosen], edge)], xy, edge, budget)
        for members in groups:
            if len(members) < self.min_pixels:
                continue
            parts, group_yaw = split_cubes(members, xy, edge, budget)
            for part in parts:
                face = xy[part][is_top[part]]
                if len(face) >= self.min_pixels and area(face, edge) > 0.5 * edge**2:
                    centre, yaw = face.mean(axis=0), face_yaw(face)
                else:  # under another cube (or a corner of its top face showing): its sides tell
                    yaw = group_yaw if len(parts) == 1 else side_yaw(xy[part], edge)
                    centre = centre_behind_faces(xy[part], yaw, camera_xy, edge)
                cut = bool(border[part].any())
                out.append(SeenCube(t, np.array([*centre, centre_z]), yaw, len(part), cut))
        return out
