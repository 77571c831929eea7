"""The task rules over a scene: its layout (what rests on what, what sits where) and task states.

This module is the one place for the stacking rule. Everything structural is *derived* from the
scene's geometry (``Scene.rests_on``, and ``INSIDE_TOL`` of ``policy.geometry``):

- an object sits in a goal when their centres coincide; the goal is then occupied, and *filled*
  when the object has the goal's type (the object is then *placed*);
- an object is pickable when it sits in no goal and no pickable object rests on it (the highest
  free object of its stack);
- a goal is open when it is unoccupied and every goal under it is occupied (the lowest free goal);
- a move puts a pickable object into an open goal of the same type;
- reachability (paper IV-C): a pickable object whose type is the type of some open goal, an open
  goal whose type is the type of some pickable object.

The abstract state is two bitmasks, ``remaining`` (objects not yet in a goal) and ``occupied``
(goals holding an object), over the fixed precedence (``Layout``) of one scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pickgraph.policy.geometry import INSIDE_TOL
from pickgraph.policy.scene import Scene

_BIT_VALUES = np.left_shift(np.int64(1), np.arange(62, dtype=np.int64))
"""2**j for the bits of one int64 row mask."""


def row_bits(flags: np.ndarray) -> tuple[int, ...]:
    """The bitmask of each row of a boolean matrix: bit j of row i is ``flags[i, j]``."""
    width = flags.shape[1]
    if width <= 62:  # one int64 per row: a sum of distinct powers of two, exact, and faster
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
        object_rows = row_bits(np.concatenate([obj_on_obj.T, obj_on_obj]))
        goal_rows = row_bits(np.concatenate([goal_on_goal, goal_on_goal.T]))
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


def bits(mask: int) -> list[int]:
    """The indices of the set bits of ``mask``, lowest first."""
    out = []
    while mask:
        low = mask & -mask
        out.append(low.bit_length() - 1)
        mask ^= low
    return out
