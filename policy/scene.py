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

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from pickgraph.proto.world import CUBE_EDGE_M

Kind = Literal["object", "goal"]

REST_Z_TOL_M = 0.25 * CUBE_EDGE_M
"""How far from exactly one edge the vertical gap of two resting cubes may be."""
REST_XY_TOL_M = 0.75 * CUBE_EDGE_M
"""Largest horizontal centre distance at which one cube still rests on another (a pyramid's
half-edge offset is inside it; two cubes side by side, one edge apart, are outside)."""
INSIDE_TOL_M = 0.5 * CUBE_EDGE_M
"""Largest centre distance at which an object sits in a goal."""
COINCIDE_TOL_M = 0.5 * CUBE_EDGE_M
"""Two objects (or two goals) closer than this would occupy one place: the scene is refused."""


class SceneError(ValueError):
    """A scene that cannot be planned on; ``entity`` names the offending object or goal."""

    def __init__(self, code: str, message: str, entity: str | None = None):
        super().__init__(f"{message} ({code})")
        self.code = code
        self.message = message
        self.entity = entity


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

    def __init__(self, objects: Sequence[Entity], goals: Sequence[Entity]):
        entities = (*objects, *goals)
        self._init(
            tuple(e.id for e in entities),
            len(objects),
            np.array([e.type for e in entities], dtype=np.int64),
            np.array([e.position for e in entities], dtype=float).reshape(-1, 3),
            np.array([e.orientation for e in entities], dtype=float).reshape(-1, 4),
        )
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
    ) -> Scene:
        """Nodes ``[0, n_objects)`` are the objects, the rest the goals."""
        scene = cls.__new__(cls)
        scene._init(
            tuple(ids),
            n_objects,
            np.asarray(types, dtype=np.int64).reshape(-1),
            np.asarray(positions, dtype=float).reshape(-1, 3),
            np.asarray(orientations, dtype=float).reshape(-1, 4),
        )
        return scene

    def _init(
        self,
        ids: tuple[str, ...],
        n_objects: int,
        types: np.ndarray,
        positions: np.ndarray,
        orientations: np.ndarray,
    ) -> None:
        rows = {len(ids), len(types), len(positions), len(orientations)}
        if len(rows) != 1 or not 0 <= n_objects <= len(ids):
            raise ValueError("a scene needs one id, type, position and orientation per node")
        self.ids = ids
        self.n_objects = n_objects
        self.types = types
        self.positions = positions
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
            self.ids == other.ids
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
        """Centre distance, horizontal distance and height difference (row minus column) of every pair."""
        delta = self.positions[:, None, :] - self.positions[None, :, :]
        dxy = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        return np.sqrt(dxy**2 + delta[..., 2] ** 2), dxy, delta[..., 2]

    def rests_on(self) -> tuple[np.ndarray, np.ndarray]:
        """``[i, j]``: object i rests on object j; goal i rests on goal j."""
        _, dxy, dz = self._pairwise
        on = (np.abs(dz - CUBE_EDGE_M) < REST_Z_TOL_M) & (dxy < REST_XY_TOL_M)
        n_o = self.n_objects
        return on[:n_o, :n_o], on[n_o:, n_o:]

    def object_goal_distance(self) -> np.ndarray:
        return self._pairwise[0][: self.n_objects, self.n_objects :]

    def validate(self, n_types: int | None = None) -> None:
        """Raise ``SceneError`` for a scene no policy can plan on."""
        ids, types, n_o = self.ids, self.types, self.n_objects
        if len(set(ids)) != len(ids):
            dup = next(i for i, count in Counter(ids).items() if count > 1)
            raise SceneError("duplicate_id", f"two entities have the id {dup!r}", dup)
        bad = ~(np.isfinite(self.positions).all(axis=1) & np.isfinite(self.orientations).all(axis=1))
        if bad.any():
            e = self.entity(int(np.argmax(bad)))
            raise SceneError("non_finite", f"{e.kind} {e.id!r} has a non-finite pose", e.id)
        zero = (self.orientations**2).sum(axis=1) < 1e-12
        if zero.any():
            e = self.entity(int(np.argmax(zero)))
            raise SceneError("bad_orientation", f"{e.kind} {e.id!r} has a zero quaternion", e.id)
        out_of_range = (types < 0) | (types >= n_types if n_types is not None else False)
        if out_of_range.any():
            e = self.entity(int(np.argmax(out_of_range)))
            limit = f"0..{n_types - 1}" if n_types is not None else "0 or more"
            raise SceneError(
                "type_out_of_range", f"{e.kind} {e.id!r} has type {e.type}; the model knows {limit}", e.id
            )
        size = int(types.max()) + 1 if len(types) else 0
        objects, goals = np.bincount(types[:n_o], minlength=size), np.bincount(types[n_o:], minlength=size)
        if (objects != goals).any():
            t = int(np.argmax(objects != goals))
            example = self.entity(int(np.argmax(types == t)))
            raise SceneError(
                "count_mismatch",
                f"type {t} has {objects[t]} objects but {goals[t]} goals; they must be equal",
                example.id,
            )
        dist = self._pairwise[0]
        for block in (slice(0, n_o), slice(n_o, len(ids))):
            within = dist[block, block]
            if np.count_nonzero(within < COINCIDE_TOL_M) > len(within):  # more than the diagonal
                within = within + np.eye(len(within)) * 1e9
                i, j = (int(k) + block.start for k in np.unravel_index(np.argmin(within), within.shape))
                first, second = self.entity(i), self.entity(j)
                raise SceneError(
                    "overlap", f"{first.kind}s {first.id!r} and {second.id!r} occupy one place", second.id
                )

    def move(self, object_index: int, goal_index: int) -> Scene:
        """The scene after an object has been put into a goal (it takes the goal's pose)."""
        node = self.n_objects + goal_index
        positions, orientations = self.positions.copy(), self.orientations.copy()
        positions[object_index], orientations[object_index] = positions[node], orientations[node]
        return Scene.from_arrays(self.ids, self.n_objects, self.types, positions, orientations)


def _row_bits(flags: np.ndarray) -> tuple[int, ...]:
    """The bitmask of each row of a boolean matrix: bit j of row i is ``flags[i, j]``."""
    width = flags.shape[1]
    if width <= 62:  # one int64 per row
        return tuple(np.left_shift(flags.astype(np.int64), np.arange(width)).sum(axis=1).tolist())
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
            inside = dist[np.arange(n_o), nearest] < INSIDE_TOL_M
            object_goal[inside] = nearest[inside]
        object_types, goal_types = scene.types[:n_o], scene.types[n_o:]
        misplaced = misfilled = 0
        for obj in np.flatnonzero(object_goal >= 0).tolist():
            if object_types[obj] != goal_types[object_goal[obj]]:
                misplaced |= 1 << obj
                misfilled |= 1 << int(object_goal[obj])
        # Each relation and its transpose in one call: [on; on^T] -> rows of both directions.
        object_rows = _row_bits(np.concatenate([obj_on_obj.T, obj_on_obj]))
        goal_rows = _row_bits(np.concatenate([goal_on_goal, goal_on_goal.T]))
        return Layout(
            object_types=tuple(object_types.tolist()),
            goal_types=tuple(goal_types.tolist()),
            object_blockers=object_rows[:n_o],
            object_supports=object_rows[n_o:],
            goal_supports=goal_rows[:n_g],
            goal_carries=goal_rows[n_g:],
            object_goal=tuple(object_goal.tolist()),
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
        """Every goal holds an object of its type (valid moves only ever fill a goal with its type)."""
        all_goals = (1 << len(self.layout.goal_types)) - 1
        return self.occupied == all_goals and self.remaining == 0 and not self.layout.misplaced_objects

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
    """The feasibility search visited more states than it was allowed to."""


@dataclass
class Feasibility:
    """Memoised depth-first search: can a state still be completed with valid moves?

    One instance serves one layout (one task); its memo is shared by every state of that task,
    so an expert or a guard asking at each step pays for each state once. The search applies the
    rule of ``TaskState.moves`` incrementally: a move can only free the objects under the one it
    takes and open the goals above the one it fills, so each step looks at those and no others.
    """

    layout: Layout
    budget: int | None = None
    visited: int = 0
    _memo: dict[tuple[int, int], bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        layout = self.layout
        by_type: dict[int, list[int]] = {}
        for o, t in enumerate(layout.object_types):
            by_type.setdefault(t, [0, 0])[0] |= 1 << o
        for g, t in enumerate(layout.goal_types):
            by_type.setdefault(t, [0, 0])[1] |= 1 << g
        self._by_type = [(objects, goals) for objects, goals in by_type.values()]
        self._all_goals = (1 << len(layout.goal_types)) - 1

    def completable(self, state: TaskState) -> bool:
        remaining, occupied = state.remaining, state.occupied
        pickable = sum(1 << o for o in state.pickable())
        open_goals = sum(1 << g for g in state.open_goals())
        return self._search(remaining, occupied, pickable, open_goals)

    def _search(self, remaining: int, occupied: int, pickable: int, open_goals: int) -> bool:
        key = (remaining, occupied)
        known = self._memo.get(key)
        if known is not None:
            return known
        self.visited += 1
        if self.budget is not None and self.visited > self.budget:
            raise SearchBudgetExceeded(f"feasibility search exceeded {self.budget} states")
        if not remaining:
            result = occupied == self._all_goals and not self.layout.misplaced_objects
            self._memo[key] = result
            return result
        # Bits are walked lowest first (``m & -m``) rather than as index lists: this loop is the
        # guard's cost per decision.
        layout = self.layout
        blockers, supports = layout.object_blockers, layout.object_supports
        goal_supports, carries = layout.goal_supports, layout.goal_carries
        for objects_of_type, goals_of_type in self._by_type:
            candidates, targets = pickable & objects_of_type, open_goals & goals_of_type
            if not candidates or not targets:
                continue
            while candidates:
                taken = candidates & -candidates
                candidates ^= taken
                o = taken.bit_length() - 1
                left, freed = remaining ^ taken, pickable ^ taken
                under = supports[o]
                while under:
                    below = under & -under
                    under ^= below
                    if left & below and not blockers[below.bit_length() - 1] & left:
                        freed |= below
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
                    if self._search(left, filled, freed, opened):
                        self._memo[key] = True
                        return True
        self._memo[key] = False
        return False

    def good_moves(self, state: TaskState) -> list[tuple[int, int]]:
        """The valid moves after which the task can still be completed."""
        return [(o, g) for o, g in state.moves() if self.completable(state.apply(o, g))]
