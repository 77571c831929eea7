"""Scenes of cubes: the objects and goals of one instant, and the geometric relations between them.

A scene is a list of objects and a list of goals (each a cube with an id, a type and a pose), held
as arrays. The relation everything structural is derived from: cube ``a`` rests on cube ``b`` when
``a`` is one edge above ``b`` and their footprints overlap (``REST_Z_TOL``, ``REST_XY_TOL`` in
``policy.geometry``); objects rest on objects (stacks), goals on goals (stacks, or pyramids where a
goal rests on two). The task rules built on it are in ``policy.rules``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from pickgraph.policy import geometry
from pickgraph.policy.geometry import REST_XY_TOL, REST_Z_TOL, SceneError, Workspace
from pickgraph.proto.world import CUBE_EDGE_M

Kind = Literal["object", "goal"]


@dataclass(frozen=True)
class Entity:
    """One cube: an object to move or a goal to fill."""

    id: str
    kind: Kind
    type: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


class Scene:
    """Objects and goals of one instant; node order everywhere is objects, then goals.

    A scene is held as arrays (ids, types, positions, orientations), which is what planning reads;
    the ``Entity`` views are built on first use. ``Scene(objects, goals)`` builds one from entities,
    ``Scene.from_arrays`` from columns without making any.
    """

    def __init__(self, objects: Sequence[Entity], goals: Sequence[Entity], edge: float = CUBE_EDGE_M):
        entities = (*objects, *goals)
        self._init(
            tuple(e.id for e in entities),
            len(objects),
            np.array([e.type for e in entities], dtype=np.int64),
            np.array([e.position for e in entities], dtype=float).reshape(-1, 3),
            np.array([e.orientation for e in entities], dtype=float).reshape(-1, 4),
            edge,
        )
        if not self._renormalised:  # else the entities given hold the quaternions as they came
            self.__dict__["objects"] = tuple(objects)
            self.__dict__["goals"] = tuple(goals)

    @classmethod
    def from_arrays(
        cls,
        ids: Sequence[str],
        n_objects: int,
        types: np.ndarray,
        positions: np.ndarray,
        orientations: np.ndarray,
        edge: float = CUBE_EDGE_M,
    ) -> Scene:
        """Nodes ``[0, n_objects)`` are the objects, the rest the goals."""
        scene = cls.__new__(cls)
        scene._init(
            tuple(ids),
            n_objects,
            np.asarray(types, dtype=np.int64).reshape(-1),
            np.asarray(positions, dtype=float).reshape(-1, 3),
            np.asarray(orientations, dtype=float).reshape(-1, 4),
            edge,
        )
        return scene

    def _init(
        self,
        ids: tuple[str, ...],
        n_objects: int,
        types: np.ndarray,
        positions: np.ndarray,
        orientations: np.ndarray,
        edge: float,
    ) -> None:
        rows = {len(ids), len(types), len(positions), len(orientations)}
        if len(rows) != 1 or not 0 <= n_objects <= len(ids):
            raise ValueError("a scene needs one id, type, position and orientation per node")
        if not (math.isfinite(edge) and edge > 0):
            raise SceneError("bad_cube_edge", f"the cube edge must be a positive length, got {edge}")
        self.edge = float(edge)
        """The edge of every cube of the scene (metres); the rule's tolerances are fractions of it."""
        self.ids = ids
        self.n_objects = n_objects
        self.types = types
        self.positions = positions
        norms = np.sqrt((orientations**2).sum(axis=1))
        self.orientation_norms = norms
        """Each quaternion's length as given; ``orientations`` holds them normalised (zero ones kept)."""
        off_unit = np.abs(norms - 1.0) > 1e-12
        self._renormalised = bool(off_unit.any())
        if self._renormalised:
            orientations = orientations.copy()
            scale = norms[off_unit]
            orientations[off_unit] /= np.where(scale > 0, scale, 1.0)[:, None]
        self.orientations = orientations

    @staticmethod
    def of(entities: Sequence[Entity]) -> Scene:
        return Scene([e for e in entities if e.kind == "object"], [e for e in entities if e.kind == "goal"])

    def __len__(self) -> int:
        return len(self.ids)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scene):
            return NotImplemented
        return (
            self.edge == other.edge
            and self.ids == other.ids
            and self.n_objects == other.n_objects
            and np.array_equal(self.types, other.types)
            and np.array_equal(self.positions, other.positions)
            and np.array_equal(self.orientations, other.orientations)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable arrays inside

    def __repr__(self) -> str:
        return f"Scene({self.n_objects} objects, {self.n_goals} goals: {', '.join(self.ids)})"

    @property
    def n_goals(self) -> int:
        return len(self.ids) - self.n_objects

    def entity(self, node: int) -> Entity:
        """The object or goal at node index ``node``."""
        return Entity(
            self.ids[node],
            "object" if node < self.n_objects else "goal",
            int(self.types[node]),
            tuple(self.positions[node].tolist()),  # type: ignore[arg-type]
            tuple(self.orientations[node].tolist()),  # type: ignore[arg-type]
        )

    def object(self, index: int) -> Entity:
        return self.objects[index] if "objects" in self.__dict__ else self.entity(index)

    def goal(self, index: int) -> Entity:
        return self.goals[index] if "goals" in self.__dict__ else self.entity(self.n_objects + index)

    def goal_z(self, index: int) -> float:
        """The height of goal ``index``'s centre."""
        return float(self.positions[self.n_objects + index, 2])

    @cached_property
    def objects(self) -> tuple[Entity, ...]:
        return tuple(self.entity(i) for i in range(self.n_objects))

    @cached_property
    def goals(self) -> tuple[Entity, ...]:
        return tuple(self.entity(i) for i in range(self.n_objects, len(self.ids)))

    @property
    def entities(self) -> tuple[Entity, ...]:
        return self.objects + self.goals

    @cached_property
    def pairwise(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre distance, horizontal distance and height difference (row minus column) of every
        pair of nodes, each [n, n]; derived once."""
        return geometry.pairwise(self.positions)

    def rests_on(self) -> tuple[np.ndarray, np.ndarray]:
        """``[i, j]``: object i rests on object j; goal i rests on goal j."""
        return self._rests

    @cached_property
    def _rests(self) -> tuple[np.ndarray, np.ndarray]:
        """Derived once: validation (support) and the layout both ask."""
        _, dxy, dz = self.pairwise
        edge = self.edge
        on = (np.abs(dz - edge) < REST_Z_TOL * edge) & (dxy < REST_XY_TOL * edge)
        n_o = self.n_objects
        return on[:n_o, :n_o], on[n_o:, n_o:]

    def object_goal_distance(self) -> np.ndarray:
        return self.pairwise[0][: self.n_objects, self.n_objects :]

    def validate(
        self, n_types: int | None = None, workspace: Workspace | None = None, table_z: float | None = None
    ) -> None:
        """Raise ``SceneError`` for a scene no policy can plan on, or that cannot be physically so
        (``policy.geometry.validate``: ``n_types`` the types a model knows, ``workspace`` where
        cubes may lie, ``table_z`` the height of a known table top)."""
        geometry.validate(self, n_types, workspace, table_z)

    def tilt_deg(self) -> np.ndarray:
        """Per node: the angle between the vertical and the cube's most vertical face axis (0 for a
        cube resting on a face, 45 for one on an edge)."""
        return np.degrees(np.arccos(np.clip(geometry.upright(self.orientations), -1.0, 1.0)))

    def floating(self, table_z: float | None = None) -> np.ndarray:
        """Per node: neither on the table (at ``table_z``; None: the plane under the lowest cube) nor
        resting on a cube of its kind."""
        edge = self.edge
        bottoms = self.positions[:, 2] - edge / 2
        table = bottoms.min() if table_z is None else table_z
        on_table = np.abs(bottoms - table) < REST_Z_TOL * edge
        obj_on_obj, goal_on_goal = self.rests_on()
        resting = np.concatenate([obj_on_obj.any(axis=1), goal_on_goal.any(axis=1)])
        return ~(on_table | resting)

    def move(self, object_index: int, goal_index: int) -> Scene:
        """The scene after an object has been put into a goal (it takes the goal's pose)."""
        node = self.n_objects + goal_index
        return self.moved(object_index, self.positions[node], self.orientations[node])

    def moved(self, object_index: int, position: Sequence[float], orientation: Sequence[float]) -> Scene:
        """The scene after an object has been put at ``position`` (a goal's, or a spot on the table)."""
        positions, orientations = self.positions.copy(), self.orientations.copy()
        positions[object_index], orientations[object_index] = position, orientation
        return Scene.from_arrays(self.ids, self.n_objects, self.types, positions, orientations, self.edge)
