"""Where the checks put cubes, and the service's physical checks on what a plugin shows."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pickgraph.plugin_check.report import Failed
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.messages import EntityMsg, SceneGraph


@dataclass(frozen=True)
class Layout:
    """Where the checks put cubes: around the centre of the cell's workspace."""

    cell: CellDescription
    n_types: int

    @property
    def edge(self) -> float:
        return self.cell.cube_edge_m

    @property
    def centre(self) -> tuple[float, float]:
        (x0, x1), (y0, y1) = self.cell.workspace_x_m, self.cell.workspace_y_m
        return (x0 + x1) / 2, (y0 + y1) / 2

    @property
    def step(self) -> float:
        """A quarter of the workspace's shorter side: 10 cm in the default cell."""
        (x0, x1), (y0, y1) = self.cell.workspace_x_m, self.cell.workspace_y_m
        return min(x1 - x0, y1 - y0) / 4

    def at(self, dx: float, dy: float, level: int = 0, above: float = 0.0) -> tuple[float, float, float]:
        """A cube centre ``dx``, ``dy`` steps from the centre, ``level`` cubes up, ``above`` higher."""
        x, y = self.centre
        z = self.cell.table_z_m + (level + 0.5) * self.edge + above
        return (x + dx * self.step, y + dy * self.step, z)

    def cube(
        self, name: str, kind: Literal["object", "goal"], t: int, dx: float, dy: float, level: int = 0
    ) -> EntityMsg:
        yaw = 0.37 * (len(name) + 3 * level + t)  # some yaw, the same every run
        return EntityMsg(
            id=name,
            kind=kind,
            type=t % self.n_types,
            position=self.at(dx, dy, level),
            orientation=yaw_quaternion(yaw),
        )


def physical(graph: SceneGraph, cell: CellDescription) -> tuple[None, str]:
    """The service's physical checks on the cell's table (``service.requests``' for perception)."""
    from pickgraph.policy.geometry import SceneError
    from pickgraph.policy.scene import Scene
    from pickgraph.policy.table import table_of

    objects = [e for e in graph.entities if e.kind == "object"]
    if not objects:
        return None, "no cubes"
    scene = Scene.from_arrays(
        [e.id for e in objects],
        len(objects),
        np.array([e.type for e in objects]),
        np.array([e.position for e in objects]),
        np.array([e.orientation for e in objects]),
        graph.cube_edge_m or cell.cube_edge_m,
    )
    try:
        scene.validate(workspace=table_of(cell).workspace, table_z=cell.table_z_m)
    except SceneError as error:
        raise Failed(f"{error.code}: {error.message}") from None
    return None, f"{len(objects)} cubes on the table, none floating, sunk, tilted or interpenetrating"


def xyz(position: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in position) + ")"
