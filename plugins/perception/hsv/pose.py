"""A cube's yaw and centre on the table from its pixels' places: from a top face, or from side faces."""

from __future__ import annotations

import math

import numpy as np

from pickgraph.plugins.perception.hsv.bins import fullest_bin
from pickgraph.proto.geometry import wrap_quarter_turn


def cube_axes(yaw: float) -> np.ndarray:
    """Columns: a cube's horizontal axes at ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def extent(points: np.ndarray, yaw: float) -> np.ndarray:
    """The 2nd-98th percentile extent of points along a cube's two axes."""
    low, high = np.percentile(points @ cube_axes(yaw), [2, 98], axis=0)
    return np.asarray(high - low)


def area(xy: np.ndarray, edge: float) -> float:
    """The table area that points ``xy`` cover, on a grid of a tenth of an edge."""
    cell = edge / 10
    return len(np.unique(np.floor(xy / cell).astype(int), axis=0)) * cell * cell


def face_yaw(xy: np.ndarray) -> float:
    """The yaw of a square face from its points, in [-pi/4, pi/4). Over a filled square turned by
    ``yaw``, the fourth-order moment sum (z - mean)^4 (z = x + iy) points along -exp(4i yaw)
    (for yaw 0 it is sum x^4 - 6 x^2 y^2 + y^4 < 0): the yaw is the angle of minus it, over four."""
    z = (xy[:, 0] - xy[:, 0].mean()) + 1j * (xy[:, 1] - xy[:, 1].mean())
    return wrap_quarter_turn(float(np.angle(-np.sum(z**4))) / 4.0)


def centre_behind_faces(xy: np.ndarray, yaw: float, camera_xy: np.ndarray, edge: float) -> np.ndarray:
    """The centre of a cube from points of its side faces. Along each of the cube's axes, a face
    seen squarely shows as many points at one coordinate: the centre is half an edge behind it, away
    from the camera. Along an axis no face shows that way, the middle of the points' extent."""
    axes = cube_axes(yaw)
    along = xy @ axes
    toward_camera = (camera_xy - xy.mean(axis=0)) @ axes
    centre = np.empty(2)
    step = edge / 20  # 1 mm bins for 2 cm cubes
    for k in range(2):
        fullest, count = fullest_bin(np.floor(along[:, k] / step))
        if count >= 0.25 * len(xy):
            face = (fullest + 0.5) * step
            centre[k] = face - math.copysign(0.5 * edge, toward_camera[k])
        else:
            low, high = np.percentile(along[:, k], [2, 98])
            centre[k] = 0.5 * (low + high)
    return axes @ centre


def _turns(degrees: np.ndarray) -> np.ndarray:
    """Rotations [turns, 2, 2] by the given yaws."""
    yaw = np.radians(degrees)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


_COARSE_DEG = np.arange(-45.0, 45.0, 5.0)


_COARSE = _turns(_COARSE_DEG)


_FINE_STEPS_DEG = np.arange(-4.0, 5.0, 1.0)


MAX_YAW_POINTS = 400
"""``side_yaw`` looks at this many points of a group at most (evenly spread; a tall side face has
thousands)."""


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


def side_yaw(xy: np.ndarray, edge: float) -> float:
    """The yaw of a cube from points of its side faces: seen from above they lie on one or two
    perpendicular lines, which collapse to single values along the cube's own axes. The yaw (modulo
    a quarter turn, in 1° steps) is the one that packs the points into the fewest bins of a
    twentieth of an edge: found on a 5° grid, then refined in 1° steps around the best (27 turns
    tried instead of 90)."""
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
    only two 1 mm bins)."""
    along = xy @ cube_axes(yaw)
    total = 0j
    for k in range(2):
        peak = (fullest_bin(np.floor(along[:, k] / step))[0] + 0.5) * step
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
