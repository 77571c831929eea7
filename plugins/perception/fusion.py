"""Several views of one instant fused into one scene graph.

Each view (a fixed camera, a wrist camera at some arm pose) is read on its own
(``HsvDepthPerception.read``); the cubes of all views are then merged: two cubes of one type
whose centres lie within ``SAME_CUBE_EDGES`` of an edge are one cube seen twice (two distinct cubes
cannot be nearer than an edge), placed at the pixel-weighted mean of the views' centres and turned
by the yaw of the view that saw it best. Each fused cube keeps the names of the views that saw it.
A cube that one view saw cut by its border counts if another view saw it whole; otherwise it stays
out and is reported, so that a caller can look again. A cut piece where another view saw a whole cube of
another type is that cube misread (the layer of a sliver of a tall stack is a guess; two cubes
cannot share a place): it is no doubt.

Views that cannot be of one instant are refused with ``ViewsDisagree`` (code ``views_disagree``):
cubes of two types at one place, or tables at heights more than a quarter edge apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pickgraph.plugins.perception.hsv import HsvDepthPerception, Reading, SeenCube
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import SceneGraph
from pickgraph.proto.plugins import ViewsDisagree

SAME_CUBE_EDGES = 0.8
"""Cubes of one type from two views this near (in edges) are one cube. Half an edge left a sliver
of a cube that a wrist view saw mostly hidden (12 pixels, its centre guessed 10.9 mm off) as a
second cube beside the real one (demo --rgbd --objects 18 --types 5 --seed 29); two distinct
cubes are at least an edge apart."""


@dataclass
class FusedCube:
    """One cube of the fused scene: type, centre, yaw, and the views that saw it (whole)."""

    type: int
    position: np.ndarray
    yaw: float
    views: list[str]
    pixels: int
    best_pixels: int = 0

    def add(self, view: str, cube: SeenCube) -> None:
        total = self.pixels + cube.pixels
        self.position = (self.position * self.pixels + cube.position * cube.pixels) / total
        self.pixels = total
        if cube.pixels > self.best_pixels:
            self.yaw, self.best_pixels = cube.yaw, cube.pixels
        self.views.append(view)


@dataclass
class FusedScene:
    """The cubes all views show, and the cut cubes no view saw whole (``cut``: view, cube)."""

    cubes: list[FusedCube]
    cut: list[tuple[str, SeenCube]] = field(default_factory=list)

    def graph(self) -> SceneGraph:
        entities = [
            SeenCube(c.type, c.position, c.yaw, c.pixels).entity(f"c{n}") for n, c in enumerate(self.cubes)
        ]
        return SceneGraph(entities=entities)

    def views(self) -> dict[str, list[str]]:
        """Entity id (as in ``graph()``) -> the views that saw it."""
        return {f"c{n}": list(c.views) for n, c in enumerate(self.cubes)}


def fuse(readings: list[tuple[str, Reading]], edge: float) -> FusedScene:
    """Merge the readings of named views of one instant (see the module's docstring)."""
    names = [name for name, _ in readings]
    if len(set(names)) != len(names):
        raise ValueError(f"view names must be distinct, got {names}")
    tables = [(name, r.table_z) for name, r in readings]
    low, high = min(tables, key=lambda t: t[1]), max(tables, key=lambda t: t[1])
    if high[1] - low[1] > 0.25 * edge:
        heights = f"{1e3 * low[1]:.1f} mm high in {low[0]!r} and {1e3 * high[1]:.1f} mm in {high[0]!r}"
        raise ViewsDisagree(f"the table is {heights}", (low[0], high[0]))
    fused: list[FusedCube] = []
    # Views with more pixels per cube first: their poses seed the fused ones.
    for name, reading in sorted(readings, key=lambda r: -sum(c.pixels for c in r[1].cubes)):
        for cube in reading.cubes:
            match = _match(fused, cube, edge)
            if match is None:
                fused.append(
                    FusedCube(cube.type, cube.position.copy(), cube.yaw, [name], cube.pixels, cube.pixels)
                )
            elif match.type != cube.type:
                raise ViewsDisagree(
                    f"at ({', '.join(f'{x:.3f}' for x in cube.position)}) {match.views[0]!r} sees a cube "
                    f"of type {match.type} and {name!r} one of type {cube.type}",
                    (match.views[0], name),
                )
            elif name not in match.views:
                match.add(name, cube)
    cut = [
        (name, cube)
        for name, reading in readings
        for cube in reading.cut
        if _match(fused, cube, edge) is None
    ]
    fused.sort(
        key=lambda c: (round(float(c.position[0]), 3), round(float(c.position[1]), 3), float(c.position[2]))
    )
    return FusedScene(fused, cut)


def _match(fused: list[FusedCube], cube: SeenCube, edge: float) -> FusedCube | None:
    """The fused cube a sighting is: one of its type within ``SAME_CUBE_EDGES``, else any within
    half an edge (another type there: the views disagree, or a cut piece was misread)."""
    return _at(fused, cube, SAME_CUBE_EDGES * edge, cube.type) or _at(fused, cube, 0.5 * edge)


def _at(
    fused: list[FusedCube], cube: SeenCube, radius: float, of_type: int | None = None
) -> FusedCube | None:
    """The fused cube (of type ``of_type``, if given) within ``radius`` of ``cube``, if any."""
    for candidate in fused:
        if of_type is not None and candidate.type != of_type:
            continue
        if np.linalg.norm(candidate.position - cube.position) < radius:
            return candidate
    return None


def perceive_views(perception: HsvDepthPerception, frames: list[tuple[str, RgbdFrame]]) -> FusedScene:
    """Read each named frame and fuse them. Each view is read within ``hsv``'s own bounds, one at
    a time (only its cubes are kept): the memory is that of the largest view's reading, the time
    the views' together; merging the cubes takes time quadratic in their count (a few hundred at
    most, ``hsv.MAX_CUBES`` a view)."""
    return fuse([(name, perception.read(frame)) for name, frame in frames], perception.cell.cube_edge_m)
