"""How an experiment runs: models and evaluations keyed by their configuration, resumable, with one
progress bar (and a time-left estimate) over the whole experiment.

An experiment is a list of models to train (``ModelSpec``) and of evaluations (``EvalSpec``: one
model, one scenario point, one decision variant, a number of runs and a seed). Each is stored
under a key spelled out of its whole configuration, so a finished model or evaluation is found
and not redone, and two experiments that need the same model (Fig. 4 and Table I) share it:

    MODELS/<model key>.safetensors, .json (card), .history.json (per-epoch training history)
    OUT/evals/<model key>/<eval key>.json (one ``PointResult``)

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
from typing import Literal, TypeVar

import numpy as np
import torch
from tqdm import tqdm

from pickgraph.policy import checkpoint
from pickgraph.policy.convolutions import PaperConvolution
from pickgraph.policy.evaluation import PointResult, Summary, draw_tasks, evaluate_point
from pickgraph.policy.experiments_scenarios import any_scenario
from pickgraph.policy.features import feature_size
from pickgraph.policy.inference import inference
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.planner import Planner, batch_features, sigmoid
from pickgraph.policy.training import EpochReport, TrainConfig, node_bce, train
from pickgraph.policy.training_data import DataConfig

Variant = Literal["cascade", "obj_alone", "goal_alone"]
"""How the decision is made: the paper's cascade, or one GNN alone choosing both (V-D ablation)."""

EVAL_SECONDS_PER_SQUARED_OBJECT = 7.6e-5
"""Evaluation time per test task and squared object count (the feasibility searches of the strict
metric and the guard grow faster than the task): ``pickgraph eval --scenario table1 --runs 300``
took 7.4 s (start-up included) for 300 18-object tasks here on 2026-12-16; 300 40-object tasks
took 108 s with four other processes on the two cores (the square predicts 36 s)."""


@dataclass(frozen=True)
class ModelSpec:
    """Everything that decides one trained model; its key names every field."""

    types: int = 4
    demos: int = 1000
    layers: int = 8
    max_objects: int = 12
    max_stacks: int = 4
    conv: PaperConvolution = "sage"
    reachability_input: bool = True
    hidden: int = 100
    epochs: int = 200
    min_epochs: int = 80
    patience: int = 30
    validation_objects: int | None = None
    """Validate on tasks of exactly this many objects instead of held-out demonstrations."""
    later_ties: bool = False
    """Keep the latest of equally good epochs (``TrainConfig.later_ties``)."""
    seed: int = 0

    @property
    def key(self) -> str:
        reach = "" if self.reachability_input else "-noreach"
        validation = "" if self.validation_objects is None else f"v{self.validation_objects}"
        validation += "t" if self.later_ties else ""
        return (
            f"{self.conv}-t{self.types}-d{self.demos}-l{self.layers}-h{self.hidden}-o{self.max_objects}"
            f"-k{self.max_stacks}{reach}-e{self.epochs}m{self.min_epochs}p{self.patience}{validation}-s{self.seed}"
        )

    def train_config(self, threads: int = 1) -> TrainConfig:
        return TrainConfig(
            policy=PolicyConfig(
                n_types=self.types,
                conv=self.conv,
                layers=self.layers,
                hidden=self.hidden,
                reachability_input=self.reachability_input,
            ),
            data=DataConfig(
                demos=self.demos,
                max_types=self.types,
                max_objects=self.max_objects,
                max_stacks=self.max_stacks,
                validation_objects=self.validation_objects,
            ),
            seed=self.seed,
            epochs=self.epochs,
            min_epochs=min(self.min_epochs, self.epochs),
            patience=self.patience,
            later_ties=self.later_ties,
            threads=threads,
        )

    @property
    def expected_epochs(self) -> int:
        """For the estimate: the notes and the benchmark saw the best epoch well before ``min_epochs``
        with the default patience, so a run usually stops at about ``min_epochs``."""
        return min(self.epochs, max(self.min_epochs, self.patience + 10))

    def work_per_epoch(self) -> float:
        """States x padded nodes x layers of one epoch (objects per demonstration are uniform in
        1..max_objects; every state is padded to the largest graph)."""
        states = self.demos * (self.max_objects + 1) / 2
        return states * 2 * self.max_objects * self.layers


@dataclass(frozen=True)
class ShippedModel:
    """A model that ships in the package (``pickgraph/models/<name>``): evaluated, never trained.
    Its key holds its model id, so a model shipped anew is evaluated anew."""

    name: str

    @property
    def path(self) -> Path:
        return checkpoint.DEFAULT_MODEL.with_name(f"{self.name}.safetensors")

    def card(self) -> dict:
        return dict(json.loads(self.path.with_suffix(".json").read_text()))

    @property
    def types(self) -> int:
        return int(self.card()["config"]["n_types"])

    @property
    def key(self) -> str:
        return f"shipped-{self.name}-{self.card()['model_id']}"


Model = ModelSpec | ShippedModel


@dataclass(frozen=True)
class EvalSpec:
    """One evaluated point: a model, a point of a named scenario, a decision variant."""

    model: Model
    scenario: str
    point: int
    """Index into ``scenario(name, types).points``."""
    runs: int = 300
    seed: int = 12345
    variant: Variant = "cascade"

    @property
    def key(self) -> str:
        return f"{self.scenario}-p{self.point}-{self.variant}-r{self.runs}-s{self.seed}"

    def objects(self) -> float:
        return any_scenario(self.scenario, self.model.types).points[self.point].x


class SingleGNNPlanner(Planner):
    """One GNN chooses both the object and the goal from one pass over the scene (paper V-D):
    ``obj_alone`` reads GNN_obj's scores of the objects and of the goals, ``goal_alone`` GNN_goal's
    on the graph in which no object is marked as chosen. It replaces only the planner's two forward
    passes, so the rules, the guard and the metrics stay the planner's own."""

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


class Store:
    """Where models and evaluations live, keyed by configuration."""

    def __init__(self, out: Path, models: Path):
        self.out = out
        self.models = models

    def model_path(self, spec: Model) -> Path:
        return spec.path if isinstance(spec, ShippedModel) else self.models / f"{spec.key}.safetensors"

    def history_path(self, spec: Model) -> Path:
        return self.model_path(spec).with_suffix(".history.json")

    def has_model(self, spec: Model) -> bool:
        if isinstance(spec, ShippedModel):
            return spec.path.is_file()
        card = self.model_path(spec).with_suffix(".json")
        return card.is_file() and json.loads(card.read_text()).get("experiment_model") == spec.key

    def history(self, spec: Model) -> list[dict[str, float]] | None:
        path = self.history_path(spec)
        return json.loads(path.read_text()) if path.is_file() else None

    def training_summary(self, spec: Model) -> dict | None:
        card = self.model_path(spec).with_suffix(".json")
        return json.loads(card.read_text()).get("training") if self.has_model(spec) else None

    def eval_path(self, spec: EvalSpec) -> Path:
        return self.out / "evals" / spec.model.key / f"{spec.key}.json"

    def result(self, spec: EvalSpec) -> PointResult | None:
        """The stored result; None when there is none, or when it was written by a version of the
        evaluation whose result had other fields (then it is evaluated again)."""
        path = self.eval_path(spec)
        if not path.is_file():
            return None
        try:
            return point_result(json.loads(path.read_text()))
        except TypeError:
            return None


def point_result(data: dict) -> PointResult:
    summaries = ("accuracy_replay", "accuracy_end_of_episode", "strict_accuracy")
    fields = {k: v for k, v in data.items() if k != "model_id"}
    return PointResult(**{k: Summary(**v) if k in summaries else v for k, v in fields.items()})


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
    after_each: Callable[[], None] | None = None,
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
    point = any_scenario(job.scenario, job.model.types).points[job.point]
    # One seed per point, so that a point's tasks do not depend on which points ran before it.
    rng = np.random.default_rng([job.seed, job.point])
    tasks = draw_tasks(point.draw, job.runs, rng)
    result = evaluate_point(planner, point.label, point.x, tasks, rng)
    path = store.eval_path(job)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**asdict(result), "model_id": planner.model_id}, indent=1) + "\n")
