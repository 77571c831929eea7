"""The shipped models on tasks drawn as an independent generator draws them (object and goal stacks
drawn independently, kept when completable), not only on the tasks their training was built from.

The floors sit about three standard errors of 20 tasks below what 300 such tasks measured
(docs/results.md, "Independently drawn tasks").
"""

import numpy as np
import pytest

from pickgraph.policy.checkpoint import DEFAULT_MODEL
from pickgraph.policy.evaluation import evaluate_point
from pickgraph.policy.planner import Planner
from pickgraph.policy.scenarios import scenario


@pytest.mark.parametrize(
    ("model", "name", "replay", "end_of_episode"),
    [
        ("default", "drawn18", 0.98, 0.9),
        ("default", "drawn40", 0.98, 0.85),
        ("types8", "drawn18x8", 0.97, 0.8),
    ],
)
def test_the_shipped_models_on_independently_drawn_tasks(model, name, replay, end_of_episode):
    planner = Planner.load(DEFAULT_MODEL.with_name(model))
    point = scenario(name, planner.n_types).points[0]
    rng = np.random.default_rng(2026)
    tasks = [point.draw(rng) for _ in range(20)]
    result = evaluate_point(planner, point.label, point.x, tasks, rng)
    assert result.accuracy_replay.mean >= replay, result
    assert result.accuracy_end_of_episode.mean >= end_of_episode, result
    assert result.completion_guarded == 1.0, result


def test_the_relational_and_sequence_models_walk_into_fewer_deadlocks_than_the_default():
    """Raw completion (no guard) of the Table I task, the three models on the same 60 tasks. On 300
    (docs/results.md, "What was tried for raw completion"): 0.497 for the default, 0.767 for the
    relational model, and the sequence model's there (the issue's target: 0.8)."""
    point = scenario("table1", 5).points[0]
    rng = np.random.default_rng(7)
    tasks = [point.draw(rng) for _ in range(60)]
    results = {
        name: evaluate_point(
            Planner.load(DEFAULT_MODEL.with_name(name)), point.label, point.x, tasks, np.random.default_rng(8)
        )
        for name in ("default", "relational", "sequence")
    }
    default, relational, sequence = results["default"], results["relational"], results["sequence"]
    assert relational.completion_raw >= default.completion_raw + 0.1, results
    assert relational.strict_accuracy.mean > default.strict_accuracy.mean, results
    assert sequence.completion_raw >= 0.8 and sequence.completion_raw > relational.completion_raw, results
    for model in (relational, sequence):
        assert model.accuracy_replay.mean >= 0.98 and model.completion_guarded == 1.0, results
