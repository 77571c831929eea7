"""Training both GNNs on expert demonstrations with the paper's per-node BCE (IV-D, Eq. 1).

Targets per state: ``P_y_obj`` is 1 at the expert's object o* and goal g*; ``P_y_goal`` is 1 at
o* and at every open goal of o*'s type. GNN_goal is trained on the graph in which o* is the only
reachable object (the expert's object, not GNN_obj's choice), so the two train independently.

Past the paper, ``targets="good"`` marks what keeps the task finishable instead: ``P_y_obj`` is 1
at every object and goal of a good move (valid, and placements alone can still finish), and
``P_y_goal`` at o* and the goals of o*'s good moves only. The paper's targets call a valid move
into a deadlock right, so the network is never taught to avoid one.

GNN_goal is a classifier conditioned on the chosen object, and every error left in the 8-type model
``pg-205a0a8e434e`` was GNN_goal choosing an open goal of another type (41 of 5400 decisions on 300
tasks of 18 objects, ``benchmarks/decision_errors.py``). The paper trains it on the expert's object
only; ``goal_choices="every"`` also shows it each other reachable object marked chosen, with that
object's open goals of its type: 1.6 to 1.7 times the graphs from the same demonstrations. Two such
rounds of GNN_goal alone (``networks="goal"``) left 4 such errors of 5400.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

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
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy, initial_weights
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
        description="the fewest objects of a demonstration: small tasks hold almost no deadlocks to learn "
        "from (on 1..24, tasks of at most 12 objects give a quarter of the states)",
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
        description="draw new training demonstrations every epoch (validation stays): demonstrations "
        "cost ~5 ms each, an epoch ~15 ms a state with its validation, and a run that saw the same 700 tasks "
        "nine times fitted them while its validation fell",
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


class TrainConfig(BaseModel):
    """Everything that decides a training run; written into the model card."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: PolicyConfig = PolicyConfig()
    data: DataConfig = DataConfig()
    seed: int = Field(0, description="seed of the demonstrations and of the initial weights")
    epochs: int = Field(200, ge=1, description="upper bound on epochs")
    min_epochs: int = Field(80, ge=0, description="no early stop before this (type matching 'clicks' late)")
    patience: int = Field(30, ge=1, description="epochs without a better validation accuracy before stopping")
    batch_size: int = Field(64, ge=1, description="states per optimiser step")
    learning_rate: float = Field(1e-3, gt=0, description="Adam learning rate")
    threads: int = Field(1, ge=1, description="torch and BLAS threads")
    init: str | None = Field(
        None, description="start from this model's weights (the same architecture, or one it widens)"
    )
    targets: Literal["paper", "good", "expert"] = Field(
        "paper",
        description="paper: the expert's move and every open goal of its type (IV-D); good: every "
        "good move, and only the goals that keep the task finishable; expert: the expert's move alone, "
        "for both GNNs (past the paper)",
    )
    networks: Literal["both", "goal"] = Field(
        "both", description="which GNNs are trained (goal: GNN_goal alone; GNN_obj keeps its weights)"
    )
    goal_choices: Literal["expert", "every"] = Field(
        "expert",
        description="GNN_goal's training graphs per state: the expert's object marked chosen (the "
        "paper), or one graph for every reachable object marked in turn (with good targets: every "
        "object that has a good move)",
    )
    select: Literal["valid", "good", "done"] = Field(
        "valid",
        description="which validation score keeps an epoch: valid (the cascade's move is valid: the "
        "paper's accuracy with replay), good (valid, and placements alone can still finish: strict "
        "accuracy), or done (the share of validation tasks the raw policy completes, ties broken by "
        "good; for a policy meant to avoid deadlocks)",
    )
    trap_weight: float = Field(
        1.0,
        gt=0,
        description="weight of a trap's nodes in the loss, a valid move into a deadlock (an object "
        "whose valid moves are all bad; for GNN_goal a valid goal of the chosen object that is bad), "
        "against 1 for every other node: 1 is the paper's loss; needs targets 'good'",
    )
    loss: Literal["bce", "bce+list"] = Field(
        "bce",
        description="bce: the paper's per-node BCE (Eq. 1); bce+list: plus the cross-entropy of a "
        "softmax over the candidates (objects for GNN_obj, goals for GNN_goal) against the targets "
        "among them, the ranking the cascade's argmax reads",
    )
    keep: Literal["best", "last"] = Field(
        "best",
        description="which weights the run writes: best (the epoch, or the --init start, with the best "
        "validation score) or last (the last epoch's, whatever its score: an ingredient of a model "
        "soup, see pickgraph average)",
    )
    later_ties: bool = Field(
        False,
        description="keep the latest of equally good epochs: where validation saturates at once (one "
        "type, few objects) the first best epoch is an untrained network",
    )

    @model_validator(mode="after")
    def _coherent(self) -> TrainConfig:
        if self.goal_choices == "every" and self.targets == "expert":
            raise ValueError("goal_choices 'every' needs targets 'paper' or 'good' (each object's goals)")
        if self.trap_weight != 1.0 and self.targets != "good":
            raise ValueError("trap_weight needs targets 'good': the paper's targets mark traps as right")
        if self.networks == "goal" and self.init is None:
            raise ValueError("networks 'goal' trains GNN_goal alone: GNN_obj's weights must come from --init")
        return self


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


def _same_type_goals(state: TaskState, obj: int) -> list[int]:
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


def _good_for(targets: str, steps: list[Step], good: list[Moves] | None) -> list[Moves] | None:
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
    targets (the module's docstring); ``good`` is ``good_moves_of(steps)`` where already known.
    With good targets, the nodes of ``traps`` weigh ``trap_weight`` in the loss, every other 1."""
    size = max(len(s.scene) for s in steps)
    good = _good_for(targets, steps, good)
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
        goals = [step.goal] if targets == "expert" else _same_type_goals(step.state, step.object)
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
    good = _good_for(targets, steps, good)
    for k, step in enumerate(steps):
        reachable = data.x_obj[k, : step.scene.n_objects, column].nonzero().flatten().tolist()
        others = [obj for obj in reachable if obj != step.object]
        if good is None:
            rows += [(k, obj, _same_type_goals(step.state, obj)) for obj in others]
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


def node_bce(
    logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. 1: the mean over each graph's M real nodes of the BCE, averaged over the batch; with
    ``weight`` [S, M] each node's BCE weighed (the mean still over M)."""
    loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    if weight is not None:
        loss = loss * weight
    return ((loss * mask).sum(1) / mask.sum(1)).mean()


def listwise_ce(logits: torch.Tensor, target: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """The cross-entropy of a softmax over each graph's candidates [S, M] against its targets among
    them, spread evenly; graphs without a target among their candidates are left out. It scores the
    ranking the cascade's argmax reads, where the BCE scores each node alone."""
    right = target * candidates
    count = right.sum(1)
    rows = count > 0
    if not rows.any():
        return logits.sum() * 0.0
    logp = torch.log_softmax(logits.masked_fill(candidates <= 0, float("-inf")), dim=1)
    logp = torch.where(candidates > 0, logp, torch.zeros_like(logp))
    return -((right * logp).sum(1)[rows] / count[rows]).mean()


def masked_argmax(logits: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    return logits.masked_fill(allowed <= 0, float("-inf")).argmax(dim=1)


@torch.no_grad()
def good_pairs(steps: list[Step], size: int, good: list[Moves] | None = None) -> torch.Tensor:
    """[S, size, size] bool: ``[k, o, n_o + g]`` when (o, g) is a good move of step k's state;
    ``good`` is ``good_moves_of(steps)`` where already known."""
    out = torch.zeros((len(steps), size, size), dtype=torch.bool)
    for k, (step, moves) in enumerate(zip(steps, good or good_moves_of(steps), strict=True)):
        for o, g in moves:
            out[k, o, step.scene.n_objects + g] = True
    return out


def raw_completion(policy: TwoGNNPolicy, tasks: list[Scene]) -> float:
    """The share of ``tasks`` the policy's raw decisions complete (``evaluation.play``)."""
    from pickgraph.policy.evaluation import play
    from pickgraph.policy.planner import Planner

    planner = Planner(policy, {"model_id": "in-training", "config": policy.config.model_dump()}, guard=False)
    completed = play(planner, tasks, guard=False).completed
    return sum(completed) / len(completed)


@torch.no_grad()
def decision_accuracy(
    policy: TwoGNNPolicy, data: Batchable, n_types: int, good: torch.Tensor | None = None
) -> float:
    """Share of states where the cascade's (o*, g*) is a valid move (both reachable, same type), or
    with ``good`` (``good_pairs`` of the same states) a good one."""
    if len(data) == 0:
        return float("nan")
    obj_logits = policy.gnn_obj(data.x_obj, data.mask)
    o_star = masked_argmax(obj_logits, data.is_object)
    # features.mark_chosen, batched on tensors: o* is the only reachable object for GNN_goal
    x_goal = data.x_obj.clone()
    col = reachable_column(n_types)
    rows = torch.arange(len(data))
    x_goal[:, :, col] *= 1 - data.is_object
    x_goal[rows, o_star, col] = 1.0
    goal_logits = policy.gnn_goal(x_goal, data.mask)
    g_star = masked_argmax(goal_logits, data.mask * (1 - data.is_object))
    if good is not None:
        return float(good[rows, o_star, g_star].float().mean())
    reach = data.x_obj[:, :, col]
    obj_type = data.x_obj[rows, o_star, :n_types].argmax(1)
    goal_type = data.x_obj[rows, g_star, n_types : 2 * n_types].argmax(1)
    valid = (reach[rows, o_star] > 0) & (reach[rows, g_star] > 0) & (obj_type == goal_type)
    return float(valid.float().mean())


Part = tuple[str, torch.nn.Module, Graphs]


def _epoch(
    groups: list[list[Part]], optimiser: torch.optim.Optimizer, batch_size: int, listwise: bool = False
) -> dict[str, float]:
    """One pass over each group of (name, network, graphs) whose graphs share their rows: a batch
    sums the group's losses for one optimiser step (the networks' parameters are disjoint, so that
    is the same as a step per network). Returns each network's mean loss."""
    means: dict[str, float] = {}
    for group in groups:
        rows = len(group[0][2])
        order = torch.randperm(rows)
        sums = dict.fromkeys((name for name, _, _ in group), 0.0)
        for start in range(0, rows, batch_size):
            index = order[start : start + batch_size]
            total = torch.zeros(())
            for name, network, graphs in group:
                batch = graphs.take(index)
                logits = network(batch.x, batch.mask)
                loss = node_bce(logits, batch.y, batch.mask, batch.weight)
                if listwise:
                    loss = loss + listwise_ce(logits, batch.y, batch.candidates)
                total = total + loss
                sums[name] += loss.item() * len(index)
            optimiser.zero_grad()
            total.backward()
            optimiser.step()
        means.update({name: value / rows for name, value in sums.items()})
    return means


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


def _training_groups(
    config: TrainConfig, policy: TwoGNNPolicy, steps: list[Step]
) -> tuple[list[list[Part]], Batchable, list[Moves] | None, Graphs]:
    """What :func:`_epoch` trains on from ``steps``: the groups of (name, network, graphs), the
    encoded states, their good moves (with good targets) and GNN_goal's graphs."""
    n_types = config.policy.n_types
    # The searches for good moves run once per state: targets, other choices and scores share them.
    good = _good_for(config.targets, steps, None)
    data = encode_steps(steps, n_types, config.targets, good, config.trap_weight)
    goal_graphs = data.goal_graphs()
    if config.goal_choices == "every":
        others = other_choices(steps, data, n_types, config.targets, good, config.trap_weight)
        goal_graphs = Graphs.cat([goal_graphs, others])
    obj_part = ("obj", policy.gnn_obj, data.obj_graphs())
    goal_part = ("goal", policy.gnn_goal, goal_graphs)
    if config.networks == "goal":
        groups = [[goal_part]]
    elif config.goal_choices == "every":
        groups = [[obj_part], [goal_part]]
    else:  # the paper's: one batch of states trains both
        groups = [[obj_part, goal_part]]
    return groups, data, good, goal_graphs


@dataclass
class EpochReport:
    epoch: int
    loss_obj: float
    loss_goal: float
    validation_accuracy: float
    best_accuracy: float
    seconds: float


def train(
    config: TrainConfig,
    on_epoch: Callable[[EpochReport], None] | None = None,
    on_best: Callable[[TwoGNNPolicy, dict[str, Any]], None] | None = None,
    initial: TwoGNNPolicy | None = None,
) -> tuple[TwoGNNPolicy, dict[str, Any]]:
    """Train both GNNs; returns the policy with the best validation accuracy and a history.

    Runs on the threads the caller configured: the entry points call
    ``pickgraph.policy.threads.configure_threads(config.threads)`` (which also flushes denormals,
    without which some epochs ran ~20x slower); a library function leaves process-wide state alone.
    """
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    n_types = config.policy.n_types
    demos = make_demonstrations(config.data, n_types, rng)
    n_val = math.ceil(config.data.demos * config.data.validation_fraction)
    if config.data.validation_objects is None:
        train_steps = [s for d in demos[n_val:] for s in d]
        val_demos = demos[:n_val]
    else:
        n = config.data.validation_objects
        spec = replace(config.data.task_spec(n_types), objects=(n, n), region="anywhere")
        train_steps = [s for d in demos for s in d]
        data = config.data
        val_demos = [demonstrate(data.draw(spec, rng, k), rng, data.expert) for k in range(n_val)]
    val_steps = [s for d in val_demos for s in d]
    val_wants_good = config.targets == "good" or config.select != "valid"
    val_good = good_moves_of(val_steps) if val_steps and val_wants_good else None
    val_data = encode_steps(val_steps, n_types, config.targets, val_good) if val_steps else None

    policy = TwoGNNPolicy(config.policy)
    if initial is not None:
        policy.load_state_dict(initial.state_dict())
    elif config.init is not None:
        from pickgraph.policy import checkpoint

        start = checkpoint.load(config.init)
        policy.load_state_dict(initial_weights(start.policy, config.policy))
    optimiser = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
    groups, train_data, train_good, goal_graphs = _training_groups(config, policy, train_steps)
    if val_data is not None:
        scored, scored_steps, scored_good = val_data, val_steps, val_good
    else:
        scored, scored_steps, scored_good = train_data, train_steps, train_good
    good = good_pairs(scored_steps, scored.x_obj.shape[1], scored_good) if config.select != "valid" else None

    def score(policy: TwoGNNPolicy) -> float:
        policy.eval()
        accuracy = decision_accuracy(policy, scored, n_types, good)
        if config.select != "done":
            return accuracy
        return raw_completion(policy, [d[0].scene for d in val_demos]) + accuracy / 1000

    best_acc, best_epoch, best_state, start_acc = -1.0, 0, None, None
    if initial is not None or config.init is not None:  # fine-tuning must not end worse than it began
        best_acc = start_acc = score(policy)
        best_state = {k: v.clone() for k, v in policy.state_dict().items()}
    history: list[dict[str, float]] = []
    started = time.perf_counter()
    for epoch in range(1, config.epochs + 1):
        t0 = time.perf_counter()
        if config.data.fresh and epoch > 1:
            fresh = [s for d in make_demonstrations(config.data, n_types, rng) for s in d]
            groups, train_data, _, goal_graphs = _training_groups(config, policy, fresh)
        policy.train()
        losses = _epoch(groups, optimiser, config.batch_size, config.loss == "bce+list")
        acc = score(policy)
        if acc > best_acc or (config.later_ties and acc == best_acc):
            best_acc, best_epoch = acc, epoch
            best_state = {k: v.clone() for k, v in policy.state_dict().items()}
        report = EpochReport(
            epoch,
            losses.get("obj", math.nan),
            losses.get("goal", math.nan),
            acc,
            best_acc,
            time.perf_counter() - t0,
        )
        history.append(vars(report).copy())
        if on_epoch:
            on_epoch(report)
        if epoch == best_epoch and on_best:
            on_best(policy, {"epoch": epoch, "validation_accuracy": acc})
        if epoch >= config.min_epochs and epoch - best_epoch >= config.patience:
            break
    if config.keep == "last":
        best_epoch, best_acc = len(history), history[-1]["validation_accuracy"]
    else:
        assert best_state is not None
        policy.load_state_dict(best_state)
    policy.eval()
    summary = {
        "epochs_run": len(history),
        "best_epoch": best_epoch,
        "validation_accuracy": best_acc,
        "start_validation_accuracy": start_acc,
        "train_states": len(train_data),
        "goal_graphs": len(goal_graphs),
        "validation_states": len(val_data) if val_data is not None else 0,
        "seconds": round(time.perf_counter() - started, 1),
        "history": history,
    }
    return policy, summary
