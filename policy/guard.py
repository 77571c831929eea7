"""The planner's guard: it rules on the network's pair so that every decision is safe to execute.

The guard first finds the task's *outlook* (``Feasibility.outlook``): the fewest set-asides (a cube
taken off its stack onto a free spot of the table) with which valid placements can fill every goal;
zero when direct moves can. When the network's pair breaks the rule, or needs more set-asides than
the fewest, it is replaced by the best-scoring placement that does not; when no placement keeps to
the fewest, the ruling is to set aside the best-scoring object whose set-aside does. Moves the cell
cannot carry out (``Avoid``) are never chosen. Every replacement says why. The search is bounded
(``GUARD_SEARCH_BUDGET`` states per decision); beyond it the guard keeps to valid moves, sets aside
only when no placement is valid, and the outlook states the proved lower bound beside the
set-asides of a plan found greedily.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from pickgraph.policy.geometry import REST_Z_TOL
from pickgraph.policy.rules import TaskState, bits
from pickgraph.policy.scene import Scene
from pickgraph.policy.search import Feasibility, Outlook, SearchBudgetExceeded

GUARD_SEARCH_BUDGET = 50_000
"""States the guard's search may visit per decision; beyond it the guard settles for validity and
a greedy plan. Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)"."""


@dataclass(frozen=True)
class Avoid:
    """What a cell cannot carry out (its motions were refused): ``moves`` maps (object id, goal id,
    or None for the object's set-aside) to why; ``spots`` are table spots where a set-aside was
    refused (a set-aside then goes elsewhere)."""

    moves: Mapping[tuple[str, str | None], str] = field(default_factory=dict)
    spots: Sequence[tuple[float, float, float]] = ()
    blockers: Sequence[str] = ()
    """Cubes the refusals named as in the way: set aside when no other move is left (a cube under
    others: the one on top of it first)."""
    unpickable: Mapping[str, str] = field(default_factory=dict)
    """Objects the cell cannot pick at all (object id -> why): every move of them is avoided."""
    clear_for: Sequence[str] = ()
    """Objects the cell cleared the way for: when every other move is avoided, one is set aside."""
    low_first: bool = False
    """The cell would rather fill low goals first: of the placements that keep to the fewest
    set-asides, the guard takes one into the lowest goal (the network's pair if it is one)."""


@dataclass(frozen=True)
class Ruling:
    """The guard's answer on the network's pair (object ``obj``, goal index).

    ``keep``: the pair stands (``obj`` is the network's). ``place``: ``obj`` goes into the
    best-scoring of ``goals`` (the network's object or another). ``set_aside``: ``obj`` goes onto a
    free spot of the table. ``stuck``: no move is left that the cell can carry out (``obj`` is -1).
    ``reason`` says why the pair was replaced (None for ``keep``).
    """

    action: Literal["keep", "place", "set_aside", "stuck"]
    obj: int
    goals: tuple[int, ...] = ()
    reason: str | None = None


def avoided_moves(scene: Scene, cell: Avoid) -> dict[tuple[int, int], str]:
    """The moves ``cell`` cannot carry out as (object index, goal index or -1 for its set-aside) ->
    why; ids the scene does not have are ignored."""
    objects = {scene.ids[i]: i for i in range(scene.n_objects)}
    goals = {scene.ids[i]: i - scene.n_objects for i in range(scene.n_objects, len(scene))}
    out = {}
    for (obj, goal), why in cell.moves.items():
        if obj in objects and (goal is None or goal in goals):
            out[objects[obj], -1 if goal is None else goals[goal]] = why
    for obj, why in cell.unpickable.items():
        if obj in objects:
            out.update({(objects[obj], g): f"no move of it: {why}" for g in range(-1, scene.n_goals)})
    return out


def why_not(state: TaskState, obj: int, goal: int) -> str | None:
    """Why (obj, goal) breaks the rule, or None when it is a valid move."""
    layout = state.layout
    if obj not in state.pickable():
        return f"object index {obj} is not a highest free object"
    if goal not in state.open_goals():
        return f"goal index {goal} is not a lowest free goal"
    if layout.object_types[obj] != layout.goal_types[goal]:
        return f"type mismatch: object type {layout.object_types[obj]}, goal type {layout.goal_types[goal]}"
    return None


@dataclass
class Guard:
    """The guard of one decision on one scene: its search (one memo and one budget for every
    question it asks), the task's outlook, and what the cell cannot carry out."""

    scene: Scene
    state: TaskState
    cell: Avoid = field(default_factory=Avoid)
    """What the request says of the cell: refused moves and spots, blockers, ``clear_for``, the
    build order."""

    def __post_init__(self) -> None:
        self.avoided = avoided_moves(self.scene, self.cell)
        """The moves the cell cannot carry out, by node index (see ``avoided_moves``)."""

    @cached_property
    def search(self) -> Feasibility:
        return Feasibility(self.state.layout, budget=GUARD_SEARCH_BUDGET)

    @cached_property
    def outlook(self) -> Outlook:
        """The fewest set-asides that finish the task from this state."""
        return self.search.outlook(self.state)

    def rule_on_pair(self, object_scores: np.ndarray, obj: int, goal: int) -> Ruling:
        """Rule on the network's pair (``obj``, ``goal``) given its per-object probabilities.

        Candidates are tried best-scoring object first and the first that keeps to the fewest
        set-asides is taken: that is the best-scoring good object, found without ruling on the
        rest (most of the guard's time is spent proving moves bad)."""
        state, search, outlook, avoided = self.state, self.search, self.outlook, self.avoided
        why = why_not(state, obj, goal)
        if why is None and (obj, goal) in avoided:
            move = f"{self.scene.ids[obj]} -> {self.scene.goal(goal).id}"
            why = f"the cell cannot carry out {move}: {avoided[obj, goal]}"
        if self.cell.low_first and outlook.exact:
            try:
                lowest = self._lowest_good_placement(object_scores)
            except SearchBudgetExceeded:
                lowest = None
            if lowest is not None:
                lowest_obj, goals, z = lowest
                if why is None and self.scene.goal_z(goal) <= z + REST_Z_TOL * self.scene.edge:
                    return Ruling("keep", obj)  # the network's pair is as low as any good one
                reason = why or "the cell builds low first: a lower goal is filled first"
                return Ruling("place", lowest_obj, tuple(goals), reason)
        if why is None:  # the common case: the pair keeps to the fewest (or the search ran out)
            try:
                if not outlook.exact or search.finishable(state.apply(obj, goal), outlook.set_asides):
                    return Ruling("keep", obj)
            except SearchBudgetExceeded:
                return Ruling("keep", obj)
        goals_of: dict[int, list[int]] = {}
        for o, g in state.moves():
            if (o, g) not in avoided:
                goals_of.setdefault(o, []).append(g)
        ranked = sorted(goals_of, key=lambda o: -object_scores[o])
        asides = [o for o in search.set_aside_candidates(state) if (o, -1) not in avoided]
        asides.sort(key=lambda o: -object_scores[o])
        try:
            if not outlook.exact:
                raise SearchBudgetExceeded("the outlook ran out of its budget")
            fewest = outlook.set_asides
            if why is None:
                why = (
                    "the move leads into a deadlock; another move keeps the task completable"
                    if fewest == 0
                    else f"the move needs more than the fewest set-asides ({fewest}); another move does not"
                )
            for o in ranked:
                goals = [g for g in goals_of[o] if search.finishable(state.apply(o, g), fewest)]
                if goals:
                    return Ruling("place", o, tuple(goals), why)
            chosen = next((o for o in asides if search.finishable(state, fewest - 1, aside=1 << o)), None)
            if chosen is None:  # the cell refused every move that keeps to the fewest
                raise SearchBudgetExceeded("no move the cell can carry out keeps to the fewest set-asides")
        except SearchBudgetExceeded:  # keep to valid moves; set aside only when none is left
            assert why is not None
            if ranked:
                return Ruling("place", ranked[0], tuple(goals_of[ranked[0]]), why)
            if not asides:
                return self._clear_the_way(object_scores)
            chosen = asides[0]
        return Ruling("set_aside", chosen, reason=self._set_aside_reason(chosen))

    def _lowest_good_placement(self, object_scores: np.ndarray) -> tuple[int, list[int], float] | None:
        """The best-scoring object of the placements into the lowest goals that keep to the fewest
        set-asides, with its goals at that height and the height; None when no placement does."""
        state, search, fewest, scene = self.state, self.search, self.outlook.set_asides, self.scene
        moves = sorted(
            ((o, g) for o, g in state.moves() if (o, g) not in self.avoided),
            key=lambda move: (scene.goal_z(move[1]), -object_scores[move[0]]),
        )
        for o, g in moves:
            if search.finishable(state.apply(o, g), fewest):
                z = scene.goal_z(g)
                level = [
                    h for other, h in moves
                    if other == o and scene.goal_z(h) <= z + REST_Z_TOL * scene.edge
                    and search.finishable(state.apply(o, h), fewest)
                ]  # fmt: skip
                return o, level, z
        return None

    def _clear_the_way(self, object_scores: np.ndarray) -> Ruling:
        """Every move left was refused: set aside the best-scoring cube that clears the way for one
        (one more set-aside than planned), or say that nothing is left. A cube a refusal named as in
        the way clears it if it can be taken: pickable, or placed at the top of its goal stack (it
        goes back later). Under other cubes, the top of its pile is taken first: each set-aside
        uncovers the next, down to the cube in the way. With none named, a cube the way was cleared
        for (``clear_for``), else one still to be moved that stands on another, is set aside: picked
        anew from an open table spot, it may go where it could not."""
        state, layout, ids = self.state, self.state.layout, self.scene.ids
        movable = set(state.pickable())
        for o, g in enumerate(layout.object_goal):  # placed, nothing on it, no goal above it filled
            if g < 0 or layout.misplaced_objects >> o & 1:
                continue
            covered = layout.object_blockers[o] & state.remaining or layout.goal_carries[g] & state.occupied
            if not covered:
                movable.add(o)
        index_of = {ids[o]: o for o in range(self.scene.n_objects)}
        in_way: set[int] = set()
        for blocker in self.cell.blockers:
            if blocker not in index_of:
                continue
            pile, tops = {index_of[blocker]}, set()
            while pile:  # the blocker and what rests on it, up to what can be taken
                o = pile.pop()
                if o in movable:
                    tops.add(o)
                else:
                    pile.update(bits(layout.object_blockers[o]))
            in_way.update(o for o in tops if (o, -1) not in self.avoided)
        if not in_way:  # last, a cube the way was cleared for, or one off a stack: grasped anew
            pickable = [o for o in state.pickable() if (o, -1) not in self.avoided]
            spare = [o for o in pickable if ids[o] in self.cell.clear_for] or [
                o for o in pickable if layout.object_supports[o]
            ]
            if not spare:
                reason = "every move that could finish the task is one the cell cannot carry out"
                return Ruling("stuck", -1, reason=reason)
            chosen = max(spare, key=lambda o: object_scores[o])
            return Ruling(
                "set_aside",
                chosen,
                reason=f"every move left was refused by the cell and nothing named in the way can be taken; "
                f"{ids[chosen]} is set aside, to be picked anew from the table",
            )
        chosen = max(in_way, key=lambda o: object_scores[o])
        named = ids[chosen]
        under = ", ".join(b for b in self.cell.blockers if b in index_of and b != named)
        purpose = (
            "to clear the way: it is in the way of one"
            if named in self.cell.blockers
            else f"to uncover {under}, in the way of one"
        )
        return Ruling(
            "set_aside",
            chosen,
            reason=f"every move left was refused by the cell; {named} is set aside {purpose}",
        )

    def _set_aside_reason(self, obj: int) -> str:
        layout, scene, outlook = self.state.layout, self.scene, self.outlook
        under = [scene.ids[b] for b in range(scene.n_objects) if layout.object_supports[obj] >> b & 1]
        frees = f"{scene.ids[obj]} is set aside to free {', '.join(under)} under it"
        if outlook.exact:
            fewest = outlook.set_asides
            return f"no placement keeps the task finishable with the fewest set-asides ({fewest}); {frees}"
        return (
            f"no valid placement; {frees} (bounded search: at least {outlook.lower_bound} set-asides, "
            f"a plan with {outlook.set_asides})"
        )
