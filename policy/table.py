"""Free spots on the table, where a set-aside cube can go.

A spot is a cube-centre position on the table plane (the plane under the lowest cube of the scene),
inside the workspace by one edge, and at least ``clearance_m`` (centre to centre, horizontally)
from every object and every goal of the scene — filled or not, so a spot is never where a goal
will need the space — so that the hand reaches it past its neighbours. Of the spots at least
``preferred_clearance_m`` clear, the one nearest to the cube's current place is taken (the
shortest carry); when there is none, the most open spot.

The clearances are the hand's, not the cube's: the Panda's fingers open to twice the edge and
pass ~2.5 cm beside the cube, and its hand reaches 10 cm along the fingers' travel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pickgraph.policy.geometry import Workspace
from pickgraph.policy.scene import Scene
from pickgraph.proto.cell import CellDescription


@dataclass(frozen=True)
class TableArea:
    """Where set-aside cubes may go: the cell's workspace and the hand's clearances (metres)."""

    workspace: Workspace = field(default_factory=Workspace)
    clearance_m: float = 0.05
    """Smallest horizontal centre distance from a spot to any cube of the scene."""
    preferred_clearance_m: float = 0.12
    """Spots this clear are preferred, nearest first; below it, the most open spot is taken. The
    Panda's hand reaches 10 cm from the finger axis: at 12 cm no neighbour is under it."""
    step_m: float = 0.005
    """Grid of candidate spots."""


SPOT_CLEARANCE_PER_EDGE = 1.25
SPOT_CLEARANCE_BASE_M = 0.025
"""A spot's clearance grows with the cube: half an edge for the fingers opened around it and the
neighbour's half-diagonal (0.71 edge), beside 2.5 cm of finger and clearance: 5 cm at 2 cm cubes,
5.6 cm at 2.5 cm. At 5 cm, 2.5 cm cubes set aside were refused (their neighbours 0.1-0.6 mm too
close to the fingers, `pickgraph hardware`)."""


def table_of(cell: CellDescription) -> TableArea:
    """The table area of a cell description: its workspace, and the hand's clearances for its cubes."""
    clearance = SPOT_CLEARANCE_BASE_M + SPOT_CLEARANCE_PER_EDGE * cell.cube_edge_m
    return TableArea(
        Workspace(cell.workspace_x_m, cell.workspace_y_m, cell.table_x_m, cell.table_y_m),
        clearance_m=clearance,
        preferred_clearance_m=max(TableArea.preferred_clearance_m, 2 * clearance),
    )


def free_spot(
    scene: Scene, obj: int, area: TableArea, refused: Sequence[Sequence[float]] = ()
) -> tuple[float, float, float] | None:
    """A free table spot for object ``obj`` of ``scene``, or None when the table has none left;
    spots within ``clearance_m`` of a ``refused`` one (where the cell could not set a cube) are not.

    Shapes:
        scene positions [n, 3]; the grid of candidates [k, 2] with k ~ (0.4 / step)^2.
    """
    edge = scene.edge
    (x0, x1), (y0, y1) = area.workspace.x, area.workspace.y
    xs = np.arange(x0 + edge, x1 - edge + 1e-9, area.step_m)
    ys = np.arange(y0 + edge, y1 - edge + 1e-9, area.step_m)
    if not len(xs) or not len(ys):
        return None
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    # Where the cube stands counts as taken: a set-aside must move it (a table cube is set aside to
    # be picked anew from elsewhere; its own spot, always the nearest, left it where it was).
    others = scene.positions[:, :2]
    if len(refused):
        others = np.concatenate([others, np.asarray(refused, dtype=float).reshape(-1, 3)[:, :2]])
    gap = np.sqrt(((grid[:, None, :] - others[None, :, :]) ** 2).sum(axis=-1)).min(axis=1)
    here = scene.positions[obj, :2]
    roomy = gap >= area.preferred_clearance_m
    if roomy.any():
        candidates = np.flatnonzero(roomy)
        best = candidates[np.argmin(((grid[candidates] - here) ** 2).sum(axis=1))]
    elif gap.max() >= area.clearance_m:
        best = int(np.argmax(gap))
    else:
        return None
    table = float(scene.positions[:, 2].min()) - edge / 2
    x, y = grid[best]
    return float(x), float(y), table + edge / 2
