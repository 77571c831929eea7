"""The planner: a scene in, a decision (which object, which goal) out — Algorithm 1 of the paper.

``o* = argmax p_obj`` over the objects, then GNN_goal runs on the graph in which o* is the only
reachable object and ``g* = argmax p_goal`` over the goals. Scenes are batched: one forward pass
per GNN for any number of scenes.

The guard (on by default, off for evaluation) makes the answer safe to execute and finishes any
task. It first finds the task's *outlook*: the fewest set-asides (a cube taken off its stack onto a
free spot of the table) with which valid placements can fill every goal — zero when direct moves
can. When the GNN's pair breaks the rule, or needs more set-asides than the fewest, it is replaced
by the best-scoring placement that does not; when no placement keeps to the fewest, the decision is
to set aside the best-scoring object whose set-aside does, onto a free spot (``policy.table``).
Every replacement says why. The search is bounded (``GUARD_SEARCH_BUDGET`` states per decision);
beyond it the guard keeps to valid moves, sets aside only when no placement is valid, and the
outlook states the proved lower bound beside the set-asides of a plan found greedily.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from pickgraph.policy import checkpoint
from pickgraph.policy.features import encode, feature_size, mark_chosen
from pickgraph.policy.geometry import REST_Z_TOL, SceneError
from pickgraph.policy.inference import inference
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.rules import TaskState, bits
from pickgraph.policy.scene import Entity, Scene
from pickgraph.policy.search import Feasibility, Outlook, SearchBudgetExceeded
from pickgraph.policy.table import TableArea, free_spot

Status = Literal["ok", "done", "deadlock", "no_goals"]

Action = Literal["place", "set_aside"]

GUARD_SEARCH_BUDGET = 50_000
"""States the guard's search may visit per decision (~4.5 µs a state here: ~0.25 s at most). On 200
unfiltered 18-cube tasks of 4 types the fewest set-asides took at most 37,724 states (8 types:
7,306); beyond the budget the guard settles for validity and a greedy plan."""


class Scores(Mapping[str, float]):
    """Node id -> probability, read from the network's output array when asked (most callers never do)."""

    def __init__(self, ids: Sequence[str], probabilities: np.ndarray):
        self._ids = ids
        self._probabilities = probabilities

    @cached_property
    def _table(self) -> dict[str, float]:
        return dict(zip(self._ids, self._probabilities.tolist(), strict=True))

    def __getitem__(self, node_id: str) -> float:
        return self._table[node_id]

    def __iter__(self) -> Iterator[str]:
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    def as_dict(self) -> dict[str, float]:
        """All scores as a plain dict, built once (``dict(scores)`` looks every key up: ~10 us for
        36 nodes). The caller must not change it."""
        return self._table


@dataclass(frozen=True)
class Decision:
    """``ok``: ``action`` ``place`` puts ``object`` into ``goal``; ``set_aside`` puts it on the table at
    ``target`` (``goal`` is None). ``target`` is the pose the object is put at, either way.
    ``refusal``: the decision cannot be carried out (no free spot left on the table)."""

    status: Status
    object: Entity | None
    goal: Entity | None
    object_scores: Mapping[str, float]
    goal_scores: Mapping[str, float]
    corrected: bool = False
    correction: str | None = None
    action: Action = "place"
    target: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None
    outlook: Outlook | None = None
    refusal: SceneError | None = None


@dataclass
class _Pending:
    """A scene on its way through the cascade."""

    scene: Scene
    state: TaskState
    features: np.ndarray
    outlook: Outlook | None = None
    p_obj: np.ndarray | None = None
    p_goal: np.ndarray | None = None
    obj: int = -1
    goal: int = -1
    good: list[tuple[int, int]] | None = None
    """The placements the guard allows, once it has ruled on the GNN's pair."""
    set_aside: bool = False
    reason: str | None = None
    avoid: dict[tuple[int, int], str] = field(default_factory=dict)
    """Moves the cell cannot carry out, (object, goal or -1 for a set-aside) -> why."""
    cell: Avoid = field(default_factory=lambda: Avoid())
    """What the request says of the cell: refused spots, blockers, ``clear_for``, the build order."""
    stuck: bool = False
    """No move is left that the cell can carry out."""

    @cached_property
    def search(self) -> Feasibility:
        """One search per decision: its memo and its budget serve every question the guard asks."""
        return Feasibility(self.state.layout, budget=GUARD_SEARCH_BUDGET)


def batch_features(arrays: Sequence[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray]:
    """Scenes' node features padded into one batch: ``x`` (batch, nodes, width) and ``mask`` (batch,
    nodes), 1 on each scene's own nodes."""
    size = max(len(a) for a in arrays)
    x = np.zeros((len(arrays), size, width), np.float32)
    mask = np.zeros((len(arrays), size), np.float32)
    for k, a in enumerate(arrays):
        x[k, : len(a)] = a
        mask[k, : len(a)] = 1.0
    return x, mask


def sigmoid(logits: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * logits))  # no overflow for large |logits|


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


def _avoided(scene: Scene, avoid: Avoid) -> dict[tuple[int, int], str]:
    """The moves to avoid as node indices; ids the scene does not have are ignored."""
    objects = {scene.ids[i]: i for i in range(scene.n_objects)}
    goals = {scene.ids[i]: i - scene.n_objects for i in range(scene.n_objects, len(scene))}
    out = {}
    for (obj, goal), why in avoid.moves.items():
        if obj in objects and (goal is None or goal in goals):
            out[objects[obj], -1 if goal is None else goals[goal]] = why
    for obj, why in avoid.unpickable.items():
        if obj in objects:
            out.update({(objects[obj], g): f"no move of it: {why}" for g in range(-1, scene.n_goals)})
    return out


def _why_not(state: TaskState, obj: int, goal: int) -> str | None:
    """Why (obj, goal) breaks the rule, or None when it is a valid move."""
    layout = state.layout
    if obj not in state.pickable():
        return f"object index {obj} is not a highest free object"
    if goal not in state.open_goals():
        return f"goal index {goal} is not a lowest free goal"
    if layout.object_types[obj] != layout.goal_types[goal]:
        return f"type mismatch: object type {layout.object_types[obj]}, goal type {layout.goal_types[goal]}"
    return None


class Planner:
    """Holds a trained two-GNN policy and answers decisions."""

    def __init__(
        self, policy: TwoGNNPolicy, card: dict[str, Any], guard: bool = True, table: TableArea | None = None
    ):
        self.policy = policy.eval()
        self.card = card
        self.guard = guard
        self.table = table or TableArea()
        """The cell's workspace (goals and set-aside spots) and table (objects)."""
        self.n_types = policy.config.n_types
        self.feature_width = feature_size(self.n_types)
        self.object_gnn = inference(policy.gnn_obj)
        """GNN_obj's forward pass, ``(x, mask) -> logits`` per node, as the planner runs it."""
        self.goal_gnn = inference(policy.gnn_goal)
        """GNN_goal's forward pass, run on the features with the chosen object marked."""

    @classmethod
    def load(
        cls, path: str | Path | None = None, guard: bool = True, table: TableArea | None = None
    ) -> Planner:
        """The model at ``path`` (the shipped default when None); threads: ``policy.threads``."""
        model = checkpoint.load(path)
        return cls(model.policy, model.card, guard=guard, table=table)

    @classmethod
    def random(cls, n_types: int = 5, seed: int = 0, guard: bool = True) -> Planner:
        """An untrained policy: the same interface, for tests of what surrounds the planner."""
        torch.manual_seed(seed)
        policy = TwoGNNPolicy(PolicyConfig(n_types=n_types))
        return cls(policy, {"model_id": f"untrained-{seed}", "config": policy.config.model_dump()}, guard)

    @property
    def model_id(self) -> str:
        return str(self.card["model_id"])

    def validate(self, scene: Scene) -> None:
        scene.validate(self.n_types, self.table.workspace)

    def decide(self, scene: Scene, guard: bool | None = None, avoid: Avoid | None = None) -> Decision:
        return self.decide_batch([scene], guard, [avoid] if avoid else None)[0]

    def decide_batch(
        self, scenes: Sequence[Scene], guard: bool | None = None, avoid: Sequence[Avoid | None] | None = None
    ) -> list[Decision]:
        """Decisions for ``scenes``; ``avoid`` (per scene) lists moves the cell cannot carry out, which
        the guard does not choose (an object id with a goal id, or None for its set-aside)."""
        for scene in scenes:
            self.validate(scene)
        states = [TaskState.of(s) for s in scenes]
        return self._decide(scenes, states, self.guard if guard is None else guard, avoid)

    def goal_probabilities(
        self, features: Sequence[np.ndarray], n_objects: Sequence[int], chosen: Sequence[int]
    ) -> list[np.ndarray]:
        """For each scene (its node features, its number of objects, the object chosen), the
        probability of each of its goal nodes: GNN_goal with the chosen object marked as the only
        reachable one. The hook an ablation replaces (the single-GNN planner of the experiments)."""
        inputs = [
            mark_chosen(f, n, obj, self.n_types)
            for f, n, obj in zip(features, n_objects, chosen, strict=True)
        ]
        x, mask = batch_features(inputs, self.feature_width)
        probs = sigmoid(self.goal_gnn(x, mask))
        return [probs[k, n : len(f)] for k, (f, n) in enumerate(zip(features, n_objects, strict=True))]

    def _goal_scores(self, pending: Sequence[_Pending]) -> None:
        scores = self.goal_probabilities(
            [p.features for p in pending], [p.scene.n_objects for p in pending], [p.obj for p in pending]
        )
        for p, p_goal in zip(pending, scores, strict=True):
            p.p_goal = p_goal
            p.goal = int(p_goal.argmax())

    def _decide(
        self,
        scenes: Sequence[Scene],
        states: Sequence[TaskState],
        guard: bool,
        avoid: Sequence[Avoid | None] | None,
    ) -> list[Decision]:
        decisions: list[Decision | None] = [None] * len(scenes)
        pending: dict[int, _Pending] = {}
        for k, (scene, state) in enumerate(zip(scenes, states, strict=True)):
            if not scene.n_goals:  # before "done": nothing to fill is most likely a mistake
                decisions[k] = Decision("no_goals", None, None, {}, {})
                continue
            if state.done:
                decisions[k] = Decision("done", None, None, {}, {})
                continue
            p = _Pending(scene, state, encode(scene, state, self.n_types))
            if avoid and avoid[k] is not None:
                p.cell = avoid[k]  # type: ignore[assignment]
                p.avoid = _avoided(scene, p.cell)
            if guard:
                p.outlook = p.search.outlook(state)
            if (p.outlook is not None and not p.outlook.completable) or (not guard and state.deadlocked):
                decisions[k] = Decision("deadlock", None, None, {}, {}, outlook=p.outlook)
            else:
                pending[k] = p
        if pending:
            x, mask = batch_features([p.features for p in pending.values()], self.feature_width)
            probs = sigmoid(self.object_gnn(x, mask))
            for row, p in enumerate(pending.values()):
                p.p_obj = probs[row, : p.scene.n_objects]
                p.obj = int(p.p_obj.argmax())
            self._goal_scores(list(pending.values()))
        if guard:
            regoal = [p for p in pending.values() if self._rule(p)]
            if regoal:
                self._goal_scores(regoal)
            for p in pending.values():
                if p.good is not None and not p.set_aside:
                    p.goal = max((g for o, g in p.good if o == p.obj), key=lambda g: p.p_goal[g])  # type: ignore[index]
        for k, p in pending.items():
            decisions[k] = self._decision(p)
        return [d for d in decisions if d is not None]

    def _decision(self, p: _Pending) -> Decision:
        assert p.p_obj is not None and p.p_goal is not None
        if p.stuck:
            return Decision("deadlock", None, None, {}, {}, correction=p.reason, outlook=p.outlook)
        scene, obj = p.scene, p.scene.object(p.obj)
        n_o = scene.n_objects
        scores = (Scores(scene.ids[:n_o], p.p_obj), Scores(scene.ids[n_o:], p.p_goal))
        if not p.set_aside:
            goal = scene.goal(p.goal)
            return Decision(
                "ok", obj, goal, *scores, corrected=p.reason is not None, correction=p.reason,
                target=(goal.position, goal.orientation), outlook=p.outlook,
            )  # fmt: skip
        spot = free_spot(scene, p.obj, self.table, p.cell.spots)
        refusal = None
        if spot is None:
            refusal = SceneError(
                "no_free_spot", f"no free spot is left on the table to set {obj.id!r} aside", obj.id
            )
        return Decision(
            "ok", obj, None, *scores, corrected=True, correction=p.reason, action="set_aside",
            target=(spot, obj.orientation) if spot else None, outlook=p.outlook, refusal=refusal,
        )  # fmt: skip

    # The guard -----------------------------------------------------------------------------------

    def _rule(self, p: _Pending) -> bool:
        """Rule on the GNN's pair: keep it, or choose the placement or set-aside that replaces it.
        True when the chosen object changed, so that GNN_goal must score the goals again.

        Candidates are tried best-scoring object first and the first that keeps to the fewest
        set-asides is taken: that is the best-scoring good object, found without ruling on the rest
        (on unfiltered 18-cube tasks most of the guard's time is proving moves bad)."""
        assert p.outlook is not None and p.p_obj is not None
        state, search, outlook, avoid = p.state, p.search, p.outlook, p.avoid
        scores = p.p_obj
        why = _why_not(state, p.obj, p.goal)
        if why is None and (p.obj, p.goal) in avoid:
            move = f"{p.scene.ids[p.obj]} -> {p.scene.goal(p.goal).id}"
            why = f"the cell cannot carry out {move}: {avoid[p.obj, p.goal]}"
        if p.cell.low_first and outlook.exact:
            try:
                lowest = self._lowest_good_placement(p)
            except SearchBudgetExceeded:
                lowest = None
            if lowest is not None:
                obj, goals, z = lowest
                if why is None and p.scene.goal_z(p.goal) <= z + REST_Z_TOL * p.scene.edge:
                    return False  # the network's pair is as low as any good one
                reason = why or "the cell builds low first: a lower goal is filled first"
                return self._place_instead(p, obj, goals, reason)
        if why is None:  # the common case: the GNN's pair keeps to the fewest (or the search ran out)
            try:
                if not outlook.exact or search.finishable(state.apply(p.obj, p.goal), outlook.set_asides):
                    return False
            except SearchBudgetExceeded:
                return False
        by_object: dict[int, list[int]] = {}
        for o, g in state.moves():
            if (o, g) not in avoid:
                by_object.setdefault(o, []).append(g)
        ranked = sorted(by_object, key=lambda o: -scores[o])
        asides = [o for o in search.set_aside_candidates(state) if (o, -1) not in avoid]
        asides.sort(key=lambda o: -scores[o])
        try:
            if not outlook.exact:
                raise SearchBudgetExceeded("the outlook ran out of its budget")
            k = outlook.set_asides
            if why is None:
                why = (
                    "the move leads into a deadlock; another move keeps the task completable"
                    if k == 0
                    else f"the move needs more than the fewest set-asides ({k}); another move does not"
                )
            for o in ranked:
                goals = [g for g in by_object[o] if search.finishable(state.apply(o, g), k)]
                if goals:
                    return self._place_instead(p, o, goals, why)
            chosen = next((o for o in asides if search.finishable(state, k - 1, aside=1 << o)), None)
            if chosen is None:  # the cell refused every move that keeps to the fewest
                raise SearchBudgetExceeded("no move the cell can carry out keeps to the fewest set-asides")
        except SearchBudgetExceeded:  # keep to valid moves; set aside only when none is left
            assert why is not None
            if ranked:
                return self._place_instead(p, ranked[0], by_object[ranked[0]], why)
            if not asides:
                return self._clear_the_way(p)
            chosen = asides[0]
        p.obj, p.set_aside = chosen, True
        p.reason = self._set_aside_reason(p)
        return False

    @staticmethod
    def _lowest_good_placement(p: _Pending) -> tuple[int, list[int], float] | None:
        """The best-scoring object of the placements into the lowest goals that keep to the fewest
        set-asides, with its goals at that height and the height; None when no placement does."""
        assert p.outlook is not None and p.p_obj is not None
        state, search, k = p.state, p.search, p.outlook.set_asides
        scores, scene = p.p_obj, p.scene
        moves = sorted(
            ((o, g) for o, g in state.moves() if (o, g) not in p.avoid),
            key=lambda move: (scene.goal_z(move[1]), -scores[move[0]]),
        )
        for o, g in moves:
            if search.finishable(state.apply(o, g), k):
                z = scene.goal_z(g)
                level = [
                    h for obj, h in moves
                    if obj == o and scene.goal_z(h) <= z + REST_Z_TOL * scene.edge
                    and search.finishable(state.apply(o, h), k)
                ]  # fmt: skip
                return o, level, z
        return None

    @staticmethod
    def _clear_the_way(p: _Pending) -> bool:
        """Every move left was refused: set aside the best-scoring cube that clears the way for one
        (one more set-aside than planned), or say that nothing is left. A cube a refusal named as in
        the way clears it if it can be taken: pickable, or placed at the top of its goal stack (it
        goes back later). Under other cubes, the top of its pile is taken first: each set-aside
        uncovers the next, down to the cube in the way. With none named, a cube the way was cleared
        for (``clear_for``), else one still to be moved that stands on another, is set aside: picked
        anew from an open table spot, it may go where it could not."""
        assert p.p_obj is not None
        state, layout = p.state, p.state.layout
        movable = set(state.pickable())
        for o, g in enumerate(layout.object_goal):  # placed, nothing on it, no goal above it filled
            if g < 0 or layout.misplaced_objects >> o & 1:
                continue
            covered = layout.object_blockers[o] & state.remaining or layout.goal_carries[g] & state.occupied
            if not covered:
                movable.add(o)
        ids = {p.scene.ids[o]: o for o in range(p.scene.n_objects)}
        in_way: set[int] = set()
        for blocker in p.cell.blockers:
            if blocker not in ids:
                continue
            pile, tops = {ids[blocker]}, set()
            while pile:  # the blocker and what rests on it, up to what can be taken
                o = pile.pop()
                if o in movable:
                    tops.add(o)
                else:
                    pile.update(bits(layout.object_blockers[o]))
            in_way.update(o for o in tops if (o, -1) not in p.avoid)
        if not in_way:  # last, a cube the way was cleared for, or one off a stack: grasped anew
            pickable = [o for o in state.pickable() if (o, -1) not in p.avoid]
            spare = [o for o in pickable if p.scene.ids[o] in p.cell.clear_for] or [
                o for o in pickable if layout.object_supports[o]
            ]
            if not spare:
                p.stuck = True
                p.reason = "every move that could finish the task is one the cell cannot carry out"
                return False
            p.obj = max(spare, key=lambda o: p.p_obj[o])  # type: ignore[index]
            p.set_aside = True
            p.reason = (
                f"every move left was refused by the cell and nothing named in the way can be taken; "
                f"{p.scene.ids[p.obj]} is set aside, to be picked anew from the table"
            )
            return False
        p.obj = max(in_way, key=lambda o: p.p_obj[o])  # type: ignore[index]
        p.set_aside = True
        named = p.scene.ids[p.obj]
        under = ", ".join(b for b in p.cell.blockers if b in ids and b != named)
        purpose = (
            "to clear the way: it is in the way of one"
            if named in p.cell.blockers
            else f"to uncover {under}, in the way of one"
        )
        p.reason = f"every move left was refused by the cell; {named} is set aside {purpose}"
        return False

    @staticmethod
    def _place_instead(p: _Pending, obj: int, goals: list[int], why: str) -> bool:
        p.good = [(obj, g) for g in goals]
        p.reason = why
        changed, p.obj = obj != p.obj, obj
        return changed

    @staticmethod
    def _set_aside_reason(p: _Pending) -> str:
        assert p.outlook is not None
        layout, scene, outlook = p.state.layout, p.scene, p.outlook
        under = [scene.ids[b] for b in range(scene.n_objects) if layout.object_supports[p.obj] >> b & 1]
        frees = f"{scene.ids[p.obj]} is set aside to free {', '.join(under)} under it"
        if outlook.exact:
            k = outlook.set_asides
            return f"no placement keeps the task finishable with the fewest set-asides ({k}); {frees}"
        return (
            f"no valid placement; {frees} (bounded search: at least {outlook.lower_bound} set-asides, "
            f"a plan with {outlook.set_asides})"
        )
