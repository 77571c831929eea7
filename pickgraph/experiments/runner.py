"""How an experiment runs: train what is not trained, evaluate what is not evaluated, resumably
(``store``), with one progress bar and a time-left estimate over the whole experiment.

The time estimate is measured, not assumed: before it starts, the runner times a few training
steps of each architecture the plan needs on this machine, and scales them by the states and nodes
of each model's data (an epoch's work is linear in states x padded nodes x layers).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch
from tqdm import tqdm

from pickgraph.experiments.single_gnn import SingleGNNPlanner
from pickgraph.experiments.specs import EvalSpec, Model, ModelSpec, Variant
from pickgraph.experiments.store import Store
from pickgraph.policy import checkpoint
from pickgraph.policy.convolutions import PaperConvolution
from pickgraph.policy.evaluation import draw_tasks, evaluate_point
from pickgraph.policy.features import feature_size
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.planner import Planner
from pickgraph.policy.scenarios import scenario
from pickgraph.policy.training import EpochReport, node_bce, train

EVAL_SECONDS_PER_SQUARED_OBJECT = 7.6e-5
"""Evaluation time per test task and squared object count, for the estimate (the feasibility
searches of the strict metric and the guard grow faster than the task); measured: docs/results.md."""


def _seconds_per_work(conv: PaperConvolution) -> float:
    """Measured here: the seconds of one unit of ``ModelSpec.work_per_epoch``, from training steps of
    both GNNs (4 layers of 100 units) on batches of 64 graphs of 24 nodes, as an epoch takes them.
    The fastest of 12 steps after a warm-up: other processes on a shared machine only slow a step."""
    policy = TwoGNNPolicy(PolicyConfig(n_types=4, conv=conv, layers=4))
    optimiser = torch.optim.Adam(policy.parameters())
    x = torch.rand(64, 24, feature_size(4))
    mask = torch.ones(64, 24)
    target = (torch.rand(64, 24) < 0.1).float()
    timings = []
    for _ in range(13):
        t0 = time.perf_counter()
        loss = node_bce(policy.gnn_obj(x, mask), target, mask) + node_bce(
            policy.gnn_goal(x, mask), target, mask
        )
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        timings.append(time.perf_counter() - t0)
    return min(timings[1:]) / (64 * 24 * 4)


def _duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{max(minutes, 1)} min"


@dataclass
class RunReport:
    trained: list[str]
    evaluated: list[str]
    seconds: float


@dataclass
class Plan:
    """What is left to do, in order, and the estimated seconds of each piece."""

    required: list[Model]
    to_train: list[ModelSpec]
    to_eval: list[EvalSpec]
    train_cost: dict[str, float]
    eval_cost: dict[EvalSpec, float]
    rate: dict[str, float]

    @property
    def total(self) -> float:
        return sum(self.train_cost.values()) + sum(self.eval_cost.values())

    @property
    def pending(self) -> list[Model]:
        """Trained models with evaluations left (their results come at once), then models to train."""
        trained = [m for m in self.required if m not in self.to_train]
        return [*(m for m in trained if any(e.model == m for e in self.to_eval)), *self.to_train]

    def describe(self, name: str) -> str:
        text = (
            f"{name}: {len(self.to_train)} of {len(self.required)} models to train, {len(self.to_eval)} "
            f"evaluations to run; estimated {_duration(self.total)} on this machine"
            + (" — this takes hours" if self.total >= 3600 else "")
        )
        if self.to_train:
            biggest = max(self.to_train, key=lambda m: self.train_cost[m.key])
            per_epoch = biggest.work_per_epoch() * self.rate[biggest.conv]
            text += (
                f"\n  (from a training step measured now: {per_epoch:.1f} s an epoch for {biggest.key}, "
                f"about {biggest.expected_epochs} epochs)"
            )
        return text


def make_plan(models: Sequence[Model], evals: Sequence[EvalSpec], store: Store, train: bool = True) -> Plan:
    """``train=False``: only the evaluations of models that are already there."""
    to_eval = [e for e in _unique(evals) if store.result(e) is None and (train or store.has_model(e.model))]
    required = _unique([*(models if train else []), *(e.model for e in to_eval)])
    to_train = [m for m in required if isinstance(m, ModelSpec) and not store.has_model(m)]
    rate: dict[str, float] = {conv: _seconds_per_work(conv) for conv in {m.conv for m in to_train}}
    return Plan(
        required,
        to_train,
        to_eval,
        {m.key: m.expected_epochs * m.work_per_epoch() * rate[m.conv] for m in to_train},
        {e: e.runs * e.objects() ** 2 * EVAL_SECONDS_PER_SQUARED_OBJECT for e in to_eval},
        rate,
    )


def estimate(
    models: Sequence[Model], evals: Sequence[EvalSpec], store: Store, name: str, train: bool = True
) -> str:
    return make_plan(models, evals, store, train).describe(name)


def run_plan(
    models: Sequence[Model],
    evals: Sequence[EvalSpec],
    store: Store,
    name: str,
    threads: int = 1,
    progress: bool = True,
    after_each: Callable[[], object] | None = None,
    log: Callable[[str], None] = print,
    train: bool = True,
) -> RunReport:
    """Train what is not trained and evaluate what is not evaluated; each model's evaluations run
    right after it is trained, and ``after_each`` (the report writer) after every job, so a long grid
    shows its results as they come."""
    started = time.perf_counter()
    plan = make_plan(models, evals, store, train)
    log(plan.describe(name))
    total = plan.total
    bar = tqdm(
        total=total,
        desc=name,
        disable=not progress,
        smoothing=0.05,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed} done, about {remaining} left{postfix}",
    )
    trained: list[str] = []
    evaluated: list[str] = []
    for spec in plan.pending:
        planners: dict[Variant, Planner] = {}
        if isinstance(spec, ModelSpec) and spec in plan.to_train:
            _train(spec, store, threads, bar, plan.train_cost[spec.key])
            trained.append(spec.key)
            if after_each:
                after_each()
        for job in (e for e in plan.to_eval if e.model == spec):
            bar.set_postfix_str(f"evaluating {spec.key} {job.key}")
            if job.variant not in planners:
                planners[job.variant] = _planner(store.model_path(spec), job.variant)
            _evaluate(job, planners[job.variant], store)
            bar.update(plan.eval_cost[job])
            evaluated.append(job.key)
            if after_each:
                after_each()
    bar.close()
    return RunReport(trained, evaluated, time.perf_counter() - started)


T = TypeVar("T", bound=Hashable)


def _unique(items: Iterable[T]) -> list[T]:
    return list(dict.fromkeys(items))


def _train(spec: ModelSpec, store: Store, threads: int, bar: tqdm, cost: float) -> None:
    per_epoch = cost / spec.expected_epochs
    done = 0.0

    def on_epoch(report: EpochReport) -> None:
        nonlocal done
        step = min(per_epoch, cost - done)  # the bar never overshoots this model's share
        done += step
        bar.update(step)
        bar.set_postfix_str(
            f"training {spec.key} epoch {report.epoch} val_acc {report.validation_accuracy:.3f}"
        )

    config = spec.train_config(threads)
    policy, summary = train(config, on_epoch=on_epoch)
    history = summary.pop("history")
    store.history_path(spec).parent.mkdir(parents=True, exist_ok=True)
    store.history_path(spec).write_text(json.dumps(history, indent=1) + "\n")
    # The card's experiment_model key marks a finished model (written last, after the history).
    checkpoint.save(
        store.model_path(spec),
        policy,
        {"train": config.model_dump(), "training": summary, "experiment_model": spec.key},
    )
    bar.update(cost - done)  # an early stop leaves the rest of its share


def _planner(path: Path, variant: Variant) -> Planner:
    model = checkpoint.load(path)
    if variant == "cascade":
        return Planner(model.policy, model.card, guard=False)
    return SingleGNNPlanner(model.policy, model.card, variant)


def _evaluate(job: EvalSpec, planner: Planner, store: Store) -> None:
    point = scenario(job.scenario, job.model.types).points[job.point]
    # One seed per point, so that a point's tasks do not depend on which points ran before it.
    rng = np.random.default_rng([job.seed, job.point])
    tasks = draw_tasks(point.draw, job.runs, rng)
    result = evaluate_point(planner, point.label, point.x, tasks, rng)
    path = store.eval_path(job)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**asdict(result), "model_id": planner.model_id}, indent=1) + "\n")
