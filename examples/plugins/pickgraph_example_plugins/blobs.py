"""A perception plugin: entry point ``blobs`` of ``pickgraph.perception``. numpy only.

1. Every pixel with a depth is back-projected into the world (pinhole intrinsics, camera-to-world
   pose, OpenCV axes: x right, y down, z forward).
2. A pixel is of cube type k when its colour points the way of palette colour k (the cosine of
   the two RGB vectors: shading scales a colour, it does not turn it) and it lies above the table.
3. Its height in cube edges says which layer of a stack it belongs to.
4. Pixels of one type and one layer are grouped into connected components; components closer
   than an edge are one cube seen in pieces.
5. A cube whose top face is seen is at that face's centre, half an edge lower. A cube under
   another shows only its sides: its centre is half an edge behind them, away from the camera.

Limits (a template's): no yaw (every cube is reported unturned), no white balance (the light must
be the palette's), cubes of one type touching side by side read as one.

Template: replace steps 2-5 with your detector; keep the contract — a ``SceneGraph`` of cubes of
kind ``object`` at their centres in the world frame, or an exception to refuse the frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.cell import CellDescription
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import EntityMsg, SceneGraph


@dataclass
class BlobPerception:
    """Options: ``cell`` (palette, table, cube edge; given by pickgraph), ``n_types`` (the types to
    look for, the model's; given by pickgraph; default the whole palette), ``min_pixels`` (smaller
    blobs are noise), ``min_similarity`` (the cosine a pixel's colour needs to its palette colour)."""

    cell: CellDescription = field(default_factory=CellDescription.default)
    n_types: int | None = None
    min_pixels: int = 20
    min_similarity: float = 0.97

    def __post_init__(self) -> None:
        if self.n_types is not None and not 1 <= self.n_types <= len(self.cell.palette):
            raise ValueError(f"n_types must be 1..{len(self.cell.palette)} (the palette), got {self.n_types}")

    def perceive(self, frame: RgbdFrame) -> SceneGraph:
        edge, table_z = self.cell.cube_edge_m, self.cell.table_z_m
        points = world_points(frame)
        height = (points[..., 2] - table_z) / edge  # in edges above the table top (NaN: no depth)
        types = self._types(frame.colour)
        tops = _flat(points[..., 2], 0.15 * edge)
        layer = _layers(height, tops, self.cell.max_stack_cubes)
        camera_xy = np.asarray(frame.camera.pose.position[:2])
        found: list[tuple[int, int, np.ndarray]] = []  # (type, layer, centre xy), top layer first
        for level in sorted(set(np.unique(layer[types >= 0]).tolist()) - {-1}, reverse=True):
            for t in np.unique(types[(layer == level) & (types >= 0)]):
                mask = (types == t) & (layer == level)
                for group in _pieces_to_cubes(_components(mask, self.min_pixels), points, edge):
                    xyz, top = points.reshape(-1, 3)[group], tops.reshape(-1)[group]
                    # A top face under a cube of the next layer shows only where the two cubes' yaws
                    # differ: its corners, not its centre.
                    covered = any(
                        above == level + 1 and np.linalg.norm(xy - xyz[:, :2].mean(axis=0)) < edge
                        for _, above, xy in found
                    )
                    xy = _centre_xy(xyz, top & (not covered), camera_xy, edge)
                    found.append((int(t), level, xy))
        entities = [
            EntityMsg(
                id=f"c{k}",
                kind="object",
                type=t,
                position=(float(xy[0]), float(xy[1]), table_z + (level + 0.5) * edge),
            )
            for k, (t, level, xy) in enumerate(found)
        ]
        return SceneGraph(entities=entities)

    def _types(self, colour: np.ndarray) -> np.ndarray:
        """Per pixel: the palette type its colour points to, or -1 (the table, or no type)."""
        rgb = colour.astype(np.float32)
        norm = np.linalg.norm(rgb, axis=-1)
        unit = rgb / np.maximum(norm, 1.0)[..., None]
        palette = np.array(self.cell.colours[: self.n_types or None], dtype=np.float32)
        palette /= np.linalg.norm(palette, axis=-1, keepdims=True)
        table = np.asarray(self.cell.table_rgb, dtype=np.float32)
        similarity = unit @ palette.T  # [h, w, types]
        best = np.argmax(similarity, axis=-1)
        score = np.take_along_axis(similarity, best[..., None], axis=-1)[..., 0]
        to_table = unit @ (table / np.linalg.norm(table))
        vivid = (score >= self.min_similarity) & (score > to_table) & (norm > 40.0)  # not black
        return np.where(vivid, best, -1)


def world_points(frame: RgbdFrame) -> np.ndarray:
    """[h, w, 3] world coordinates of every pixel (NaN where there is no depth)."""
    k = frame.camera.intrinsics
    depth = frame.depth_m().astype(np.float64)
    v, u = np.mgrid[0 : frame.height, 0 : frame.width]
    in_camera = np.stack([(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth], axis=-1)
    rotation = quaternion_to_matrix(frame.camera.pose.orientation)
    return np.asarray(in_camera @ rotation.T + np.asarray(frame.camera.pose.position))


def _components(mask: np.ndarray, min_pixels: int) -> list[np.ndarray]:
    """The 4-connected components of ``mask`` of at least ``min_pixels``, as flat pixel indices.

    Union by minimum label with pointer jumping: each round links neighbours to the smaller
    label, then every label jumps to its label's label; a few rounds for blobs of any shape."""
    width = mask.shape[1]
    flat = np.flatnonzero(mask)
    if not len(flat):
        return []
    pairs = []
    for step, same_row in ((1, True), (width, False)):
        neighbour = flat + step
        found = np.searchsorted(flat, neighbour)
        found = np.minimum(found, len(flat) - 1)
        linked = flat[found] == neighbour
        if same_row:
            linked &= neighbour % width != 0  # not wrapped round to the next row
        pairs.append(np.stack([np.flatnonzero(linked), found[linked]], axis=1))
    a, b = np.concatenate(pairs).T
    label = np.arange(len(flat))
    while True:
        low = np.minimum(label[a], label[b])
        before = label.copy()
        np.minimum.at(label, a, low)
        np.minimum.at(label, b, low)
        while not np.array_equal(label, label[label]):
            label = label[label]
        if np.array_equal(label, before):
            break
    _, inverse, counts = np.unique(label, return_inverse=True, return_counts=True)
    return [flat[inverse == k] for k in np.flatnonzero(counts >= min_pixels)]


def _pieces_to_cubes(pieces: list[np.ndarray], points: np.ndarray, edge: float) -> list[np.ndarray]:
    """Pieces whose centres lie within an edge of each other (table plane) are one cube."""
    flat = points.reshape(-1, 3)
    groups: list[list[np.ndarray]] = []
    centres: list[np.ndarray] = []
    for piece in sorted(pieces, key=len, reverse=True):
        centre = flat[piece, :2].mean(axis=0)
        near = [k for k, c in enumerate(centres) if np.linalg.norm(c - centre) < edge]
        if near:
            groups[near[0]].append(piece)
        else:
            groups.append([piece])
            centres.append(centre)
    return [np.concatenate(group) for group in groups]


def _layers(height: np.ndarray, flat: np.ndarray, max_layers: int) -> np.ndarray:
    """Per pixel: the layer of cubes it lies in (0: on the table), or -1 (the table, unsure).
    ``flat``: the pixels of top faces."""
    h = np.nan_to_num(height, nan=-1.0)
    nearest = np.round(h)
    # A top face of layer L lies at height L + 1; a side face of layer L between L and L + 1.
    # Side pixels within 0.1 edge of a layer's boundary could be either: left out.
    on_top = flat & (np.abs(h - nearest) < 0.15)
    side = ~flat & (h - np.floor(h) > 0.1) & (h - np.floor(h) < 0.9)
    layer = np.where(on_top, nearest - 1, np.where(side, np.floor(h), -1)).astype(int)
    return np.where((layer >= 0) & (layer <= max_layers), layer, -1)


def _flat(z: np.ndarray, tolerance: float, rows: int = 2) -> np.ndarray:
    """Per pixel: whether the height hardly changes ``rows`` up and down the picture (a top face,
    not a side: on a side each row down the picture is millimetres lower)."""
    flat = np.zeros(z.shape, dtype=bool)
    with np.errstate(invalid="ignore"):  # NaN (no depth) compares False: not flat
        flat[rows:-rows] = np.abs(z[2 * rows :] - z[: -2 * rows]) < tolerance
    return flat


def _centre_xy(xyz: np.ndarray, top: np.ndarray, camera_xy: np.ndarray, edge: float) -> np.ndarray:
    """A cube's centre in the table plane from its pixels' points (``top``: those on its top face)."""
    if np.count_nonzero(top) >= 10:
        return np.asarray(xyz[top, :2].mean(axis=0))
    sides = xyz[~top, :2].mean(axis=0) if np.any(~top) else xyz[:, :2].mean(axis=0)
    away = sides - camera_xy
    return np.asarray(sides + edge / 2 * away / max(float(np.linalg.norm(away)), 1e-9))
