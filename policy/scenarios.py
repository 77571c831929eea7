"""Named test scenarios, the one registry of ``pickgraph eval --scenario`` and ``pickgraph experiment``:
the tasks behind the paper's Tables I-III and Fig. 4, and test distributions harder than training's.

Test scenes use the whole workspace, the disc that training avoids included, and are completable
(see ``generator``). A scenario is a list of points (one for Table I, one per type count for
Table II, one per object count for Fig. 4); each point draws a scene from a seed.

Training draws at most 4 object stacks and 4 goal stacks outside the test disc; the harder
scenarios (``HARDER``, one point each) move one variable past that at a time (18 objects of 4
types, completable, as the Table I task):

- ``disc18``: every stack inside the held-out disc of radius 0.1 m at (0.5, 0) that training avoids;
- ``tall18``: one object stack of all 18 objects and one or two goal stacks (taller than any stack
  of a 12-object training task);
- ``wide18``: 6..9 object stacks and 6..9 goal stacks;

and, drawn as an independent generator draws them (object and goal stacks drawn independently and
kept when completable, ``generator.draw_completable_task``), harder than the built ones:

- ``drawn18``: the Table I task; ``drawn40``: 40 objects of 4 types; ``drawn18x8``: 18 objects of
  8 types.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from pickgraph.policy.generator import (
    TaskSpec,
    composition,
    draw_completable_task,
    sample_task,
    sample_unfiltered_task,
    stack,
    stack_sites,
)
from pickgraph.policy.scene import Entity, Kind, Scene

TEST = TaskSpec(region="anywhere", objects=(18, 18), types=(4, 4))
"""The Table I task (18 cubes of 4 types anywhere in the workspace): every scenario varies it."""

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
"""The harder scenarios: name -> (description, task, how it is drawn)."""

SCENARIOS = ("table1", "table2", "fig4", "pyramid6", "stack3x3", "stack40", *HARDER)
"""The names :func:`scenario` knows (``pickgraph eval --scenario`` offers these)."""


@dataclass(frozen=True)
class Point:
    label: str
    x: float
    """The swept variable (object count, type count), for plots."""
    draw: Callable[[np.random.Generator], Scene]
    needs_types: int = 1
    """Type slots the model must have for this point."""
    draw_unfiltered: Callable[[np.random.Generator], Scene] | None = None
    """The same variables drawn as a user sets a task up (not filtered to be finishable directly)."""


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    sweep: str
    points: tuple[Point, ...]


def _typed(n_objects: int, n_types: int, slots: int, edge: float, label: str, x: float) -> Point:
    spec = replace(
        TEST, type_slots=max(slots, n_types), types=(n_types, n_types), objects=(n_objects,) * 2, edge=edge
    )
    return Point(
        label,
        x,
        lambda rng: sample_task(spec, rng),
        n_types,
        lambda rng: sample_unfiltered_task(spec, rng),
    )


def _single_type(rng: np.random.Generator, slots: int) -> int:
    return int(rng.integers(slots))


def pyramid_goals(t: int, site: tuple[float, float], edge: float = TEST.edge) -> list[Entity]:
    """A 3-2-1 pyramid of six goals: each upper goal rests on two goals, half an edge apart."""
    goals: list[Entity] = []
    for level, count in enumerate((3, 2, 1)):
        for k in range(count):
            x = site[0] + (k - (count - 1) / 2) * edge
            z = TEST.table_z + edge * (level + 0.5)
            goals.append(Entity(f"g{len(goals)}", "goal", t, (x, site[1], z)))
    return goals


def _stacks_of(
    kind: Kind,
    t: int,
    sizes: list[int],
    sites: list[tuple[float, float]],
    spec: TaskSpec,
    rng: np.random.Generator,
) -> list[Entity]:
    out: list[Entity] = []
    for site, size in zip(sites, sizes, strict=True):
        out += stack(site, [t] * size, kind, len(out), spec, rng)
    return out


def _pyramid6(slots: int, spec: TaskSpec) -> Callable[[np.random.Generator], Scene]:
    def draw(rng: np.random.Generator) -> Scene:
        t = _single_type(rng, slots)
        n_stacks = int(rng.integers(1, 4))
        sites = stack_sites(1 + n_stacks, replace(spec, stack_spacing=4 * spec.edge), rng)
        goals = pyramid_goals(t, sites[0], spec.edge)
        objects = _stacks_of("object", t, composition(6, n_stacks, rng), sites[1:], spec, rng)
        return Scene(tuple(objects), tuple(goals), spec.edge)

    return draw


def _block_stacking(
    n: int, goal_stacks: tuple[int, int], slots: int, spec: TaskSpec
) -> Callable[[np.random.Generator], Scene]:
    spec = replace(spec, type_slots=slots, types=(1, 1), objects=(n, n), goal_stacks=goal_stacks)
    return lambda rng: sample_task(spec, rng)


def _stack3x3(slots: int, spec: TaskSpec) -> Callable[[np.random.Generator], Scene]:
    def draw(rng: np.random.Generator) -> Scene:
        t = _single_type(rng, slots)
        n_stacks = int(rng.integers(1, 4))
        sites = stack_sites(3 + n_stacks, spec, rng)
        goals = _stacks_of("goal", t, [3, 3, 3], sites[:3], spec, rng)
        objects = _stacks_of("object", t, composition(9, n_stacks, rng), sites[3:], spec, rng)
        return Scene(tuple(objects), tuple(goals), spec.edge)

    return draw


def scenario(name: str, type_slots: int, edge: float = TEST.edge) -> Scenario:
    """The scenario ``name`` for a model with ``type_slots`` types, with cubes of ``edge`` metres."""
    spec = replace(TEST, edge=edge)
    if name == "table1":
        points: tuple[Point, ...] = (_typed(18, 4, type_slots, edge, "18 objects, 4 types", 18),)
        return Scenario(name, "Table I: 18 objects of 4 types, object and goal stacks 1-4", "objects", points)
    if name == "table2":
        points = tuple(_typed(18, n, type_slots, edge, f"{n} types", n) for n in range(3, 9))
        return Scenario(name, "Table II: 18 objects of N types, N = 3..8, stacks 1-4", "types", points)
    if name == "fig4":
        points = tuple(_typed(n, 4, type_slots, edge, f"{n} objects", n) for n in range(4, 41, 4))
        return Scenario(name, "Fig. 4: 4 types, 4..40 objects, stacks 1-4", "objects", points)
    if name == "pyramid6":
        points = (Point("6-pyramid", 6, _pyramid6(type_slots, spec)),)
        return Scenario(name, "Table III: one type, six goals in a 3-2-1 pyramid", "objects", points)
    if name == "stack3x3":
        points = (Point("3-block 3-stack", 9, _stack3x3(type_slots, spec)),)
        return Scenario(name, "Table III: one type, three goal stacks of three", "objects", points)
    if name == "stack40":
        points = (Point("40-block stacking", 40, _block_stacking(40, (1, 4), type_slots, spec)),)
        return Scenario(
            name, "Table III: one type, 40 objects, object and goal stacks 1-4", "objects", points
        )
    if name in HARDER:
        return _harder(name, type_slots, edge)
    raise KeyError(f"unknown scenario {name!r}; scenarios are {', '.join(SCENARIOS)}")


def _harder(name: str, type_slots: int, edge: float) -> Scenario:
    description, spec, sampler = HARDER[name]
    spec = replace(spec, type_slots=max(type_slots, spec.types[1]), edge=edge)
    point = Point(description, spec.objects[1], lambda rng: sampler(spec, rng), spec.types[1])
    return Scenario(name, description, "objects", (point,))
