"""The task model: scenes of cubes, the structure derived from their geometry, and the rules.

This module is the one place for the stacking rule. A scene is a list of objects and a list of
goals (each a cube with an id, a type and a pose). Everything structural is *derived* from the
geometry with the named tolerances below:

- cube ``a`` rests on cube ``b`` when ``a`` is one edge above ``b`` and their footprints overlap;
  objects rest on objects (stacks), goals on goals (stacks, or pyramids where a goal rests on two);
- an object sits in a goal when their centres coincide; the goal is then occupied, and *filled*
  when the object has the goal's type (the object is then *placed*);
- an object is pickable when it sits in no goal and no pickable object rests on it (the highest
  free object of its stack);
- a goal is open when it is unoccupied and every goal under it is occupied (the lowest free goal);
- a move puts a pickable object into an open goal of the same type;
- reachability (paper IV-C): a pickable object whose type is the type of some open goal, an open
  goal whose type is the type of some pickable object.

The abstract state used by the search is two bitmasks, ``remaining`` (objects not yet in a goal)
and ``occupied`` (goals holding an object), over the fixed precedence of one scene.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from pickgraph.proto.errors import CodedError
from pickgraph.proto.messages import QUATERNION_NORM_TOL, TILT_TOL_DEG
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_X_M, TABLE_Y_M, WORKSPACE_X_M, WORKSPACE_Y_M

Kind = Literal["object", "goal"]

# Tolerances in cube edges, so that one rule holds for any cube size (the scene carries its edge).
REST_Z_TOL = 0.25
"""How far from exactly one edge the vertical gap of two resting cubes may be."""
REST_XY_TOL = 0.75
"""Largest horizontal centre distance at which one cube still rests on another (a pyramid's
half-edge offset is inside it; two cubes side by side, one edge apart, are outside)."""
INSIDE_TOL = 0.5
"""Largest centre distance at which an object sits in a goal."""
COINCIDE_TOL = 0.5
"""Two objects (or two goals) closer than this would occupy one place: the scene is refused."""
PENETRATION_TOL = 0.15
"""Two cubes of one kind whose volumes overlap deeper than this are refused (perception noise of a
millimetre or two on 2 cm cubes stays below it)."""
WORKSPACE_MARGIN = 1.0
"""How far outside the workspace rectangle a goal's centre may lie, in edges."""
_MIN_UPRIGHT = math.cos(math.radians(TILT_TOL_DEG))
"""The vertical component of the most vertical face axis of a cube resting on a face."""


@dataclass(frozen=True)
class Workspace:
    """Where a cell builds stacks (``x``, ``y``: goals and set-aside spots lie in it) and the table
    top around it (``table_x``, ``table_y``: objects may lie anywhere on it, the arm reaching them
    or not). Metres, world frame."""

    x: tuple[float, float] = WORKSPACE_X_M
    y: tuple[float, float] = WORKSPACE_Y_M
    table_x: tuple[float, float] = TABLE_X_M
    table_y: tuple[float, float] = TABLE_Y_M


class SceneError(CodedError, ValueError):
    """A scene that cannot be planned on; ``entity`` names the offending object or goal."""

    def __init__(self, code: str, message: str, entity: str | None = None):
        super().__init__(code, message, None, entity)  # no field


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
    def _pairwise(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre distance, horizontal distance and height difference (row minus column) of every pair.

        The coordinates first, so that each difference is a contiguous [n, n] block of one [3, n, n]
        array: 36 nodes took 40 us as one strided [n, n, 3] difference, 14 us one coordinate at a
        time, 12 us so (the same operations on each element, so the same values).
        """
        coordinates = np.ascontiguousarray(self.positions.T)
        d = coordinates[:, :, None] - coordinates[:, None, :]
        squares = d * d
        dxy = np.sqrt(squares[0] + squares[1])
        dist = dxy * dxy
        dist += squares[2]
        return np.sqrt(dist, out=dist), dxy, d[2]

    def rests_on(self) -> tuple[np.ndarray, np.ndarray]:
        """``[i, j]``: object i rests on object j; goal i rests on goal j."""
        return self._rests

    @cached_property
    def _rests(self) -> tuple[np.ndarray, np.ndarray]:
        """Derived once: validation (support) and the layout both ask."""
        _, dxy, dz = self._pairwise
        edge = self.edge
        on = (np.abs(dz - edge) < REST_Z_TOL * edge) & (dxy < REST_XY_TOL * edge)
        n_o = self.n_objects
        return on[:n_o, :n_o], on[n_o:, n_o:]

    def object_goal_distance(self) -> np.ndarray:
        return self._pairwise[0][: self.n_objects, self.n_objects :]

    def validate(
        self, n_types: int | None = None, workspace: Workspace | None = None, table_z: float | None = None
    ) -> None:
        """Raise ``SceneError`` for a scene no policy can plan on, or that cannot be physically so.

        Physically impossible: a cube outside the ``workspace`` (when given), two cubes of one kind
        interpenetrating, a cube neither on the table (the plane under the lowest cube) nor resting
        on cubes of its kind; with ``table_z`` (the height of a known table top), also a cube sunk
        into it. A goal configuration may use fewer cubes of a type than there are (the spare cubes
        stay, or are set aside when in the way), never more.
        """
        self._check_entries(n_types, workspace)
        dist = self._pairwise[0]
        near = dist < COINCIDE_TOL * self.edge
        n_o = self.n_objects
        if np.count_nonzero(near[:n_o, :n_o]) + np.count_nonzero(near[n_o:, n_o:]) > len(self.ids):
            self._check_overlap()  # more than the diagonal: say which two
        self._check_interpenetration()
        self._check_support(table_z)

    def _check_entries(self, n_types: int | None, workspace: Workspace | None) -> None:
        """Ids, poses, types and counts; each refusal names the first entity at fault."""
        ids, types, n_o = self.ids, self.types, self.n_objects
        if len(set(ids)) != len(ids):
            dup = next(i for i, count in Counter(ids).items() if count > 1)
            raise SceneError("duplicate_id", f"two entities have the id {dup!r}", dup)
        bad = ~(np.isfinite(self.positions).all(axis=1) & np.isfinite(self.orientations).all(axis=1))
        if bad.any():
            e = self.entity(int(np.argmax(bad)))
            raise SceneError("non_finite", f"{e.kind} {e.id!r} has a non-finite pose", e.id)
        off_unit = np.abs(self.orientation_norms - 1.0) > QUATERNION_NORM_TOL
        if off_unit.any():
            node = int(np.argmax(off_unit))
            e = self.entity(node)
            raise SceneError(
                "bad_orientation",
                f"{e.kind} {e.id!r} has a quaternion of length {self.orientation_norms[node]:.4g}: a "
                f"rotation's is 1 (within {QUATERNION_NORM_TOL} it is normalised)",
                e.id,
            )
        self._check_tilt()
        if workspace is not None:  # before any distance: a cube at 1e38 m would overflow them
            self._check_workspace(workspace)
        out_of_range = (types < 0) | (types >= n_types if n_types is not None else False)
        if out_of_range.any():
            e = self.entity(int(np.argmax(out_of_range)))
            limit = f"0..{n_types - 1}" if n_types is not None else "0 or more"
            raise SceneError(
                "type_out_of_range", f"{e.kind} {e.id!r} has type {e.type}; the model knows {limit}", e.id
            )
        size = int(types.max()) + 1 if len(types) else 0
        objects, goals = np.bincount(types[:n_o], minlength=size), np.bincount(types[n_o:], minlength=size)
        if (goals > objects).any():
            t = int(np.argmax(goals > objects))
            example = self.entity(n_o + int(np.argmax(types[n_o:] == t)))
            raise SceneError(
                "goals_exceed_objects",
                f"type {t} has {goals[t]} goals but only {objects[t]} objects to fill them",
                example.id,
            )

    def _check_overlap(self) -> None:
        """Two objects (or two goals) closer than ``COINCIDE_TOL``: the first such pair, refused."""
        ids, n_o = self.ids, self.n_objects
        dist = self._pairwise[0]
        for block in (slice(0, n_o), slice(n_o, len(ids))):
            within = dist[block, block]
            if np.count_nonzero(within < COINCIDE_TOL * self.edge) > len(within):  # more than the diagonal
                within = within + np.eye(len(within)) * 1e9
                i, j = (int(k) + block.start for k in np.unravel_index(np.argmin(within), within.shape))
                first, second = self.entity(i), self.entity(j)
                raise SceneError(
                    "overlap", f"{first.kind}s {first.id!r} and {second.id!r} occupy one place", second.id
                )

    def _upright(self) -> np.ndarray:
        """Per node: the vertical component of the cube's most vertical face axis (1: on a face)."""
        w, x, y, z = self.orientations.T
        # The world's z axis in the cube's frame: the third row of the rotation matrix.
        up = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)
        return np.abs(up).max(axis=1)

    def tilt_deg(self) -> np.ndarray:
        """Per node: the angle between the vertical and the cube's most vertical face axis (0 for a
        cube resting on a face, 45 for one on an edge)."""
        return np.degrees(np.arccos(np.clip(self._upright(), -1.0, 1.0)))

    def _check_tilt(self) -> None:
        """Every cube rests on a face: its most vertical face axis within ``TILT_TOL_DEG``."""
        tilted = self._upright() < _MIN_UPRIGHT
        if tilted.any():
            node = int(np.argmax(tilted))
            e = self.entity(node)
            raise SceneError(
                "tilted",
                f"{e.kind} {e.id!r} is tilted {self.tilt_deg()[node]:.0f}° from resting on a face "
                f"(at most {TILT_TOL_DEG:.0f}°): on an edge it is neither stacked on nor gripped",
                e.id,
            )

    def _check_workspace(self, workspace: Workspace) -> None:
        """Goals lie in the workspace (by a margin of ``WORKSPACE_MARGIN`` edges); objects on the table."""
        margin = WORKSPACE_MARGIN * self.edge
        x, y = self.positions[:, 0], self.positions[:, 1]
        goal = np.arange(len(self.ids)) >= self.n_objects
        x_range = (
            np.where(goal, workspace.x[0] - margin, workspace.table_x[0]),
            np.where(goal, workspace.x[1] + margin, workspace.table_x[1]),
        )
        y_range = (
            np.where(goal, workspace.y[0] - margin, workspace.table_y[0]),
            np.where(goal, workspace.y[1] + margin, workspace.table_y[1]),
        )
        outside = (x < x_range[0]) | (x > x_range[1]) | (y < y_range[0]) | (y > y_range[1])
        if outside.any():
            e = self.entity(int(np.argmax(outside)))
            if e.kind == "goal":
                (x0, x1), (y0, y1) = workspace.x, workspace.y
                where = f"the workspace x {x0}..{x1}, y {y0}..{y1} m"
            else:
                where = (
                    f"the table x {workspace.table_x[0]}..{workspace.table_x[1]}, "
                    f"y {workspace.table_y[0]}..{workspace.table_y[1]} m"
                )
            raise SceneError(
                "outside_workspace",
                f"{e.kind} {e.id!r} at x={e.position[0]:.3g}, y={e.position[1]:.3g} m is outside {where}",
                e.id,
            )

    def _check_interpenetration(self) -> None:
        """Two upright cubes of one kind overlap when their heights overlap and their yawed squares
        do (separating axes: the four edge normals of the two squares)."""
        _, dxy, dz = self._pairwise
        edge, n_o = self.edge, self.n_objects
        depth_z = edge - np.abs(dz)
        close = (depth_z > PENETRATION_TOL * edge) & (dxy < math.sqrt(2) * edge)
        # Every cube is close to itself; only a pair of one kind beyond that needs the square test.
        # Checked first, since almost no scene has one: 42 us a scene before, 5 us so (36 nodes).
        if np.count_nonzero(close[:n_o, :n_o]) + np.count_nonzero(close[n_o:, n_o:]) == len(self.ids):
            return
        same_kind = np.zeros_like(dxy, dtype=bool)
        same_kind[:n_o, :n_o] = same_kind[n_o:, n_o:] = True
        close = np.triu(same_kind & close, 1)
        if not close.any():
            return
        w, qx, qy, qz = self.orientations.T
        yaw = np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
        for i, j in zip(*np.nonzero(close), strict=True):
            axes = np.array([yaw[i], yaw[i] + math.pi / 2, yaw[j], yaw[j] + math.pi / 2])
            normals = np.stack([np.cos(axes), np.sin(axes)], axis=1)
            centre_gap = np.abs(normals @ (self.positions[i, :2] - self.positions[j, :2]))
            radius_i = 0.5 * edge * (np.abs(np.cos(axes - yaw[i])) + np.abs(np.sin(axes - yaw[i])))
            radius_j = 0.5 * edge * (np.abs(np.cos(axes - yaw[j])) + np.abs(np.sin(axes - yaw[j])))
            depth_xy = float((radius_i + radius_j - centre_gap).min())
            if min(depth_xy, float(depth_z[i, j])) > PENETRATION_TOL * edge:
                first, second = self.entity(int(i)), self.entity(int(j))
                raise SceneError(
                    "interpenetrating",
                    f"{first.kind}s {first.id!r} and {second.id!r} overlap by {depth_xy * 1e3:.1f} mm: "
                    "two solid cubes cannot",
                    second.id,
                )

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

    def _check_support(self, table_z: float | None) -> None:
        """Every cube lies on the table (at ``table_z``; None: the plane under the lowest cube) or
        rests on cubes of its kind."""
        if not len(self):
            return
        bottoms = self.positions[:, 2] - self.edge / 2
        table = bottoms.min() if table_z is None else table_z
        sunk = bottoms < table - REST_Z_TOL * self.edge
        if sunk.any():
            e = self.entity(int(np.argmax(sunk)))
            depth = table - bottoms[int(np.argmax(sunk))]
            raise SceneError(
                "interpenetrating", f"{e.kind} {e.id!r} is {depth * 1e3:.0f} mm into the table top", e.id
            )
        floating = self.floating(table)
        if floating.any():
            e = self.entity(int(np.argmax(floating)))
            gap = bottoms[int(np.argmax(floating))] - table
            raise SceneError(
                "floating",
                f"{e.kind} {e.id!r} is {gap * 1e3:.0f} mm above the table with no {e.kind} under it",
                e.id,
            )

    def move(self, object_index: int, goal_index: int) -> Scene:
        """The scene after an object has been put into a goal (it takes the goal's pose)."""
        node = self.n_objects + goal_index
        return self.moved(object_index, self.positions[node], self.orientations[node])

    def moved(self, object_index: int, position: Sequence[float], orientation: Sequence[float]) -> Scene:
        """The scene after an object has been put at ``position`` (a goal's, or a spot on the table)."""
        positions, orientations = self.positions.copy(), self.orientations.copy()
        positions[object_index], orientations[object_index] = position, orientation
        return Scene.from_arrays(self.ids, self.n_objects, self.types, positions, orientations, self.edge)


_BIT_VALUES = np.left_shift(np.int64(1), np.arange(62, dtype=np.int64))
"""2**j for the bits of one int64 row mask."""


def _row_bits(flags: np.ndarray) -> tuple[int, ...]:
    """The bitmask of each row of a boolean matrix: bit j of row i is ``flags[i, j]``."""
    width = flags.shape[1]
    if width <= 62:  # one int64 per row: a sum of distinct powers of two, exact (2 us, not 4.4)
        return tuple((flags @ _BIT_VALUES[:width]).tolist())
    packed = np.packbits(flags, axis=1, bitorder="little")
    return tuple(int.from_bytes(row.tobytes(), "little") for row in packed)


@dataclass(frozen=True)
class Layout:
    """The precedence structure of one scene, fixed while the task runs."""

    object_types: tuple[int, ...]
    goal_types: tuple[int, ...]
    object_blockers: tuple[int, ...]
    """Bitmask of the objects resting directly on each object."""
    object_supports: tuple[int, ...]
    """Bitmask of the objects directly under each object."""
    goal_supports: tuple[int, ...]
    """Bitmask of the goals directly under each goal."""
    goal_carries: tuple[int, ...]
    """Bitmask of the goals resting directly on each goal."""
    object_goal: tuple[int, ...]
    """The goal each object sits in, or -1."""
    misplaced_objects: int
    """Bitmask of the objects sitting in a goal of another type (the task can no longer complete)."""
    misfilled_goals: int
    """Bitmask of the goals holding an object of another type."""

    @staticmethod
    def of(scene: Scene) -> Layout:
        n_o, n_g = scene.n_objects, scene.n_goals
        obj_on_obj, goal_on_goal = scene.rests_on()
        object_goal = np.full(n_o, -1)
        if n_o and n_g:
            dist = scene.object_goal_distance()
            nearest = dist.argmin(axis=1)
            inside = dist[np.arange(n_o), nearest] < INSIDE_TOL * scene.edge
            object_goal[inside] = nearest[inside]
        # Python lists from here on: indexing numpy scalars one by one costs more than the lists.
        object_types, goal_types = scene.types[:n_o].tolist(), scene.types[n_o:].tolist()
        goal_of = object_goal.tolist()
        misplaced = misfilled = 0
        for obj, goal in enumerate(goal_of):
            if goal >= 0 and object_types[obj] != goal_types[goal]:
                misplaced |= 1 << obj
                misfilled |= 1 << goal
        # Each relation and its transpose in one call: [on; on^T] -> rows of both directions.
        object_rows = _row_bits(np.concatenate([obj_on_obj.T, obj_on_obj]))
        goal_rows = _row_bits(np.concatenate([goal_on_goal, goal_on_goal.T]))
        return Layout(
            object_types=tuple(object_types),
            goal_types=tuple(goal_types),
            object_blockers=object_rows[:n_o],
            object_supports=object_rows[n_o:],
            goal_supports=goal_rows[:n_g],
            goal_carries=goal_rows[n_g:],
            object_goal=tuple(goal_of),
            misplaced_objects=misplaced,
            misfilled_goals=misfilled,
        )


@dataclass(frozen=True)
class TaskState:
    """Which objects are still to be moved and which goals are occupied, over one layout."""

    layout: Layout
    remaining: int
    occupied: int

    @staticmethod
    def of(scene: Scene) -> TaskState:
        layout = Layout.of(scene)
        remaining = occupied = 0
        for obj, goal in enumerate(layout.object_goal):
            if goal < 0:
                remaining |= 1 << obj
            else:
                occupied |= 1 << goal
        return TaskState(layout, remaining, occupied)

    def pickable(self) -> list[int]:
        """Highest free objects: still to be moved, with nothing still to be moved resting on them."""
        return list(self._pickable)

    def open_goals(self) -> list[int]:
        """Lowest free goals: unoccupied, with every goal under them occupied."""
        return list(self._open_goals)

    # Asked for several times per decision (moves, reachability, the guard): derived once.

    @cached_property
    def _pickable(self) -> tuple[int, ...]:
        rem = self.remaining
        return tuple(
            i for i, blockers in enumerate(self.layout.object_blockers) if rem >> i & 1 and not blockers & rem
        )

    @cached_property
    def _open_goals(self) -> tuple[int, ...]:
        occ = self.occupied
        return tuple(
            g
            for g, supports in enumerate(self.layout.goal_supports)
            if not occ >> g & 1 and not supports & ~occ
        )

    def moves(self) -> list[tuple[int, int]]:
        """Every valid (object, goal) pair: a highest free object into a lowest free goal of its type."""
        goals = self.open_goals()
        ot, gt = self.layout.object_types, self.layout.goal_types
        return [(o, g) for o in self.pickable() for g in goals if ot[o] == gt[g]]

    def is_valid(self, obj: int, goal: int) -> bool:
        return (obj, goal) in set(self.moves())

    def apply(self, obj: int, goal: int) -> TaskState:
        return TaskState(self.layout, self.remaining & ~(1 << obj), self.occupied | (1 << goal))

    def filled(self) -> list[bool]:
        """Per goal: an object of the goal's type sits in it (valid moves only fill with the type)."""
        filled = self.occupied & ~self.layout.misfilled_goals
        return [bool(filled >> g & 1) for g in range(len(self.layout.goal_types))]

    def placed(self) -> list[bool]:
        """Per object: it sits in a goal of its own type."""
        placed = ~self.remaining & ~self.layout.misplaced_objects
        return [bool(placed >> i & 1) for i in range(len(self.layout.object_types))]

    @property
    def done(self) -> bool:
        """Every goal holds an object of its type (valid moves only ever fill a goal with its type);
        objects no goal asks for may be left over."""
        all_goals = (1 << len(self.layout.goal_types)) - 1
        return self.occupied == all_goals and not self.layout.misplaced_objects

    @property
    def deadlocked(self) -> bool:
        return not self.done and not self.moves()

    def reachability(self) -> tuple[list[bool], list[bool]]:
        """The paper's reachability flags, per object and per goal."""
        pick, goals = self.pickable(), self.open_goals()
        ot, gt = self.layout.object_types, self.layout.goal_types
        goal_types = {gt[g] for g in goals}
        object_types = {ot[o] for o in pick}
        obj_reach = [False] * len(ot)
        goal_reach = [False] * len(gt)
        for o in pick:
            obj_reach[o] = ot[o] in goal_types
        for g in goals:
            goal_reach[g] = gt[g] in object_types
        return obj_reach, goal_reach


class SearchBudgetExceeded(RuntimeError):
    """The search visited more states than it was allowed to."""


@dataclass(frozen=True)
class Outlook:
    """What it takes to finish a task from one state.

    ``completable``: valid placements and set-asides can fill every goal (not so when an object
    sits in a goal of another type). ``set_asides``: the fewest set-asides of any plan when
    ``exact``; when the search ran out of its budget, the set-asides of a plan found greedily, with
    ``lower_bound`` proved (no plan needs fewer). ``visited``: states the search looked at.
    """

    completable: bool
    set_asides: int
    lower_bound: int
    exact: bool
    visited: int

    @property
    def direct(self) -> bool:
        """Placements alone finish the task."""
        return self.completable and self.set_asides == 0


_NEVER = 1 << 30


@dataclass
class Feasibility:
    """Memoised depth-first search: can a state be completed, with at most k set-asides?

    A *placement* puts a pickable object into an open goal of its type (``TaskState.moves``); a
    *set-aside* takes a pickable object off its stack onto a free spot of the table, where it blocks
    nothing and stays pickable. Abstract states are four bitmasks over one layout: objects still to
    be moved, goals occupied, objects set aside, and *fresh* objects (those the last placement made
    pickable, plus those set-asides since made pickable).

    Two facts keep the search small. A set-aside done later could as well have been done in the step
    its object became pickable (nothing ever lands on an object stack, and a set-aside only frees
    sooner what is under it), so a plan sets an object aside only while it is fresh. And setting
    aside an object that rests on nothing still to be moved frees nothing, so it is never tried.

    One instance serves one layout (one task); its memo is shared by every question asked of it, so
    a guard asking about each candidate move pays for each state once. Placements are applied
    incrementally: a move can only free the objects under the one it takes and open the goals above
    the one it fills, so each step looks at those and no others. ``budget`` bounds the states
    visited over the instance's life (``SearchBudgetExceeded``).
    """

    layout: Layout
    budget: int | None = None
    visited: int = 0
    _direct: dict[tuple[int, int, int], bool] = field(default_factory=dict)
    _bounded: dict[tuple[int, int, int, int], tuple[int, int]] = field(default_factory=dict)
    """(fewest set-asides proved enough, most proved too few) per state with its fresh objects."""

    def __post_init__(self) -> None:
        layout = self.layout
        by_type: dict[int, list[int]] = {}
        for o, t in enumerate(layout.object_types):
            by_type.setdefault(t, [0, 0])[0] |= 1 << o
        for g, t in enumerate(layout.goal_types):
            by_type.setdefault(t, [0, 0])[1] |= 1 << g
        self._by_type = [(objects, goals) for objects, goals in by_type.values()]
        self._all_goals = (1 << len(layout.goal_types)) - 1
        self._resting = sum(1 << o for o, under in enumerate(layout.object_supports) if under)

    # Questions ----------------------------------------------------------------------------------

    def completable(self, state: TaskState) -> bool:
        """Placements alone can finish the task."""
        return self.finishable(state, 0)

    def good_moves(self, state: TaskState) -> list[tuple[int, int]]:
        """The valid placements after which placements alone can still finish the task."""
        return self.good_placements(state, 0)

    def finishable(self, state: TaskState, set_asides: int, aside: int = 0) -> bool:
        """Placements and at most ``set_asides`` set-asides can finish the task; ``aside`` is a
        bitmask of objects already set aside (as a hypothesis on this layout)."""
        remaining, occupied = state.remaining, state.occupied
        pickable = self._pickable(remaining, aside)
        return self._search(remaining, occupied, aside, pickable, self._open(state), pickable, set_asides)

    def good_placements(self, state: TaskState, set_asides: int) -> list[tuple[int, int]]:
        """The valid placements after which at most ``set_asides`` set-asides still finish the task."""
        return [(o, g) for o, g in state.moves() if self.finishable(state.apply(o, g), set_asides)]

    def good_set_asides(self, state: TaskState, set_asides: int) -> list[int]:
        """The objects whose set-aside leaves a task that ``set_asides - 1`` more can finish."""
        if set_asides < 1:
            return []
        return [
            o
            for o in self.set_aside_candidates(state)
            if self.finishable(state, set_asides - 1, aside=1 << o)
        ]

    def set_aside_candidates(self, state: TaskState) -> list[int]:
        """Pickable objects resting on an object still to be moved (setting aside others frees nothing)."""
        supports = self.layout.object_supports
        return [o for o in state.pickable() if supports[o] & state.remaining]

    def outlook(self, state: TaskState) -> Outlook:
        """The fewest set-asides that finish the task, by iterative deepening on their number."""
        if not self._enough_objects(state):
            return Outlook(False, 0, 0, True, self.visited)
        most = bin(self._resting & state.remaining).count("1")  # every one of them set aside: all free
        for k in range(most + 1):
            try:
                if self.finishable(state, k):
                    return Outlook(True, k, k, True, self.visited)
            except SearchBudgetExceeded:
                return Outlook(True, max(k, self.greedy_set_asides(state)), k, False, self.visited)
        raise AssertionError("with every resting object set aside, every object is free")

    def greedy_set_asides(self, state: TaskState) -> int:
        """The set-asides of a plan found without search: place while any placement is valid, else set
        aside the candidate that frees an object some open goal takes (or else the first)."""
        layout = self.layout
        ot, gt = layout.object_types, layout.goal_types
        remaining, occupied, aside = state.remaining, state.occupied, 0
        count = 0
        while occupied != self._all_goals:
            pickable = self._pickable(remaining, aside)
            open_goals = self._open_masks(occupied)
            placement = next(
                ((o, g) for o in bits(pickable) for g in bits(open_goals) if ot[o] == gt[g]), None
            )
            if placement is not None:
                remaining &= ~(1 << placement[0])
                aside &= ~(1 << placement[0])
                occupied |= 1 << placement[1]
                continue
            candidates = [o for o in bits(pickable & ~aside) if layout.object_supports[o] & remaining]
            wanted = {gt[g] for g in bits(open_goals)}
            useful = [
                o
                for o in candidates
                if any(ot[b] in wanted for b in bits(layout.object_supports[o] & remaining))
            ]
            aside |= 1 << (useful or candidates)[0]
            count += 1
        return count

    # The search ---------------------------------------------------------------------------------

    def _enough_objects(self, state: TaskState) -> bool:
        """No object sits in a goal of another type, and every type has objects left for its goals."""
        if self.layout.misplaced_objects:
            return False
        return all(
            bin(state.remaining & objects).count("1") >= bin(goals & ~state.occupied).count("1")
            for objects, goals in self._by_type
        )

    def _pickable(self, remaining: int, aside: int) -> int:
        blocking = remaining & ~aside
        blockers = self.layout.object_blockers
        return sum(1 << o for o in bits(remaining) if aside >> o & 1 or not blockers[o] & blocking)

    def _open_masks(self, occupied: int) -> int:
        return sum(
            1 << g
            for g, supports in enumerate(self.layout.goal_supports)
            if not occupied >> g & 1 and not supports & ~occupied
        )

    def _open(self, state: TaskState) -> int:
        return sum(1 << g for g in state.open_goals())

    def _search(
        self, remaining: int, occupied: int, aside: int, pickable: int, open_goals: int, fresh: int, k: int
    ) -> bool:
        direct_key = (remaining, occupied, aside)
        known = self._direct.get(direct_key)
        if known is not None and (known or not k):
            return known
        if k:
            key = (remaining, occupied, aside, fresh)
            enough, too_few = self._bounded.get(key, (_NEVER, -1))
            if enough <= k:
                return True
            if too_few >= k:
                return False
        self.visited += 1
        if self.budget is not None and self.visited > self.budget:
            raise SearchBudgetExceeded(f"the plan search exceeded {self.budget} states")
        if occupied == self._all_goals:
            result = not self.layout.misplaced_objects
            self._direct[direct_key] = result
            return result
        found = self._place(remaining, occupied, aside, pickable, open_goals, k) or (
            k > 0 and self._set_aside(remaining, occupied, aside, pickable, open_goals, fresh, k)
        )
        if not k:
            self._direct[direct_key] = found
        else:
            enough, too_few = self._bounded.get(key, (_NEVER, -1))
            self._bounded[key] = (min(enough, k), too_few) if found else (enough, max(too_few, k))
        return found

    def _place(
        self, remaining: int, occupied: int, aside: int, pickable: int, open_goals: int, k: int
    ) -> bool:
        # Bits are walked lowest first (``m & -m``) rather than as index lists: this loop is the
        # guard's cost per decision.
        layout = self.layout
        goal_supports, carries = layout.goal_supports, layout.goal_carries
        for objects_of_type, goals_of_type in self._by_type:
            candidates, targets = pickable & objects_of_type, open_goals & goals_of_type
            if not candidates or not targets:
                continue
            while candidates:
                taken = candidates & -candidates
                candidates ^= taken
                o = taken.bit_length() - 1
                left = remaining ^ taken
                # A set-aside object is off its stack: taking it frees nothing now.
                freed = 0 if aside & taken else self._freed_under(o, left, left & ~aside)
                now_pickable, still_aside = (pickable ^ taken) | freed, aside & ~taken
                goals = targets
                while goals:
                    put = goals & -goals
                    goals ^= put
                    g = put.bit_length() - 1
                    filled, opened = occupied | put, open_goals ^ put
                    over = carries[g]
                    while over:
                        above = over & -over
                        over ^= above
                        if not filled & above and not goal_supports[above.bit_length() - 1] & ~filled:
                            opened |= above
                    if self._search(left, filled, still_aside, now_pickable, opened, freed, k):
                        return True
        return False

    def _freed_under(self, o: int, remaining: int, blocking: int) -> int:
        """The objects under ``o`` still to be moved that nothing in ``blocking`` rests on any more."""
        blockers = self.layout.object_blockers
        freed, under = 0, self.layout.object_supports[o]
        while under:
            below = under & -under
            under ^= below
            if remaining & below and not blockers[below.bit_length() - 1] & blocking:
                freed |= below
        return freed

    def _set_aside(
        self, remaining: int, occupied: int, aside: int, pickable: int, open_goals: int, fresh: int, k: int
    ) -> bool:
        supports = self.layout.object_supports
        candidates = fresh & pickable & ~aside & self._resting
        while candidates:
            taken = candidates & -candidates
            candidates ^= taken
            o = taken.bit_length() - 1
            if not supports[o] & remaining:
                continue
            now_aside = aside | taken
            freed = self._freed_under(o, remaining, remaining & ~now_aside)
            if self._search(
                remaining, occupied, now_aside, pickable | freed, open_goals, (fresh ^ taken) | freed, k - 1
            ):
                return True
        return False


def bits(mask: int) -> list[int]:
    """The indices of the set bits of ``mask``, lowest first."""
    out = []
    while mask:
        low = mask & -mask
        out.append(low.bit_length() - 1)
        mask ^= low
    return out
