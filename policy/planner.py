"""The planner: a scene in, a decision (which object, which goal) out — Algorithm 1 of the paper.

``o* = argmax p_obj`` over the objects, then GNN_goal runs on the graph in which o* is the only
reachable object and ``g* = argmax p_goal`` over the goals. Scenes are batched: one forward pass
per GNN for any number of scenes.

The guard (``policy.guard``; on by default, off for evaluation) rules on the network's pair so that
the answer is safe to execute and finishes any task; a set-aside goes onto a free spot of the table
(``policy.table``).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from pickgraph.policy import checkpoint
from pickgraph.policy.features import encode, feature_size, mark_chosen
from pickgraph.policy.geometry import SceneError
from pickgraph.policy.guard import Avoid, Guard, Ruling
from pickgraph.policy.inference import inference
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Entity, Scene
from pickgraph.policy.search import Outlook
from pickgraph.policy.table import TableArea, free_spot

Status = Literal["ok", "done", "deadlock", "no_goals"]

Action = Literal["place", "set_aside"]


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
        """All scores as a plain dict, built once (``dict(scores)`` would look every key up). The
        caller must not change it."""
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
class _Candidate:
    """A scene on its way through the cascade: the network's pair, then the guard's ruling on it."""

    scene: Scene
    state: TaskState
    features: np.ndarray
    guard: Guard | None = None
    object_scores: np.ndarray | None = None
    goal_scores: np.ndarray | None = None
    """GNN_goal's probabilities for the object chosen (the network's, or the guard's placement)."""
    obj: int = -1
    goal: int = -1
    ruling: Ruling | None = None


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

    def _score_goals(self, pending: Sequence[_Candidate]) -> None:
        """GNN_goal's probabilities for each scene's chosen object, and its best-scoring goal."""
        scores = self.goal_probabilities(
            [c.features for c in pending], [c.scene.n_objects for c in pending], [c.obj for c in pending]
        )
        for candidate, goal_scores in zip(pending, scores, strict=True):
            candidate.goal_scores = goal_scores
            candidate.goal = int(goal_scores.argmax())

    def _decide(
        self,
        scenes: Sequence[Scene],
        states: Sequence[TaskState],
        guard: bool,
        avoid: Sequence[Avoid | None] | None,
    ) -> list[Decision]:
        decisions: list[Decision | None] = [None] * len(scenes)
        pending: dict[int, _Candidate] = {}
        for k, (scene, state) in enumerate(zip(scenes, states, strict=True)):
            if not scene.n_goals:  # before "done": nothing to fill is most likely a mistake
                decisions[k] = Decision("no_goals", None, None, {}, {})
                continue
            if state.done:
                decisions[k] = Decision("done", None, None, {}, {})
                continue
            candidate = _Candidate(scene, state, encode(scene, state, self.n_types))
            if guard:
                cell = avoid[k] if avoid else None
                candidate.guard = Guard(scene, state, cell or Avoid())
                if not candidate.guard.outlook.completable:
                    decisions[k] = Decision("deadlock", None, None, {}, {}, outlook=candidate.guard.outlook)
                    continue
            elif state.deadlocked:
                decisions[k] = Decision("deadlock", None, None, {}, {})
                continue
            pending[k] = candidate
        if pending:
            self._score_objects(list(pending.values()))
            self._score_goals(list(pending.values()))
        if guard:
            self._apply_guard(list(pending.values()))
        for k, candidate in pending.items():
            decisions[k] = self._decision(candidate)
        return [d for d in decisions if d is not None]

    def _score_objects(self, pending: Sequence[_Candidate]) -> None:
        """GNN_obj's probabilities for each scene's objects, and its best-scoring object."""
        x, mask = batch_features([c.features for c in pending], self.feature_width)
        probs = sigmoid(self.object_gnn(x, mask))
        for row, candidate in enumerate(pending):
            candidate.object_scores = probs[row, : candidate.scene.n_objects]
            candidate.obj = int(candidate.object_scores.argmax())

    def _apply_guard(self, pending: Sequence[_Candidate]) -> None:
        """The guard's ruling on each network pair; goals scored anew for each object it replaced."""
        placed_instead = []
        for candidate in pending:
            assert candidate.guard is not None and candidate.object_scores is not None
            ruling = candidate.guard.rule_on_pair(candidate.object_scores, candidate.obj, candidate.goal)
            candidate.ruling = ruling
            if ruling.action == "place" and ruling.obj != candidate.obj:
                placed_instead.append(candidate)
            if ruling.action in ("place", "set_aside"):
                candidate.obj = ruling.obj
        if placed_instead:
            self._score_goals(placed_instead)
        for candidate in pending:
            ruling, goal_scores = candidate.ruling, candidate.goal_scores
            if ruling is not None and ruling.action == "place" and goal_scores is not None:
                candidate.goal = max(ruling.goals, key=lambda g: goal_scores[g])

    def _decision(self, candidate: _Candidate) -> Decision:
        assert candidate.object_scores is not None and candidate.goal_scores is not None
        ruling = candidate.ruling or Ruling("keep", candidate.obj)
        outlook = candidate.guard.outlook if candidate.guard else None
        if ruling.action == "stuck":
            return Decision("deadlock", None, None, {}, {}, correction=ruling.reason, outlook=outlook)
        scene, obj = candidate.scene, candidate.scene.object(candidate.obj)
        n_o = scene.n_objects
        scores = (
            Scores(scene.ids[:n_o], candidate.object_scores),
            Scores(scene.ids[n_o:], candidate.goal_scores),
        )
        if ruling.action != "set_aside":
            goal = scene.goal(candidate.goal)
            return Decision(
                "ok", obj, goal, *scores, corrected=ruling.reason is not None, correction=ruling.reason,
                target=(goal.position, goal.orientation), outlook=outlook,
            )  # fmt: skip
        assert candidate.guard is not None
        spot = free_spot(scene, candidate.obj, self.table, candidate.guard.cell.spots)
        refusal = None
        if spot is None:
            refusal = SceneError(
                "no_free_spot", f"no free spot is left on the table to set {obj.id!r} aside", obj.id
            )
        return Decision(
            "ok", obj, None, *scores, corrected=True, correction=ruling.reason, action="set_aside",
            target=(spot, obj.orientation) if spot else None, outlook=outlook, refusal=refusal,
        )  # fmt: skip
