"""Test distributions harder than the ones the models train on, beside the paper's named scenarios.

Training draws at most 4 object stacks and 4 goal stacks outside the test disc; these move one
variable past that at a time (18 objects of 4 types, completable, as the Table I task):

- ``disc18``: every stack inside the held-out disc of radius 0.1 m at (0.5, 0) that training avoids;
- ``tall18``: one object stack of all 18 objects and one or two goal stacks (taller than any stack
  of a 12-object training task);
- ``wide18``: 6..9 object stacks and 6..9 goal stacks.
"""

from __future__ import annotations

from dataclasses import replace

from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.scenarios import SCENARIOS, TEST, Point, Scenario, scenario

HARDER: dict[str, tuple[str, TaskSpec]] = {
    "disc18": ("18 objects, 4 types, all stacks in the held-out disc", replace(TEST, region="disc")),
    "tall18": (
        "18 objects, 4 types, one object stack, 1-2 goal stacks",
        replace(TEST, object_stacks=(1, 1), goal_stacks=(1, 2)),
    ),
    "wide18": (
        "18 objects, 4 types, 6-9 object and 6-9 goal stacks",
        replace(TEST, object_stacks=(6, 9), goal_stacks=(6, 9)),
    ),
}


def any_scenario(name: str, type_slots: int) -> Scenario:
    """A scenario of ``policy.scenarios`` or one of ``HARDER``."""
    if name in SCENARIOS:
        return scenario(name, type_slots)
    if name not in HARDER:
        raise KeyError(f"unknown scenario {name!r}; scenarios are {', '.join([*SCENARIOS, *HARDER])}")
    description, spec = HARDER[name]
    spec = replace(spec, type_slots=type_slots)
    return Scenario(
        name, description, "objects", (Point(description, 18, lambda rng: sample_task(spec, rng), 4),)
    )
