"""Synthetic tasks and expert demonstrations (paper V-A).

A task is drawn with every variable the paper names (types, objects per type, object stacks,
goal stacks, positions, table height) and is completable by construction: the generator first
draws the goal stacks and a random order in which they can be filled (bottom up), then deals that
sequence of types onto the object stacks so that each stack is emptied top down in the same
order. Every completable scene can arise this way (it has at least one such completion), while
independent draws of object and goal stacks are rarely completable (~12-20 % at 18 objects and
4 types, ~1 % with 8 types).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Entity, Kind, Scene
from pickgraph.policy.search import Feasibility
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.world import (
    CUBE_EDGE_M,
    TABLE_Z_M,
    TEST_DISC_CENTRE_M,
    TEST_DISC_RADIUS_M,
    WORKSPACE_X_M,
    WORKSPACE_Y_M,
)

Region = Literal["train", "anywhere", "disc"]
Expert = Literal["random", "mobility"]
"""How the demonstrator chooses among the good moves: ``random`` (the paper's expert), or
``mobility``: a good move that leaves the most valid moves (ties at random).
Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)"."""


@dataclass(frozen=True)
class TaskSpec:
    """The variables of a task instance; ranges are inclusive."""

    type_slots: int = 5
    """Type ids are drawn from ``range(type_slots)`` (the model's N)."""
    types: tuple[int, int] = (1, 5)
    """How many distinct types a task has (of the ``type_slots``)."""
    objects: tuple[int, int] = (1, 12)
    """Cubes in the task; there are as many goals."""
    object_stacks: tuple[int, int] = (1, 4)
    """Stacks the cubes stand in at the start."""
    goal_stacks: tuple[int, int] = (1, 4)
    """Stacks the goals form."""
    region: Region = "train"
    """``train`` keeps out of the test disc; ``anywhere`` uses the whole workspace; ``disc`` only it."""
    table_z: float = TABLE_Z_M
    """Height of the table top (metres): the bottom of every stack."""
    random_yaw: bool = True
    """Rotate each cube about z at random (off: every cube unrotated)."""
    stack_spacing: float = 0.05
    """Smallest distance between two stack centres (room for the gripper's fingers), at least 2.5
    edges for larger cubes."""
    edge: float = CUBE_EDGE_M
    """The cube edge (metres)."""
    max_stack: int | None = None
    """The most cubes one stack (of objects or goals) holds; None: no limit, as in the paper. A robot
    cell's reach sets it (``CellDescription.max_stack_cubes``)."""

    def __post_init__(self) -> None:
        if self.max_stack is not None and self.max_stack < 1:
            raise ValueError(f"max_stack must be at least 1, got {self.max_stack}")

    def stack_split(self, total: int, stacks: tuple[int, int], rng: np.random.Generator) -> list[int]:
        """Stack sizes for ``total`` cubes: a number of stacks from ``stacks`` (raised as far as
        ``max_stack`` needs), then a uniform split within the cap. Where the cap does not bind, the
        draws are the paper's (the same numbers from the same generator state)."""
        low, high = stacks[0], min(stacks[1], total)
        if self.max_stack is None:
            return composition(total, int(rng.integers(low, high + 1)), rng)
        low = max(low, -(-total // self.max_stack))
        if low > high:
            raise ValueError(f"{total} cubes do not fit in {stacks[1]} stacks of at most {self.max_stack}")
        parts = int(rng.integers(low, high + 1))
        for _ in range(100):  # rejection: where the cap is loose, the draw is the uncapped one
            sizes = composition(total, parts, rng)
            if max(sizes) <= self.max_stack:
                return sizes
        return capped_composition(total, parts, self.max_stack, rng)

    @property
    def spacing(self) -> float:
        return max(self.stack_spacing, 2.5 * self.edge)


@dataclass(frozen=True)
class Step:
    """One state-action pair of a demonstration."""

    scene: Scene
    state: TaskState
    object: int
    goal: int


def composition(total: int, parts: int, rng: np.random.Generator) -> list[int]:
    """A uniformly random split of ``total`` into ``parts`` positive sizes."""
    cuts = rng.choice(np.arange(1, total), size=parts - 1, replace=False) if parts > 1 else np.zeros(0)
    edges: list[int] = [0, *np.sort(cuts).astype(int).tolist(), total]
    return [int(b - a) for a, b in itertools.pairwise(edges)]


def capped_composition(total: int, parts: int, cap: int, rng: np.random.Generator) -> list[int]:
    """A uniformly random split of ``total`` into ``parts`` sizes in ``1..cap``: each size is drawn
    in turn, weighted by how many splits of the rest it leaves (counted once, by recursion)."""

    @functools.cache
    def splits(rest: int, k: int) -> int:
        if k == 0:
            return int(rest == 0)
        return sum(splits(rest - size, k - 1) for size in range(1, min(cap, rest) + 1))

    if not splits(total, parts):
        raise ValueError(f"{total} cubes cannot be split into {parts} stacks of at most {cap}")
    sizes: list[int] = []
    for k in range(parts, 0, -1):
        options = list(range(1, min(cap, total) + 1))
        weights = np.array([splits(total - size, k - 1) for size in options], dtype=float)
        size = options[int(rng.choice(len(options), p=weights / weights.sum()))]
        sizes.append(size)
        total -= size
    return sizes


def _in_region(x: float, y: float, region: Region) -> bool:
    in_disc = math.dist((x, y), TEST_DISC_CENTRE_M) < TEST_DISC_RADIUS_M
    return {"train": not in_disc, "anywhere": True, "disc": in_disc}[region]


def stack_sites(count: int, spec: TaskSpec, rng: np.random.Generator) -> list[tuple[float, float]]:
    """``count`` stack centres in the spec's region, pairwise at least ``stack_spacing`` apart."""
    margin = spec.edge / 2
    sites: list[tuple[float, float]] = []
    for _ in range(10_000):
        if len(sites) == count:
            return sites
        x = rng.uniform(WORKSPACE_X_M[0] + margin, WORKSPACE_X_M[1] - margin)
        y = rng.uniform(WORKSPACE_Y_M[0] + margin, WORKSPACE_Y_M[1] - margin)
        if _in_region(x, y, spec.region) and all(math.dist((x, y), s) >= spec.spacing for s in sites):
            sites.append((x, y))
    raise ValueError(f"cannot place {count} stacks {spec.spacing} m apart in region {spec.region!r}")


def _yaw_quaternion(rng: np.random.Generator, random_yaw: bool) -> tuple[float, float, float, float]:
    return yaw_quaternion(rng.uniform(0.0, 2.0 * math.pi) if random_yaw else 0.0)


def stack(
    site: tuple[float, float],
    types: list[int],
    kind: Kind,
    first_id: int,
    spec: TaskSpec,
    rng: np.random.Generator,
) -> list[Entity]:
    """Cubes of ``types``, bottom up on one site, with ids ``o<n>`` or ``g<n>`` from ``first_id``."""
    return [
        Entity(
            id=f"{kind[0]}{first_id + level}",
            kind=kind,
            type=t,
            position=(site[0], site[1], spec.table_z + spec.edge * (level + 0.5)),
            orientation=_yaw_quaternion(rng, spec.random_yaw),
        )
        for level, t in enumerate(types)
    ]


def _type_bag(spec: TaskSpec, rng: np.random.Generator, n_objects: int | None) -> tuple[int, list[int]]:
    """The number of objects and their types (a multiset, in no order)."""
    n = n_objects if n_objects is not None else int(rng.integers(spec.objects[0], spec.objects[1] + 1))
    n_types = int(rng.integers(spec.types[0], min(spec.types[1], n, spec.type_slots) + 1))
    type_ids = rng.choice(spec.type_slots, size=n_types, replace=False)
    counts = composition(n, n_types, rng)
    return n, [int(t) for t, c in zip(type_ids, counts, strict=True) for _ in range(c)]


def _lay_out(
    goal_columns: list[list[int]], object_columns: list[list[int]], spec: TaskSpec, rng: np.random.Generator
) -> Scene:
    """Goal and object stacks (types bottom up) on sites drawn from ``spec``."""
    sites = stack_sites(len(goal_columns) + len(object_columns), spec, rng)
    goals: list[Entity] = []
    for site, column in zip(sites, goal_columns, strict=False):
        goals += stack(site, column, "goal", len(goals), spec, rng)
    objects: list[Entity] = []
    for site, column in zip(sites[len(goal_columns) :], object_columns, strict=True):
        objects += stack(site, column, "object", len(objects), spec, rng)
    return Scene(tuple(objects), tuple(goals), spec.edge)


def sample_task(spec: TaskSpec, rng: np.random.Generator, n_objects: int | None = None) -> Scene:
    """A completable task drawn from ``spec`` (``n_objects`` overrides the spec's range)."""
    n, type_bag = _type_bag(spec, rng, n_objects)

    goal_sizes = spec.stack_split(n, spec.goal_stacks, rng)
    object_sizes = spec.stack_split(n, spec.object_stacks, rng)
    goal_types = [int(t) for t in rng.permutation(type_bag)]
    goal_columns, start = [], 0
    for size in goal_sizes:
        goal_columns.append(goal_types[start : start + size])
        start += size

    # A random bottom-up filling order of the goal stacks, i.e. the types in the order of the moves.
    levels = [0] * len(goal_columns)
    order: list[int] = []
    for s in rng.permutation([s for s, size in enumerate(goal_sizes) for _ in range(size)]):
        order.append(goal_columns[s][levels[s]])
        levels[s] += 1
    # Deal the moves onto the object stacks; each stack is emptied top down, so it is built bottom up
    # from its last move to its first.
    object_columns: list[list[int]] = [[] for _ in object_sizes]
    for move, s in enumerate(
        rng.permutation([s for s, size in enumerate(object_sizes) for _ in range(size)])
    ):
        object_columns[s].append(order[move])
    object_columns = [column[::-1] for column in object_columns]

    return _lay_out(goal_columns, object_columns, spec, rng)


def sample_unfiltered_task(
    spec: TaskSpec, rng: np.random.Generator, n_objects: int | None = None, spare: int = 0
) -> Scene:
    """A task as a user sets one up: object stacks, goal stacks and types drawn independently.

    Unlike ``sample_task`` the draw is not filtered: most large draws cannot be finished by direct
    moves alone (at 12 cubes of 4 types, three in four), and need set-asides. ``spare`` objects
    have no goal (the goal configuration uses the others).
    """
    n, type_bag = _type_bag(spec, rng, n_objects)
    if not 0 <= spare < n:
        raise ValueError(f"a task of {n} objects can have 0..{n - 1} spare objects, not {spare}")
    columns = []
    for kind_stacks, count in ((spec.goal_stacks, n - spare), (spec.object_stacks, n)):
        sizes = spec.stack_split(count, kind_stacks, rng)
        types = [int(t) for t in rng.permutation(type_bag)[:count]]
        starts = np.cumsum([0, *sizes])
        columns.append([types[a:b] for a, b in itertools.pairwise(starts.tolist())])
    goal_columns, object_columns = columns
    return _lay_out(goal_columns, object_columns, spec, rng)


def draw_completable_task(
    spec: TaskSpec, rng: np.random.Generator, n_objects: int | None = None, tries: int = 1_000_000
) -> Scene:
    """A task drawn as ``sample_unfiltered_task`` draws one, kept only when placements alone can
    finish it (rejection sampling; the object count is drawn once, so it stays uniform).

    This is the distribution of any generator that draws object and goal stacks independently and
    filters them (few draws are kept: the module's docstring), and it is harder than
    ``sample_task``'s: fewer of its tasks leave room for a wrong order.
    Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".
    """
    n = n_objects if n_objects is not None else int(rng.integers(spec.objects[0], spec.objects[1] + 1))
    for _ in range(tries):
        scene = sample_unfiltered_task(spec, rng, n)
        state = TaskState.of(scene)
        if Feasibility(state.layout).completable(state):
            return scene
    raise ValueError(f"no completable task of {n} objects in {tries} draws from {spec}")


def demonstrate(scene: Scene, rng: np.random.Generator, expert: Expert = "random") -> list[Step]:
    """The expert's demonstration: at each step, a valid move that keeps the task completable,
    chosen among those as ``expert`` says (``Expert``)."""
    state = TaskState.of(scene)
    search = Feasibility(state.layout)
    if not search.completable(state):
        raise ValueError("the task cannot be completed")
    steps: list[Step] = []
    while not state.done:
        good = search.good_moves(state)
        if expert == "mobility":
            left = [len(state.apply(o, g).moves()) for o, g in good]
            most = max(left)
            good = [move for move, n in zip(good, left, strict=True) if n == most]
        obj, goal = good[int(rng.integers(len(good)))]
        steps.append(Step(scene, state, obj, goal))
        scene, state = scene.move(obj, goal), state.apply(obj, goal)
    return steps
