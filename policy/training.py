"""Training both GNNs on expert demonstrations with the paper's per-node BCE (IV-D, Eq. 1).

``train`` runs one ``TrainConfig``: the demonstrations (``policy.training_data``) split into
training and validation, the initial weights, the epochs with early stopping, the selection of the
weights kept, and a summary. The choices past the paper (good targets, GNN_goal shown every
reachable object, trap weights, the listwise loss, DAgger's visits) are ``TrainConfig`` and
``DataConfig`` fields. Measurements behind them: docs/results.md, "Policy notes moved from
docstrings (issue 23)".
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from pickgraph.policy.features import reachable_column
from pickgraph.policy.generator import Step, demonstrate
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy, initial_weights
from pickgraph.policy.scene import Scene
from pickgraph.policy.training_data import (
    Batchable,
    DataConfig,
    Graphs,
    Moves,
    encode_steps,
    good_for_targets,
    good_moves_of,
    good_pairs,
    make_demonstrations,
    other_choices,
)


class TrainConfig(BaseModel):
    """Everything that decides a training run; written into the model card. The one place for the
    training defaults: read them with ``TrainConfig.default`` (or ``model_fields``)."""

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

    @classmethod
    def default(cls, field: str) -> Any:
        """The default of ``field``, dotted for a field of the policy or the data (``"epochs"``,
        ``"policy.layers"``, ``"data.demos"``); AttributeError for a name no config has."""
        return functools.reduce(getattr, field.split("."), cls())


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


def _training_groups(
    config: TrainConfig, policy: TwoGNNPolicy, steps: list[Step]
) -> tuple[list[list[Part]], Batchable, list[Moves] | None, Graphs]:
    """What :func:`_epoch` trains on from ``steps``: the groups of (name, network, graphs), the
    encoded states, their good moves (with good targets) and GNN_goal's graphs."""
    n_types = config.policy.n_types
    # The searches for good moves run once per state: targets, other choices and scores share them.
    good = good_for_targets(config.targets, steps, None)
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


@dataclass
class _Split:
    """A run's demonstrations: the steps it trains on, and the validation demonstrations."""

    train_steps: list[Step]
    validation_demos: list[list[Step]]

    @property
    def validation_steps(self) -> list[Step]:
        return [s for d in self.validation_demos for s in d]


def _split(config: TrainConfig, rng: np.random.Generator) -> _Split:
    """The demonstrations, with a held-out share for validation, or (``validation_objects``) all of
    them for training and extra ones of that many objects drawn from the whole workspace."""
    n_types = config.policy.n_types
    demos = make_demonstrations(config.data, n_types, rng)
    n_val = math.ceil(config.data.demos * config.data.validation_fraction)
    if config.data.validation_objects is None:
        return _Split([s for d in demos[n_val:] for s in d], demos[:n_val])
    n = config.data.validation_objects
    spec = replace(config.data.task_spec(n_types), objects=(n, n), region="anywhere")
    data = config.data
    validation = [demonstrate(data.draw(spec, rng, k), rng, data.expert) for k in range(n_val)]
    return _Split([s for d in demos for s in d], validation)


def _initial_policy(config: TrainConfig, initial: TwoGNNPolicy | None) -> TwoGNNPolicy:
    """A fresh policy, with ``initial``'s weights or those of the ``config.init`` model when given."""
    policy = TwoGNNPolicy(config.policy)
    if initial is not None:
        policy.load_state_dict(initial.state_dict())
    elif config.init is not None:
        from pickgraph.policy import checkpoint

        start = checkpoint.load(config.init)
        policy.load_state_dict(initial_weights(start.policy, config.policy))
    return policy


@dataclass
class _Validation:
    """How a run scores its weights (``config.select``): the decision accuracy on ``data`` (the
    validation states, else the training ones), with ``good`` its good pairs where the score asks
    for good moves; ``done`` adds the raw completion of ``tasks`` in front of it."""

    config: TrainConfig
    data: Batchable
    good: torch.Tensor | None
    tasks: list[Scene]

    def score(self, policy: TwoGNNPolicy) -> float:
        policy.eval()
        accuracy = decision_accuracy(policy, self.data, self.config.policy.n_types, self.good)
        if self.config.select != "done":
            return accuracy
        return raw_completion(policy, self.tasks) + accuracy / 1000


@dataclass
class _Best:
    """The best-scoring weights so far: score, epoch (0: the start) and a copy of the weights."""

    accuracy: float = -1.0
    epoch: int = 0
    weights: dict[str, torch.Tensor] | None = None

    def keep(self, policy: TwoGNNPolicy, accuracy: float, epoch: int) -> None:
        self.accuracy, self.epoch = accuracy, epoch
        self.weights = {k: v.clone() for k, v in policy.state_dict().items()}


@dataclass
class _Training:
    """What the epochs train on (``_training_groups``); replaced each epoch with fresh data."""

    groups: list[list[Part]]
    data: Batchable
    goal_graphs: Graphs


def _validation(
    config: TrainConfig, data: Batchable, steps: list[Step], good: list[Moves] | None, split: _Split
) -> _Validation:
    """The scoring of a run on ``data`` (encoded ``steps``, whose good moves ``good`` are where known)."""
    pairs = good_pairs(steps, data.x_obj.shape[1], good) if config.select != "valid" else None
    return _Validation(config, data, pairs, [d[0].scene for d in split.validation_demos])


def _select(config: TrainConfig, policy: TwoGNNPolicy, best: _Best, history: list[dict[str, float]]) -> None:
    """The weights a run ends with, in eval mode: the best-scoring ones into ``policy``, or with
    ``keep="last"`` the last epoch's kept (``best`` then names that epoch and its score)."""
    if config.keep == "last":
        best.epoch, best.accuracy = len(history), history[-1]["validation_accuracy"]
    else:
        assert best.weights is not None
        policy.load_state_dict(best.weights)
    policy.eval()


def _run_epochs(
    config: TrainConfig,
    policy: TwoGNNPolicy,
    training: _Training,
    validation: _Validation,
    best: _Best,
    rng: np.random.Generator,
    on_epoch: Callable[[EpochReport], None] | None,
    on_best: Callable[[TwoGNNPolicy, dict[str, Any]], None] | None,
) -> list[dict[str, float]]:
    """The epochs, each scored, until ``config.epochs`` or early stopping (``patience`` epochs
    without a better score, not before ``min_epochs``); ``best`` and ``training`` are updated in
    place. Returns the history, one ``EpochReport`` a row."""
    optimiser = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
    history: list[dict[str, float]] = []
    for epoch in range(1, config.epochs + 1):
        t0 = time.perf_counter()
        if config.data.fresh and epoch > 1:
            fresh = [s for d in make_demonstrations(config.data, config.policy.n_types, rng) for s in d]
            groups, data, _, goal_graphs = _training_groups(config, policy, fresh)
            training.groups, training.data, training.goal_graphs = groups, data, goal_graphs
        policy.train()
        losses = _epoch(training.groups, optimiser, config.batch_size, config.loss == "bce+list")
        accuracy = validation.score(policy)
        if accuracy > best.accuracy or (config.later_ties and accuracy == best.accuracy):
            best.keep(policy, accuracy, epoch)
        report = EpochReport(
            epoch,
            losses.get("obj", math.nan),
            losses.get("goal", math.nan),
            accuracy,
            best.accuracy,
            time.perf_counter() - t0,
        )
        history.append(vars(report).copy())
        if on_epoch:
            on_epoch(report)
        if epoch == best.epoch and on_best:
            on_best(policy, {"epoch": epoch, "validation_accuracy": accuracy})
        if epoch >= config.min_epochs and epoch - best.epoch >= config.patience:
            break
    return history


def train(
    config: TrainConfig,
    on_epoch: Callable[[EpochReport], None] | None = None,
    on_best: Callable[[TwoGNNPolicy, dict[str, Any]], None] | None = None,
    initial: TwoGNNPolicy | None = None,
) -> tuple[TwoGNNPolicy, dict[str, Any]]:
    """Train the GNNs by ``config``, starting from ``initial``'s weights when given.

    ``on_epoch`` hears every epoch's report, ``on_best`` each epoch that is the best so far (its
    policy and ``{"epoch", "validation_accuracy"}``). Returns the policy (the best-scoring weights,
    or the last epoch's with ``keep="last"``; a fine-tuning run never ends worse than it began), in
    eval mode, and a summary: ``epochs_run``, ``best_epoch``, ``validation_accuracy``,
    ``start_validation_accuracy`` (fine-tuning only), ``train_states``, ``goal_graphs``,
    ``validation_states``, ``seconds`` and ``history`` (the epoch reports).

    Runs on the threads the caller configured (the entry points call
    ``pickgraph.policy.threads.configure_threads(config.threads)``); a library function leaves
    process-wide state alone.
    """
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    split = _split(config, rng)
    validation_steps = split.validation_steps
    validation_wants_good = config.targets == "good" or config.select != "valid"
    validation_good = good_moves_of(validation_steps) if validation_steps and validation_wants_good else None
    validation_data = (
        encode_steps(validation_steps, config.policy.n_types, config.targets, validation_good)
        if validation_steps
        else None
    )
    policy = _initial_policy(config, initial)
    groups, train_data, train_good, goal_graphs = _training_groups(config, policy, split.train_steps)
    training = _Training(groups, train_data, goal_graphs)
    if validation_data is not None:
        validation = _validation(config, validation_data, validation_steps, validation_good, split)
    else:
        validation = _validation(config, train_data, split.train_steps, train_good, split)
    best, start_accuracy = _Best(), None
    if initial is not None or config.init is not None:  # fine-tuning must not end worse than it began
        start_accuracy = validation.score(policy)
        best.keep(policy, start_accuracy, 0)
    started = time.perf_counter()
    history = _run_epochs(config, policy, training, validation, best, rng, on_epoch, on_best)
    _select(config, policy, best, history)
    summary = {
        "epochs_run": len(history),
        "best_epoch": best.epoch,
        "validation_accuracy": best.accuracy,
        "start_validation_accuracy": start_accuracy,
        "train_states": len(training.data),
        "goal_graphs": len(training.goal_graphs),
        "validation_states": len(validation_data) if validation_data is not None else 0,
        "seconds": round(time.perf_counter() - started, 1),
        "history": history,
    }
    return policy, summary
