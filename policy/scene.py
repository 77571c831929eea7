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
from dataclasses import dataclass, field, replace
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


@dataclass(frozen=True)
class Scene:
    """Objects and goals of one instant; node order everywhere is objects, then goals."""

    objects: tuple[Entity, ...]
    goals: tuple[Entity, ...]

    @staticmethod
    def of(entities: list[Entity] | tuple[Entity, ...]) -> Scene:
        return Scene(
            tuple(e for e in entities if e.kind == "object"), tuple(e for e in entities if e.kind == "goal")
        )

    @property
    def entities(self) -> tuple[Entity, ...]:
        return self.objects + self.goals

    @cached_property
    def positions(self) -> np.ndarray:
        """Positions of all nodes, objects then goals, as float [n, 3]."""
        return np.array([e.position for e in self.entities], dtype=float).reshape(-1, 3)

    @cached_property
    def orientations(self) -> np.ndarray:
        return np.array([e.orientation for e in self.entities], dtype=float).reshape(-1, 4)

    def validate(self, n_types: int | None = None) -> None:
        """Raise ``SceneError`` for a scene no policy can plan on."""
        entities = self.entities
        ids = [e.id for e in entities]
        if len(set(ids)) != len(ids):
            dup = next(i for i, count in Counter(ids).items() if count > 1)
            raise SceneError("duplicate_id", f"two entities have the id {dup!r}", dup)
        bad = ~np.isfinite(np.hstack([self.positions, self.orientations])).all(axis=1)
        if bad.any():
            e = entities[int(np.argmax(bad))]
            raise SceneError("non_finite", f"{e.kind} {e.id!r} has a non-finite pose", e.id)
        zero = np.linalg.norm(self.orientations, axis=1) < 1e-6
        if zero.any():
            e = entities[int(np.argmax(zero))]
            raise SceneError("bad_orientation", f"{e.kind} {e.id!r} has a zero quaternion", e.id)
        for e in entities:
            if e.type < 0 or (n_types is not None and e.type >= n_types):
                limit = f"0..{n_types - 1}" if n_types is not None else "0 or more"
                raise SceneError(
                    "type_out_of_range", f"{e.kind} {e.id!r} has type {e.type}; the model knows {limit}", e.id
                )
        objects, goals = Counter(o.type for o in self.objects), Counter(g.type for g in self.goals)
        if objects != goals:
            t = min(t for t in objects.keys() | goals.keys() if objects[t] != goals[t])
            example = next(e for e in entities if e.type == t)
            raise SceneError(
                "count_mismatch",
                f"type {t} has {objects[t]} objects but {goals[t]} goals; they must be equal",
                example.id,
            )
        n_o = len(self.objects)
        for group, p in ((self.objects, self.positions[:n_o]), (self.goals, self.positions[n_o:])):
            if len(group) < 2:
                continue
            dist = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(group)) * 1e9
            i, j = np.unravel_index(np.argmin(dist), dist.shape)
            if dist[i, j] < COINCIDE_TOL_M:
                raise SceneError(
                    "overlap",
                    f"{group[i].kind}s {group[i].id!r} and {group[j].id!r} occupy one place",
                    group[j].id,
                )

    def move(self, object_index: int, goal_index: int) -> Scene:
        """The scene after an object has been put into a goal (it takes the goal's pose)."""
        goal = self.goals[goal_index]
        moved = replace(self.objects[object_index], position=goal.position, orientation=goal.orientation)
        objects = (*self.objects[:object_index], moved, *self.objects[object_index + 1 :])
        return Scene(objects, self.goals)


def _rests_on(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """``out[i, j]``: cube ``i`` of ``upper`` rests on cube ``j`` of ``lower`` (positions [n, 3])."""
    dz = upper[:, None, 2] - lower[None, :, 2]
    dxy = np.linalg.norm(upper[:, None, :2] - lower[None, :, :2], axis=-1)
    return (np.abs(dz - CUBE_EDGE_M) < REST_Z_TOL_M) & (dxy < REST_XY_TOL_M)


def _bits(flags: np.ndarray) -> int:
    """The bitmask with bit i set where ``flags[i]``."""
    return int.from_bytes(np.packbits(np.asarray(flags, dtype=bool), bitorder="little").tobytes(), "little")


def _row_bits(flags: np.ndarray) -> tuple[int, ...]:
    """The bitmask of each row of a boolean matrix."""
    packed = np.packbits(flags, axis=1, bitorder="little")
    return tuple(int.from_bytes(row.tobytes(), "little") for row in packed)


@dataclass(frozen=True)
class Layout:
    """The precedence structure of one scene, fixed while the task runs."""

    object_types: tuple[int, ...]
    goal_types: tuple[int, ...]
    object_blockers: tuple[int, ...]
    """Bitmask of the objects resting directly on each object."""
    goal_supports: tuple[int, ...]
    """Bitmask of the goals directly under each goal."""
    object_goal: tuple[int, ...]
    """The goal each object sits in, or -1."""
    misplaced_objects: int
    """Bitmask of the objects sitting in a goal of another type (the task can no longer complete)."""
    misfilled_goals: int
    """Bitmask of the goals holding an object of another type."""

    @staticmethod
    def of(scene: Scene) -> Layout:
        o, g = scene.positions[: len(scene.objects)], scene.positions[len(scene.objects) :]
        obj_on_obj = _rests_on(o, o)
        goal_on_goal = _rests_on(g, g)
        if len(o) and len(g):
            dist = np.linalg.norm(o[:, None] - g[None], axis=-1)
            nearest = dist.argmin(axis=1)
            inside = dist[np.arange(len(o)), nearest] < INSIDE_TOL_M
            object_goal = tuple(int(n) if ok else -1 for n, ok in zip(nearest, inside, strict=True))
        else:
            object_goal = (-1,) * len(o)
        wrong = [
            (i, g)
            for i, g in enumerate(object_goal)
            if g >= 0 and scene.objects[i].type != scene.goals[g].type
        ]
        return Layout(
            object_types=tuple(e.type for e in scene.objects),
            goal_types=tuple(e.type for e in scene.goals),
            object_blockers=_row_bits(obj_on_obj.T),
            goal_supports=_row_bits(goal_on_goal),
            object_goal=object_goal,
            misplaced_objects=sum(1 << i for i, g in wrong),
            misfilled_goals=sum(1 << g for _, g in wrong),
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
        remaining = _bits(np.array([g < 0 for g in layout.object_goal], dtype=bool))
        held = [g for g in layout.object_goal if g >= 0]
        occupied = _bits(np.isin(np.arange(len(layout.goal_types)), held))
        return TaskState(layout, remaining, occupied)

    def pickable(self) -> list[int]:
        """Highest free objects: still to be moved, with nothing still to be moved resting on them."""
        rem = self.remaining
        return [
            i for i, blockers in enumerate(self.layout.object_blockers) if rem >> i & 1 and not blockers & rem
        ]

    def open_goals(self) -> list[int]:
        """Lowest free goals: unoccupied, with every goal under them occupied."""
        occ = self.occupied
        return [
            g
            for g, supports in enumerate(self.layout.goal_supports)
            if not occ >> g & 1 and not supports & ~occ
        ]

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
    so an expert or a guard asking at each step pays for each state once.
    """

    layout: Layout
    budget: int | None = None
    visited: int = 0
    _memo: dict[tuple[int, int], bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        layout = self.layout
        self._objects = [
            (o, t, b)
            for o, (t, b) in enumerate(zip(layout.object_types, layout.object_blockers, strict=True))
        ]
        self._goals = [
            (g, t, s) for g, (t, s) in enumerate(zip(layout.goal_types, layout.goal_supports, strict=True))
        ]

    def completable(self, state: TaskState) -> bool:
        return self._search(state.remaining, state.occupied)

    def _search(self, remaining: int, occupied: int) -> bool:
        key = (remaining, occupied)
        known = self._memo.get(key)
        if known is not None:
            return known
        self.visited += 1
        if self.budget is not None and self.visited > self.budget:
            raise SearchBudgetExceeded(f"feasibility search exceeded {self.budget} states")
        layout = self.layout
        if not remaining:
            result = occupied == (1 << len(layout.goal_types)) - 1 and not layout.misplaced_objects
        else:
            # The same rule as TaskState.moves, over bits, with the open goals grouped by type.
            open_by_type: dict[int, list[int]] = {}
            for g, (t, supports) in enumerate(zip(layout.goal_types, layout.goal_supports, strict=True)):
                if not occupied >> g & 1 and not supports & ~occupied:
                    open_by_type.setdefault(t, []).append(g)
            result = any(
                self._search(remaining & ~(1 << o), occupied | (1 << g))
                for o, (t, blockers) in enumerate(
                    zip(layout.object_types, layout.object_blockers, strict=True)
                )
                if remaining >> o & 1 and not blockers & remaining
                for g in open_by_type.get(t, ())
            )
        self._memo[key] = result
        return result

    def good_moves(self, state: TaskState) -> list[tuple[int, int]]:
        """The valid moves after which the task can still be completed."""
        return [(o, g) for o, g in state.moves() if self.completable(state.apply(o, g))]
