"""Learning a cell's palette from one picture of known cubes (``pickgraph calibrate``).

The user lays out cubes of every type (one or more each), tells where they are (a scene graph:
positions, yaws and types) and takes one RGB-D picture. The picture is white-balanced as
perception balances every picture (the table's median colour onto the cell's ``table_rgb``), so
that the palette is learnt in the balanced colours perception compares with, whatever the light
(a palette learnt unbalanced under a warm light crowds every hue towards orange). Each type's
colour is then the median colour of the brightest half of the pixels whose points lie inside its
cubes (the faces facing the light: shading scales a colour, and brighter pixels carry less
noise). The cell's other fields are kept; its palette checks apply (two types of one colour are
refused).
"""

from __future__ import annotations

import numpy as np

from pickgraph.plugins.perception.hsv.colour import balanced, white_balance_gains
from pickgraph.plugins.perception.hsv.depth import MIN_TABLE_PIXELS, BackProjection, table_height
from pickgraph.proto.cell import CellDescription, CellError, parse_cell
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import SceneGraph

MIN_CUBE_PIXELS = 30
"""A type whose cubes show fewer pixels than this cannot be calibrated."""


def _inside(
    points: np.ndarray, position: tuple[float, ...], orientation: tuple[float, ...], half: float
) -> np.ndarray:
    """Which points lie within a cube (half edge ``half``, plus 1.5 mm for depth noise)."""
    local = (points - np.asarray(position)) @ quaternion_to_matrix(orientation)
    return np.all(np.abs(local) <= half + 1.5e-3, axis=1)


def learn_palette(
    frame: RgbdFrame, cubes: SceneGraph, cell: CellDescription, names: list[str] | None = None
) -> CellDescription:
    """``cell`` with the palette and table colour measured in ``frame`` of the known ``cubes``
    (types 0..n-1, each at least once). ``names`` name the types (default: the cell's palette
    names, then ``type<k>``). CellError (``bad_cell``) names what cannot be calibrated. Depth
    outside ``MIN_DEPTH_M``..``MAX_DEPTH_M`` is no measurement (``hsv.BackProjection``) and no
    array is sized by the depths' range: memory proportional to the frame's pixels."""
    types = sorted({e.type for e in cubes.entities})
    if not types:
        raise CellError("the known cubes are none", "cubes")
    missing = sorted(set(range(types[-1] + 1)) - set(types))
    if missing:
        raise CellError(
            f"types {missing} have no cube in the picture: every type 0..{types[-1]} needs one", "cubes"
        )
    if names and len(names) != len(types):
        raise CellError(f"{len(names)} names for {len(types)} types", "names")
    back = BackProjection.of(frame)
    z = back.heights(slice(None), slice(None))
    valid = np.isfinite(z)
    table_z = table_height(z, valid, cell.cube_edge_m)
    with np.errstate(invalid="ignore"):
        on_table = np.abs(z - table_z) < 0.15 * cell.cube_edge_m
    if np.count_nonzero(on_table) < MIN_TABLE_PIXELS:
        raise CellError("too little of the table is in view to measure its colour", "frame")
    reference = np.array(cell.table_rgb, dtype=np.float64)
    colour = balanced(
        np.ascontiguousarray(frame.colour), white_balance_gains(frame.colour, on_table, reference)
    )
    rows, cols = np.nonzero(valid & ~on_table)
    points = back.points(rows, cols)
    colours = colour[rows, cols].astype(np.float64)
    half = cell.cube_edge_m / 2
    palette = []
    for t in types:
        mask = np.zeros(len(points), dtype=bool)
        for entity in cubes.entities:
            if entity.type == t:
                mask |= _inside(points, entity.position, entity.orientation, half)
        if np.count_nonzero(mask) < MIN_CUBE_PIXELS:
            raise CellError(
                f"type {t}: its cubes show {np.count_nonzero(mask)} pixels, {MIN_CUBE_PIXELS} needed", "cubes"
            )
        seen = colours[mask]
        brightness = seen.max(axis=1)
        bright = seen[brightness >= np.median(brightness)]
        rgb = tuple(round(float(c)) for c in np.median(bright, axis=0))
        name = (
            names[t]
            if names and t < len(names)
            else (cell.palette[t].name if t < len(cell.palette) else f"type{t}")
        )
        palette.append({"name": name, "rgb": rgb})
    data = cell.model_dump()
    data.update(palette=palette)
    return parse_cell(data)
