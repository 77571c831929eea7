"""Pixels of one type and layer grouped into cubes: patches by place, pieces of one cube merged, groups of
several cubes split; within fixed budgets."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pickgraph.plugins.perception.hsv.pose import extent, side_yaw
from pickgraph.proto.messages import MAX_ENTITIES

MAX_CUBES = MAX_ENTITIES
"""More cubes than this in one frame, whole or cut (each group of at least ``min_pixels`` is one or,
split, several): ValueError. A scene graph holds at most MAX_ENTITIES; such a frame is noise."""


MAX_PIECES = 256
"""Of one type and layer, the largest this many groups are tried as pieces of one cube
(``merge_pieces``); smaller ones stay apart (a group of fewer than ``min_pixels`` is dropped)."""


MAX_MERGE_CHECKS = 256
"""Pairs of groups near enough to be one cube's that ``merge_pieces`` may try in one frame (a
table scene tries a few: a cube hidden in the middle is seen in two pieces); past it: ValueError."""


MAX_CUBES_PER_GROUP = 64
"""A group as long and wide as more cubes than this (8 x 8 side by side) is not split into cubes."""


MAX_KMEANS_POINTS = 4096
"""A group is split into cubes by k-means on at most this many of its points (evenly spread; a
cube's side face at 640x480 has a few hundred); the others go to the nearest centre."""


DENSE_GRID_CELLS = 1 << 16


DENSE_CELLS_PER_POINT = 8
"""``footprints`` draws the points on a dense grid when its bounding box holds at most
max(DENSE_GRID_CELLS, DENSE_CELLS_PER_POINT x points) cells (64 cm square at 2.5 mm: cubes of a
type and layer spread over the workspace), else it links the occupied cells alone."""


def footprints(xy: np.ndarray, edge: float) -> list[np.ndarray]:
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
    """``footprints``' patches of the occupied ``cells`` (int64 [n, 2]) without a grid: the label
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


def merge_pieces(
    groups: list[np.ndarray], xy: np.ndarray, edge: float, budget: Budget | None = None
) -> list[np.ndarray]:
    """Groups whose points fit together in one cube's footprint (1.15 edges along its axes) are
    pieces of one cube: a stack in front hid what joined them (else a side face split by an
    occluder would be two cubes).

    Pairs are tried largest groups first, in order (the first pair that fits is merged, then the
    pairs are tried again); only pairs whose bounding boxes lie within a footprint's diagonal of
    each other (no farther apart than one cube's points can be), of the ``MAX_PIECES`` largest
    groups, each pair once while neither changes. Every pair tried is one of ``budget``'s."""
    groups = sorted(groups, key=len, reverse=True)
    tried, rest = groups[:MAX_PIECES], groups[MAX_PIECES:]
    if len(tried) < 2:
        return groups
    budget = budget or Budget()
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
        if not np.all(extent(points, side_yaw(points, edge)) <= 1.15 * edge):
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


def split_cubes(
    members: np.ndarray, xy: np.ndarray, edge: float, budget: Budget | None = None
) -> tuple[list[np.ndarray], float]:
    """One group's points per cube: as many cubes as its extent along the cubes' axes holds (one
    if more than MAX_CUBES_PER_GROUP); and the group's yaw (``side_yaw`` of all its points). Each
    cube is one of ``budget``'s, spent before the k-means that splits them."""
    points = xy[members]
    yaw = side_yaw(points, edge)
    k = int(np.prod(np.maximum(1, np.round(extent(points, yaw) / edge))))
    if k == 1 or len(points) < 3 * k or k > MAX_CUBES_PER_GROUP:
        k = 1
    (budget or Budget()).spend_cubes(k)
    if k == 1:
        return [members], yaw
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-6)
    step = -(-len(points) // MAX_KMEANS_POINTS)  # ceil: at most MAX_KMEANS_POINTS points
    sample = points[::step].astype(np.float32)
    _, labels, centres = cv2.kmeans(sample, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    if step > 1:
        labels = _nearest_centre(points.astype(np.float32), centres)
    return [members[labels.ravel() == j] for j in range(k)], yaw


def _nearest_centre(points: np.ndarray, centres: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """The index of the nearest of ``centres`` to each point, a chunk of points at a time."""
    out = np.empty(len(points), dtype=np.int32)
    for start in range(0, len(points), chunk):
        part = points[start : start + chunk]
        out[start : start + chunk] = np.argmin(((part[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    return out


@dataclass
class Budget:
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
