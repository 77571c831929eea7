"""The planner: a scene in, a decision (which object, which goal) out — Algorithm 1 of the paper.

``o* = argmax p_obj`` over the objects, then GNN_goal runs on the graph in which o* is the only
reachable object and ``g* = argmax p_goal`` over the goals. Scenes are batched: one forward pass
per GNN for any number of scenes.

The guard (on by default, off for evaluation) makes the answer safe to execute: when the GNN's
pair breaks the rule, or walks into a deadlock while a move that keeps the task completable
exists, it is replaced by the best-scoring good pair and the decision says so and why.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from pickgraph.policy import checkpoint
from pickgraph.policy.features import encode, feature_size, mark_chosen
from pickgraph.policy.inference import inference
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.scene import Entity, Feasibility, Scene, SearchBudgetExceeded, TaskState

Status = Literal["ok", "done", "deadlock"]

GUARD_SEARCH_BUDGET = 20_000
"""States the guard's feasibility search may visit per decision before it settles for validity."""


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


@dataclass(frozen=True)
class Decision:
    status: Status
    object: Entity | None
    goal: Entity | None
    object_scores: Mapping[str, float]
    goal_scores: Mapping[str, float]
    corrected: bool = False
    correction: str | None = None


@dataclass
class _Pending:
    """A scene on its way through the cascade."""

    scene: Scene
    state: TaskState
    features: np.ndarray
    p_obj: np.ndarray | None = None
    p_goal: np.ndarray | None = None
    obj: int = -1
    goal: int = -1
    good: list[tuple[int, int]] | None = None
    """The guard's good moves, once computed."""

    @cached_property
    def search(self) -> Feasibility:
        """One search per decision: its memo and its budget serve every question the guard asks."""
        return Feasibility(self.state.layout, budget=GUARD_SEARCH_BUDGET)


def _batch(arrays: Sequence[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray]:
    size = max(len(a) for a in arrays)
    x = np.zeros((len(arrays), size, width), np.float32)
    mask = np.zeros((len(arrays), size), np.float32)
    for k, a in enumerate(arrays):
        x[k, : len(a)] = a
        mask[k, : len(a)] = 1.0
    return x, mask


def _sigmoid(logits: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * logits))  # no overflow for large |logits|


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

    def __init__(self, policy: TwoGNNPolicy, card: dict[str, Any], guard: bool = True, threads: int = 1):
        self.policy = policy.eval()
        self.card = card
        self.guard = guard
        self.n_types = policy.config.n_types
        self._width = feature_size(self.n_types)
        torch.set_num_threads(threads)
        torch.set_flush_denormal(True)
        # numpy's BLAS too: its idle worker threads spin, and on a shared machine they take the core
        # that the service's zenoh threads and the clients need (16 clients: 794 against 560 req/s).
        threadpool_limits(threads, user_api="blas")
        self._gnn_obj = inference(policy.gnn_obj)
        self._gnn_goal = inference(policy.gnn_goal)

    @classmethod
    def load(cls, path: str | Path | None = None, guard: bool = True, threads: int = 1) -> Planner:
        """The model at ``path`` (the shipped default when None)."""
        model = checkpoint.load(path)
        return cls(model.policy, model.card, guard=guard, threads=threads)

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
        scene.validate(self.n_types)

    def decide(self, scene: Scene, guard: bool | None = None) -> Decision:
        return self.decide_batch([scene], guard)[0]

    def decide_batch(self, scenes: Sequence[Scene], guard: bool | None = None) -> list[Decision]:
        for scene in scenes:
            self.validate(scene)
        states = [TaskState.of(s) for s in scenes]
        return self._decide(scenes, states, self.guard if guard is None else guard)

    def _goal_scores(self, pending: Sequence[_Pending]) -> None:
        """Run GNN_goal with each scene's chosen object marked as the only reachable one."""
        inputs = [mark_chosen(p.features, p.scene.n_objects, p.obj, self.n_types) for p in pending]
        x, mask = _batch(inputs, self._width)
        probs = _sigmoid(self._gnn_goal(x, mask))
        for k, p in enumerate(pending):
            n_o = p.scene.n_objects
            p.p_goal = probs[k, n_o : len(p.features)]
            p.goal = int(p.p_goal.argmax())

    def _decide(self, scenes: Sequence[Scene], states: Sequence[TaskState], guard: bool) -> list[Decision]:
        decisions: list[Decision | None] = [None] * len(scenes)
        pending: dict[int, _Pending] = {}
        for k, (scene, state) in enumerate(zip(scenes, states, strict=True)):
            if state.done or state.deadlocked:
                decisions[k] = Decision("done" if state.done else "deadlock", None, None, {}, {})
            else:
                pending[k] = _Pending(scene, state, encode(scene, state, self.n_types))
        if pending:
            x, mask = _batch([p.features for p in pending.values()], self._width)
            probs = _sigmoid(self._gnn_obj(x, mask))
            for row, p in enumerate(pending.values()):
                p.p_obj = probs[row, : p.scene.n_objects]
                p.obj = int(p.p_obj.argmax())
            self._goal_scores(list(pending.values()))
        reasons = {k: self._guard_reason(p) for k, p in pending.items()} if guard else {}
        corrected = {k: pending[k] for k, why in reasons.items() if why is not None}
        regoal = [p for p in corrected.values() if self._correct(p)]
        if regoal:
            self._goal_scores(regoal)
        for p in corrected.values():
            p.goal = self._best_goal(p)
        for k, p in pending.items():
            assert p.p_obj is not None and p.p_goal is not None
            decisions[k] = Decision(
                "ok",
                p.scene.object(p.obj),
                p.scene.goal(p.goal),
                Scores(p.scene.ids[: p.scene.n_objects], p.p_obj),
                Scores(p.scene.ids[p.scene.n_objects :], p.p_goal),
                corrected=k in corrected,
                correction=reasons.get(k),
            )
        return [d for d in decisions if d is not None]

    # The guard -----------------------------------------------------------------------------------

    @staticmethod
    def _good_moves(p: _Pending) -> list[tuple[int, int]]:
        """Valid moves that keep the task completable; all valid moves if the search runs out."""
        if p.good is None:
            try:
                p.good = p.search.good_moves(p.state) or p.state.moves()
            except SearchBudgetExceeded:
                p.good = p.state.moves()
        return p.good

    @staticmethod
    def _guard_reason(p: _Pending) -> str | None:
        why = _why_not(p.state, p.obj, p.goal)
        if why is not None:
            return why
        try:
            if p.search.completable(p.state.apply(p.obj, p.goal)) or not p.search.completable(p.state):
                return None
        except SearchBudgetExceeded:
            return None
        return "the move leads into a deadlock; another move keeps the task completable"

    def _correct(self, p: _Pending) -> bool:
        """Switch to the best-scoring object of a good move; True when GNN_goal must run again."""
        assert p.p_obj is not None
        good = self._good_moves(p)
        objects = {o for o, _ in good}
        best = max(objects, key=lambda o: p.p_obj[o])  # type: ignore[index]
        changed = best != p.obj
        p.obj = best
        return changed

    def _best_goal(self, p: _Pending) -> int:
        assert p.p_goal is not None
        goals = [g for o, g in self._good_moves(p) if o == p.obj]
        return max(goals, key=lambda g: p.p_goal[g])  # type: ignore[index]
