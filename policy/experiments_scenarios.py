"""Test distributions harder than the ones the models train on, beside the paper's named scenarios.

Training draws at most 4 object stacks and 4 goal stacks outside the test disc; these move one
variable past that at a time (18 objects of 4 types, completable, as the Table I task):

- ``disc18``: every stack inside the held-out disc of radius 0.1 m at (0.5, 0) that training avoids;
- ``tall18``: one object stack of all 18 objects and one or two goal stacks (taller than any stack
  of a 12-object training task);
- ``wide18``: 6..9 object stacks and 6..9 goal stacks.

and, drawn as an independent generator draws them (object and goal stacks drawn independently and
kept when completable, ``generator.draw_completable_task``), harder than the built ones:

- ``drawn18``: the Table I task; ``drawn40``: 40 objects of 4 types; ``drawn18x8``: 18 objects of
  8 types.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from pickgraph.policy.generator import TaskSpec, draw_completable_task, sample_task
from pickgraph.policy.scenarios import SCENARIOS, TEST, Point, Scenario, scenario
from pickgraph.policy.scene import Scene

Sampler = Callable[[TaskSpec, np.random.Generator], Scene]

HARDER: dict[str, tuple[str, TaskSpec, Sampler]] = {
    "disc18": (
        "18 objects, 4 types, all stacks in the held-out disc",
        replace(TEST, region="disc"),
        sample_task,
    ),
    "tall18": (
        "18 objects, 4 types, one object stack, 1-2 goal stacks",
        replace(TEST, object_stacks=(1, 1), goal_stacks=(1, 2)),
        sample_task,
    ),
    "wide18": (
        "18 objects, 4 types, 6-9 object and 6-9 goal stacks",
        replace(TEST, object_stacks=(6, 9), goal_stacks=(6, 9)),
        sample_task,
    ),
    "drawn18": (
        "18 objects, 4 types, drawn independently, kept when completable",
        TEST,
        draw_completable_task,
    ),
    "drawn40": (
        "40 objects, 4 types, drawn independently, kept when completable",
        replace(TEST, objects=(40, 40)),
        draw_completable_task,
    ),
    "drawn18x8": (
        "18 objects, 8 types, drawn independently, kept when completable",
        replace(TEST, types=(8, 8)),
        draw_completable_task,
    ),
}


def any_scenario(name: str, type_slots: int) -> Scenario:
    """A scenario of ``policy.scenarios`` or one of ``HARDER``."""
    if name in SCENARIOS:
        return scenario(name, type_slots)
    if name not in HARDER:
        raise KeyError(f"unknown scenario {name!r}; scenarios are {', '.join([*SCENARIOS, *HARDER])}")
    description, spec, sampler = HARDER[name]
    spec = replace(spec, type_slots=max(type_slots, spec.types[1]))
    point = Point(description, spec.objects[1], lambda rng: sampler(spec, rng), spec.types[1])
    return Scenario(name, description, "objects", (point,))
