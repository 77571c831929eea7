"""The V-D ablation's planner: one GNN chooses both the object and the goal."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pickgraph.experiments.specs import Variant
from pickgraph.policy.inference import inference
from pickgraph.policy.network import TwoGNNPolicy
from pickgraph.policy.planner import Planner, batch_features, sigmoid


class SingleGNNPlanner(Planner):
    """One GNN chooses both the object and the goal from one pass over the scene (paper V-D):
    ``obj_alone`` reads GNN_obj's scores of the objects and of the goals, ``goal_alone`` GNN_goal's
    on the graph in which no object is marked as chosen. It replaces only the planner's two forward
    passes (through its public hook), so the rules, the guard and the metrics stay the planner's own."""

    def __init__(self, policy: TwoGNNPolicy, card: dict, which: Variant) -> None:
        super().__init__(policy, card, guard=False)
        if which not in ("obj_alone", "goal_alone"):
            raise ValueError(f"a single-GNN planner is obj_alone or goal_alone, not {which!r}")
        # The object pass of the cascade runs this GNN; the goal pass below runs it again on the
        # same unmarked features, so both choices come from one GNN's view of the same scene.
        self.object_gnn = inference(policy.gnn_obj if which == "obj_alone" else policy.gnn_goal)

    def goal_probabilities(
        self, features: Sequence[np.ndarray], n_objects: Sequence[int], chosen: Sequence[int]
    ) -> list[np.ndarray]:
        x, mask = batch_features(list(features), self.feature_width)
        probs = sigmoid(self.object_gnn(x, mask))
        return [probs[k, n : len(f)] for k, (f, n) in enumerate(zip(features, n_objects, strict=True))]
