"""Training data: the expert's demonstrations, and their encoding into tensors with targets.

Targets per state (``encode_steps``): with the paper's (IV-D), ``P_y_obj`` is 1 at the expert's
object o* and goal g*, and ``P_y_goal`` is 1 at o* and at every open goal of o*'s type. GNN_goal's
graph marks o* as the only reachable object (the expert's object, not GNN_obj's choice), so the two
networks train independently. With ``targets="good"`` (past the paper) they mark what keeps the task
finishable instead: ``P_y_obj`` is 1 at every object and goal of a good move (valid, and placements
alone can still finish), and ``P_y_goal`` at o* and the goals of o*'s good moves only; the paper's
targets call a valid move into a deadlock right, so the network is never taught to avoid one.
``other_choices`` also gives GNN_goal each other reachable object marked chosen, with that object's
goals.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from pickgraph.policy.features import encode, mark_chosen, reachable_column
from pickgraph.policy.generator import (
    Expert,
    Step,
    TaskSpec,
    demonstrate,
    draw_completable_task,
    sample_task,
)
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Scene
from pickgraph.policy.search import Feasibility


class DataConfig(BaseModel):
    """The synthetic demonstrations (paper V-A)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    demos: int = Field(1000, ge=1, description="training demonstrations (task instances)")
    max_types: int = Field(5, ge=1, description="types per demonstration are drawn from 1..max_types")
    max_objects: int = Field(
        12, ge=1, description="objects per demonstration are drawn from min_objects..max_objects"
    )
    min_objects: int = Field(
        1,
        ge=1,
        description="the fewest objects of a demonstration: small tasks hold few deadlocks to learn from",
    )
    max_stacks: int = Field(
        4, ge=1, description="object stacks and goal stacks are each drawn from 1..max_stacks"
    )
    random_yaw: bool = Field(True, description="rotate cubes about z at random (off: unrotated cubes only)")
    expert: Expert = Field(
        "random",
        description="the demonstrator's choice among good moves: random (the paper), or mobility (a good "
        "move that leaves the most valid moves)",
    )
    tasks: Literal["built", "drawn", "both"] = Field(
        "built",
        description="built: built backwards from a filling order (generator.sample_task); drawn: "
        "independent object and goal stacks kept when completable (draw_completable_task); both: "
        "every other task drawn (training and validation)",
    )
    visits: str | None = Field(
        None,
        description="also train on the states this model's raw decisions reach on the training tasks "
        "while they stay finishable, each with a good move (one DAgger round; past the paper)",
    )
    fresh: bool = Field(
        False,
        description="draw new training demonstrations every epoch (validation stays), so that a long run "
        "cannot fit the same tasks; each epoch then also pays for drawing its demonstrations",
    )
    validation_fraction: float = Field(
        0.1, ge=0.0, lt=1.0, description="validation demonstrations, as a share of --demos"
    )
    validation_objects: int | None = Field(
        None,
        ge=1,
        description="validate on extra demonstrations of exactly this many objects, drawn from the "
        "whole workspace (a generalisation check), instead of a held-out share of the training ones",
    )

    @model_validator(mode="after")
    def _separate_validation(self) -> DataConfig:
        if self.visits is not None and self.validation_objects is None:
            raise ValueError("visits need validation_objects: a held-out share would be visited too")
        if self.fresh and self.validation_objects is None:
            raise ValueError("fresh needs validation_objects: a held-out share would be drawn anew")
        if self.min_objects > self.max_objects:
            raise ValueError(f"min_objects {self.min_objects} is above max_objects {self.max_objects}")
        return self

    def draw(self, spec: TaskSpec, rng: np.random.Generator, k: int) -> Scene:
        """The ``k``-th task of a set, by ``tasks``."""
        drawn = self.tasks == "drawn" or (self.tasks == "both" and k % 2 == 1)
        return draw_completable_task(spec, rng) if drawn else sample_task(spec, rng)

    def task_spec(self, type_slots: int) -> TaskSpec:
        return TaskSpec(
            type_slots=type_slots,
            types=(1, self.max_types),
            objects=(self.min_objects, self.max_objects),
            object_stacks=(1, self.max_stacks),
            goal_stacks=(1, self.max_stacks),
            region="train",
            random_yaw=self.random_yaw,
        )


@dataclass
class Graphs:
    """One GNN's training graphs: padded features [S, M, F], targets, node mask, the nodes'
    weights in the loss and the candidates its decision is taken among [S, M]."""

    x: torch.Tensor
    y: torch.Tensor
    mask: torch.Tensor
    weight: torch.Tensor
    candidates: torch.Tensor

    def __len__(self) -> int:
        return self.x.shape[0]

    def take(self, index: torch.Tensor) -> Graphs:
        return Graphs(*(t[index] for t in vars(self).values()))

    @staticmethod
    def cat(parts: list[Graphs]) -> Graphs:
        return Graphs(*(torch.cat([getattr(p, name) for p in parts]) for name in vars(parts[0])))


@dataclass
class Batchable:
    """Padded tensors of many states: features [S, M, F], targets, node mask and loss weights [S, M]."""

    x_obj: torch.Tensor
    x_goal: torch.Tensor
    y_obj: torch.Tensor
    y_goal: torch.Tensor
    mask: torch.Tensor
    is_object: torch.Tensor
    w_obj: torch.Tensor
    w_goal: torch.Tensor

    def __len__(self) -> int:
        return self.x_obj.shape[0]

    def take(self, index: torch.Tensor) -> Batchable:
        return Batchable(*(t[index] for t in vars(self).values()))

    def obj_graphs(self) -> Graphs:
        return Graphs(self.x_obj, self.y_obj, self.mask, self.w_obj, self.is_object)

    def goal_graphs(self) -> Graphs:
        return Graphs(self.x_goal, self.y_goal, self.mask, self.w_goal, self.mask * (1 - self.is_object))


def same_type_goals(state: TaskState, obj: int) -> list[int]:
    """The paper's GNN_goal targets for ``obj``: the open goals of its type."""
    obj_type = state.layout.object_types[obj]
    return [g for g in state.open_goals() if state.layout.goal_types[g] == obj_type]


Moves = list[tuple[int, int]]


def good_moves_of(steps: list[Step]) -> list[Moves]:
    """Each step's good moves, with one search per run of steps that share a layout (a
    demonstration), so that its memo serves all of them."""
    out: list[Moves] = []
    search: Feasibility | None = None
    for k, step in enumerate(steps):
        if search is None or step.state.layout is not steps[k - 1].state.layout:
            search = Feasibility(step.state.layout)
        out.append(search.good_moves(step.state))
    return out


def good_for_targets(targets: str, steps: list[Step], good: list[Moves] | None) -> list[Moves] | None:
    """The good moves the ``targets`` mark: ``good`` (or searched) for good targets, else none (so a
    caller's known good moves never turn the paper's targets into the good ones)."""
    if targets != "good":
        return None
    return good if good is not None else good_moves_of(steps)


def traps(state: TaskState, good: Moves, obj: int | None = None) -> tuple[set[int], set[int]]:
    """The objects and goals of ``state``'s valid moves into a deadlock: those in a valid move and in
    no good one; with ``obj``, no objects, and the goals of ``obj``'s valid moves that are not good."""
    valid = [(o, g) for o, g in state.moves() if obj is None or o == obj]
    right = [(o, g) for o, g in good if obj is None or o == obj]
    goals = {g for _, g in valid} - {g for _, g in right}
    return (set() if obj is not None else {o for o, _ in valid} - {o for o, _ in right}), goals


def encode_steps(
    steps: list[Step],
    n_types: int,
    targets: str = "paper",
    good: list[Moves] | None = None,
    trap_weight: float = 1.0,
) -> Batchable:
    """The training tensors of demonstration steps, with the ``paper``, ``good`` or ``expert``
    targets (this module's docstring); ``good`` is ``good_moves_of(steps)`` where already known.
    With good targets, the nodes of ``traps`` weigh ``trap_weight`` in the loss, every other 1."""
    size = max(len(s.scene) for s in steps)
    good = good_for_targets(targets, steps, good)
    f = 2 * n_types + 9
    x_obj = np.zeros((len(steps), size, f), np.float32)
    x_goal = np.zeros_like(x_obj)
    y_obj = np.zeros((len(steps), size), np.float32)
    y_goal = np.zeros_like(y_obj)
    mask = np.zeros_like(y_obj)
    is_object = np.zeros_like(y_obj)
    w_obj = np.ones_like(y_obj)
    w_goal = np.ones_like(y_obj)
    for k, step in enumerate(steps):
        n_o, m = step.scene.n_objects, len(step.scene)
        features = encode(step.scene, step.state, n_types)
        x_obj[k, :m] = features
        x_goal[k, :m] = mark_chosen(features, n_o, step.object, n_types)
        mask[k, :m] = 1.0
        is_object[k, :n_o] = 1.0
        if good is not None:
            moves = good[k]
            y_obj[k, [o for o, _ in moves] + [n_o + g for _, g in moves]] = 1.0
            y_goal[k, [step.object, *(n_o + g for o, g in moves if o == step.object)]] = 1.0
            if trap_weight != 1.0:
                trapped_objects, trapped_goals = traps(step.state, moves)
                w_obj[k, [*trapped_objects, *(n_o + g for g in trapped_goals)]] = trap_weight
                w_goal[k, [n_o + g for g in traps(step.state, moves, step.object)[1]]] = trap_weight
            continue
        y_obj[k, [step.object, n_o + step.goal]] = 1.0
        goals = [step.goal] if targets == "expert" else same_type_goals(step.state, step.object)
        y_goal[k, [step.object, *(n_o + g for g in goals)]] = 1.0
    arrays = (x_obj, x_goal, y_obj, y_goal, mask, is_object, w_obj, w_goal)
    return Batchable(*(torch.from_numpy(a) for a in arrays))


def other_choices(
    steps: list[Step],
    data: Batchable,
    n_types: int,
    targets: str = "paper",
    good: list[Moves] | None = None,
    trap_weight: float = 1.0,
) -> Graphs:
    """GNN_goal's graphs for every reachable object but the expert's, each marked chosen in turn,
    with the paper's targets (that object and its open goals of its type) or the good ones (that
    object and its good goals, its ``traps`` weighing ``trap_weight``; objects without a good move
    are left out); ``data`` is ``encode_steps(steps)``, whose features are reused, and ``good``
    ``good_moves_of(steps)``."""
    column = reachable_column(n_types)
    rows: list[tuple[int, int, list[int]]] = []  # (step, object, the goals its targets mark)
    good = good_for_targets(targets, steps, good)
    for k, step in enumerate(steps):
        reachable = data.x_obj[k, : step.scene.n_objects, column].nonzero().flatten().tolist()
        others = [obj for obj in reachable if obj != step.object]
        if good is None:
            rows += [(k, obj, same_type_goals(step.state, obj)) for obj in others]
            continue
        marked = [(k, obj, [g for o, g in good[k] if o == obj]) for obj in others]
        rows += [row for row in marked if row[2]]
    index = torch.tensor([k for k, _, _ in rows], dtype=torch.long)
    x, mask = data.x_obj[index].clone(), data.mask[index]
    y = torch.zeros_like(mask)
    weight = torch.ones_like(mask)
    for row, (k, obj, goals) in enumerate(rows):
        n_o = steps[k].scene.n_objects
        x[row, :n_o] = torch.from_numpy(mark_chosen(data.x_obj[k, :n_o].numpy(), n_o, obj, n_types))
        y[row, [obj, *(n_o + g for g in goals)]] = 1.0
        if trap_weight != 1.0 and good is not None:  # good targets
            weight[row, [n_o + g for g in traps(steps[k].state, good[k], obj)[1]]] = trap_weight
    return Graphs(x, y, mask, weight, mask * (1 - data.is_object[index]))


@torch.no_grad()
def good_pairs(steps: list[Step], size: int, good: list[Moves] | None = None) -> torch.Tensor:
    """[S, size, size] bool: ``[k, o, n_o + g]`` when (o, g) is a good move of step k's state;
    ``good`` is ``good_moves_of(steps)`` where already known."""
    out = torch.zeros((len(steps), size, size), dtype=torch.bool)
    for k, (step, moves) in enumerate(zip(steps, good or good_moves_of(steps), strict=True)):
        for o, g in moves:
            out[k, o, step.scene.n_objects + g] = True
    return out


def make_demonstrations(config: DataConfig, type_slots: int, rng: np.random.Generator) -> list[list[Step]]:
    """The expert's demonstrations, and with ``config.visits`` the model's visits of the same tasks."""
    spec = config.task_spec(type_slots)
    demos = [demonstrate(config.draw(spec, rng, k), rng, config.expert) for k in range(config.demos)]
    if config.visits is None:
        return demos
    return demos + visited_steps(config.visits, [d[0].scene for d in demos], rng)


def visited_steps(model: str, tasks: list[Scene], rng: np.random.Generator) -> list[list[Step]]:
    """DAgger's data (Ross et al., 2011): the states that ``model``'s raw decisions reach on
    ``tasks``, for as long as placements alone can still finish the task, each labelled with a good
    move: the model's own where it is good, else one at random. The expert's demonstrations never
    show the states a policy's own earlier choices lead to; these are exactly those."""
    from pickgraph.policy.evaluation import decide_all, move_indices
    from pickgraph.policy.planner import Planner

    planner = Planner.load(model, guard=False)
    scenes, states = list(tasks), [TaskState.of(t) for t in tasks]
    searches = [Feasibility(s.layout) for s in states]
    visits: list[list[Step]] = [[] for _ in tasks]
    active = list(range(len(tasks)))
    while active:
        still = []
        for k, d in zip(active, decide_all(planner, [scenes[k] for k in active], False), strict=True):
            good = searches[k].good_moves(states[k])
            if not good:  # done, or a valid move walked into a deadlock: the visit ends
                continue
            move = move_indices(scenes[k], d.object.id, d.goal.id) if d.status == "ok" else None
            label = move if move is not None and move in good else good[int(rng.integers(len(good)))]
            visits[k].append(Step(scenes[k], states[k], *label))
            if move is not None and states[k].is_valid(*move):
                scenes[k], states[k] = scenes[k].move(*move), states[k].apply(*move)
                still.append(k)
        active = still
    return [v for v in visits if v]
