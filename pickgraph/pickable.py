"""Which cubes the closed loop can still pick, and the ones it leaves out with their reason.

A cube knocked or dropped anywhere on the table stays in the task. Left out of the scenes sent to
the service are only the cubes that cannot be picked: off the table (out of its extent, or below
its top), tilted (resting on an edge: no top-down grasp takes it, and the service refuses such a
scene), or where the motion plugin says the arm cannot reach (its ``ReachCheck`` capability). The
region is the table, not the workspace: a cube beside the workspace is picked like any other.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pickgraph.policy.scene import Scene
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.messages import TILT_TOL_DEG, AvoidMove, SceneGraph
from pickgraph.proto.plugins import Reach, ReachCheck

UnpickableCode = Literal["off_table", "tilted", "unreachable", "blocked"]
"""Why a cube cannot be picked: ``off_table``, ``tilted`` and ``unreachable`` (the arm alone cannot:
the cube is left out of the scenes sent to the service), ``blocked`` (every motion to pick it was
refused for the cubes around it, and no move left can finish the task)."""


@dataclass(frozen=True)
class Unpickable:
    """A cube that cannot be picked, and why."""

    id: str
    type: int
    position: tuple[float, float, float]
    code: UnpickableCode
    reason: str
    """Why, for people: a clause that follows the cube's name and place."""

    def __str__(self) -> str:
        x, y, _ = self.position
        return f"cube {self.id} (type {self.type}) at x={x:.3f}, y={y:.3f} m {self.reason}"


@dataclass
class Pickable:
    """The checks a cube must pass to be picked, in order: on the cell's table, resting on a face
    (tilted by at most ``TILT_TOL_DEG``, the service's scene check), and within the arm's reach
    where the motion plugin is a ``ReachCheck``."""

    cell: CellDescription
    reach: ReachCheck | None
    _answers: dict[tuple[float, ...], Reach] = field(default_factory=dict)
    """``can_reach``'s answers by pose (to 0.1 mm): a cube that stays put is not asked about again."""

    def left_out(self, cubes: SceneGraph) -> list[Unpickable]:
        """The cubes of ``cubes`` that cannot be picked, each with its reason."""
        if not cubes.entities:
            return []
        scene = Scene.from_arrays(
            [e.id for e in cubes.entities],
            len(cubes.entities),
            np.array([e.type for e in cubes.entities]),
            np.array([e.position for e in cubes.entities]),
            np.array([e.orientation for e in cubes.entities]),
        )
        out = []
        for e, tilt in zip(cubes.entities, scene.tilt_deg(), strict=True):  # tilt: the service's measure
            code, reason = self._why_not(e.position, e.orientation, float(tilt))
            if code is not None:
                out.append(Unpickable(e.id, e.type, tuple(e.position), code, reason))  # type: ignore[arg-type]
        return out

    def _why_not(
        self, position: Sequence[float], orientation: Sequence[float], tilt: float
    ) -> tuple[UnpickableCode | None, str]:
        x, y, z = position
        (x0, x1), (y0, y1) = self.cell.table_x_m, self.cell.table_y_m
        if not (x0 <= x <= x1 and y0 <= y <= y1) or z < self.cell.table_z_m:
            table = f"x {x0}..{x1}, y {y0}..{y1} m, top at z={self.cell.table_z_m} m"
            return "off_table", f"fell off the table (z={z:.3f} m; the table: {table})"
        if tilt > TILT_TOL_DEG:
            return "tilted", (
                f"is tilted {tilt:.0f}° from resting on a face (at most {TILT_TOL_DEG:.0f}°): "
                "a top-down grasp cannot take it"
            )
        if self.reach is None:
            return None, ""
        key = tuple(round(v, 4) for v in (*position, *orientation))
        if key not in self._answers:
            self._answers[key] = self.reach.can_reach(position, orientation)
        answer = self._answers[key]
        if answer.ok:
            return None, ""
        return "unreachable", f"where the arm cannot reach it ({answer.code}: {answer.reason})"


def short_types(cubes: SceneGraph, goals: Counter[int]) -> dict[int, tuple[int, int]]:
    """The types with fewer cubes in ``cubes`` than the ``goals`` of that type: type -> (cubes, goals)."""
    have = Counter(e.type for e in cubes.entities)
    return {t: (have[t], n) for t, n in goals.items() if have[t] < n}


def without(cubes: SceneGraph, out: Sequence[Unpickable]) -> SceneGraph:
    """``cubes`` less the ``out`` ones."""
    gone = {c.id for c in out}
    return cubes.model_copy(update={"entities": [e for e in cubes.entities if e.id not in gone]})


def blocked(refused: dict[str, AvoidMove], cubes: SceneGraph) -> list[Unpickable]:
    """The cubes whose every pick was refused (``refusals.picks_refused``), as unpickable ones."""
    where = {e.id: e for e in cubes.entities}
    return [
        Unpickable(
            cube, where[cube].type, tuple(where[cube].position), "blocked", f"cannot be picked ({m.reason})"
        )  # type: ignore[arg-type]
        for cube, m in refused.items()
    ]
