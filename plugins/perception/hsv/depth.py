"""A frame's pixels as world points and heights: the back projection, the table's height, the layers
over it, and which pixels lie on a level (top) face."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pickgraph.plugins.perception.hsv.bins import fullest_bin
from pickgraph.proto.frames import MAX_DEPTH_M, MIN_DEPTH_M, RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix

MIN_TABLE_PIXELS = 100
"""Fewer pixels at the table's height than this (in the samples that measure its height and its
colour): no table in view."""


MAX_LAYERS = 32
"""Pixels higher over the table than this many cube edges are not cubes (0.64 m of 2 cm cubes:
taller than the task generator's 18-cube stacks and than any stack an arm builds). It bounds the
layers, each grouped on its own, that a frame's heights can make."""


CHUNK = 1 << 14
"""Pixels back-projected at a time, so that the temporaries stay a fixed size."""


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


def table_height(z: np.ndarray, valid: np.ndarray, edge: float) -> float:
    """The table's height from heights ``z`` (a sample of the picture): the most common one (1 mm
    bins; the table is the largest level surface in view), refined by the median within a tenth of
    an edge."""
    sample = z[::2, ::2][valid[::2, ::2]]
    if len(sample) < MIN_TABLE_PIXELS:
        raise ValueError("cannot find the table: too few pixels with depth")
    mode = (fullest_bin(np.floor(sample * 1e3))[0] + 0.5) * 1e-3
    near = sample[np.abs(sample - mode) < 0.1 * edge]
    if len(near) < MIN_TABLE_PIXELS:
        raise ValueError("cannot find the table: no level surface in view")
    return float(np.median(near))


def in_layers(level: np.ndarray, edge: float) -> np.ndarray:
    """Which heights over the table (NaN: none) may be a cube's: above the table top's noise and
    within MAX_LAYERS layers."""
    return (level > 0.15 * edge) & (level < MAX_LAYERS * edge)


def level_pixels(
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
