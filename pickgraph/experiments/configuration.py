"""The paper's experiments (Tables I-III, Fig. 4, the V-D ablations) and one past it, one definition
each: the models it trains, the points it evaluates, and the paper's value (``paper``) beside each.

``runner`` trains, evaluates and resumes; ``report`` writes the tables and plots.

Choices the paper leaves open, made here:

- training runs the project's defaults (``TrainConfig``, as ``ModelSpec`` takes them) for every
  configuration;
- Table II trains one model per type count N on demonstrations of 1..N types;
- Table III's model has one type slot (one type in training and test);
- "no reachability" makes both GNNs blind to the reachability column; GNN_goal learns of the
  chosen object through that column (IV-D), so it is blind to that too;
- "GNN_obj alone" / "GNN_goal alone" evaluate the Table I model (1000 demonstrations, 8 layers,
  at most 12 objects) with one GNN choosing both object and goal from one pass.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from pickgraph.experiments.paper import (
    PAPER_GAT,
    PAPER_NO_REACHABILITY,
    PAPER_SINGLE_GNN,
    PAPER_TABLE2,
    PAPER_TABLE3,
    Paper,
    paper_table1,
    paper_text,
)
from pickgraph.experiments.plots import fig4_curves, table1_heatmap, training_curves
from pickgraph.experiments.specs import EvalSpec, Model, ModelSpec, ShippedModel
from pickgraph.experiments.store import Store


@dataclass(frozen=True)
class Row:
    """One row of a table: what was evaluated, and the paper's value(s) for it."""

    label: str
    eval: EvalSpec
    paper_replay: Paper | None = None
    paper_end_of_episode: Paper | None = None
    group: str = ""


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    rows: tuple[Row, ...]
    plots: tuple[Callable[[Experiment, Store, Path], Path | None], ...] = field(default=())
    note: str = ""
    """What the paper gives for it, where that is not a value per row."""
    quick: bool = False

    @property
    def models(self) -> list[Model]:
        return list(dict.fromkeys(r.eval.model for r in self.rows))

    @property
    def evals(self) -> list[EvalSpec]:
        return list(dict.fromkeys(r.eval for r in self.rows))


@dataclass(frozen=True)
class Sizes:
    """The full sizes of the paper, or tiny ones (``--quick``) that exercise the same code."""

    demos: tuple[int, ...]
    layers: tuple[int, ...]
    objects: tuple[int, ...]
    table2_demos: tuple[int, ...]
    table2_types: tuple[int, ...]
    table3_demos: int
    fig4_points: int
    runs: int
    base: ModelSpec

    def model(self, **changes: object) -> ModelSpec:
        return replace(self.base, **changes)  # type: ignore[arg-type]


FULL = Sizes(
    demos=(20, 300, 1000),
    layers=(2, 4, 8),
    objects=(4, 8, 12),
    table2_demos=(600, 1000),
    table2_types=(3, 4, 5, 6, 7, 8),
    table3_demos=20,
    fig4_points=10,
    runs=300,
    base=ModelSpec(),
)
QUICK = Sizes(
    demos=(6, 12),
    layers=(1, 2),
    objects=(3, 5),
    table2_demos=(6, 12),
    table2_types=(3, 4),
    table3_demos=4,
    fig4_points=3,
    runs=4,
    base=ModelSpec(hidden=16, epochs=2, min_epochs=2, patience=2),
)


def _best_table1(s: Sizes, objects: int) -> ModelSpec:
    """The Table I configuration behind Fig. 4 and the ablations: most demonstrations, most layers."""
    return s.model(demos=s.demos[-1], layers=s.layers[-1], max_objects=objects)


def _paper_table1(spec: ModelSpec) -> Paper | None:
    return paper_table1(spec.demos, spec.layers, spec.max_objects)


def table1(s: Sizes) -> Experiment:
    rows = []
    for demos in s.demos:
        for layers in s.layers:
            for objects in s.objects:
                spec = s.model(demos=demos, layers=layers, max_objects=objects)
                rows.append(
                    Row(
                        f"{demos} demos, {layers} layers, <= {objects} objects",
                        EvalSpec(spec, "table1", 0, s.runs),
                        paper_replay=_paper_table1(spec),
                    )
                )
    return Experiment(
        "table1",
        "Table I: accuracy with replay on 18 objects of 4 types (stacks 1-4), per training configuration",
        tuple(rows),
        plots=(table1_heatmap,),
    )


def fig4(s: Sizes) -> Experiment:
    rows = [
        Row(
            f"<= {objects} objects, test {4 * (p + 1)} objects",
            EvalSpec(_best_table1(s, objects), "fig4", p, s.runs),
            group=f"<= {objects} objects",
        )
        for objects in s.objects
        for p in range(s.fig4_points)
    ]
    return Experiment(
        "fig4",
        "Fig. 4: the three models of most demonstrations and layers against 4..40 test objects (4 types)",
        tuple(rows),
        plots=(fig4_curves,),
        note="The paper gives Fig. 4 as a plot only (no values in its text); its Table I has these three "
        "models at 18 objects: 0.76, 1.0 and 1.0 with replay.",
    )


def table2(s: Sizes) -> Experiment:
    rows = []
    for demos in s.table2_demos:
        for n in s.table2_types:
            paper = PAPER_TABLE2.get(demos, {}).get(n)
            spec = s.model(types=n, demos=demos, layers=s.layers[-1], max_objects=s.objects[-1])
            rows.append(
                Row(
                    f"{demos} demos, N = {n}",
                    EvalSpec(spec, "table2", n - 3, s.runs),
                    paper_replay=paper[0] if paper else None,
                    paper_end_of_episode=paper[1] if paper else None,
                    group=f"{demos} demos",
                )
            )
    return Experiment(
        "table2",
        "Table II: 18 objects of N types, one model per N (at most 12 objects)",
        tuple(rows),
        note="The paper's text lists seven values in the 600-demonstration replay row, 0.99 ± 0.01 twice; "
        "read as a repeated cell (the paper values here), each replay value is above its end-of-episode one.",
    )


def table3(s: Sizes) -> Experiment:
    # 20 tasks are ~60 training states, one batch an epoch, and with one type any reachable pair is
    # valid: validation reaches 1.0 within two epochs and the first best epoch was kept (an untrained
    # network; docs/results.md). Hence more epochs, and the latest of the equally good ones.
    spec = s.model(
        types=1,
        demos=s.table3_demos,
        max_objects=4,
        max_stacks=3,
        layers=s.layers[-1],
        epochs=s.base.epochs * 5,
        min_epochs=s.base.min_epochs * 5,
        patience=s.base.patience * 5,
        validation_objects=12,
        later_ties=True,
    )
    rows = [
        Row(
            label,
            EvalSpec(spec, name, 0, s.runs),
            paper_replay=PAPER_TABLE3[name]["ours"],
            group="; ".join(
                f"{method} {paper_text(v)}" for method, v in PAPER_TABLE3[name].items() if method != "ours"
            ),
        )
        for name, label in (
            ("pyramid6", "6-pyramid"),
            ("stack3x3", "3-block 3-stack"),
            ("stack40", "40-block stacking"),
        )
    ]
    return Experiment(
        "table3",
        "Table III: trained on 20 task instances (<= 4 objects of one type, 1-3 stacks)",
        tuple(rows),
        note="The paper does not name Table III's metric; its 'ours' values are in the replay column.",
    )


def ablations(s: Sizes) -> Experiment:
    full = _best_table1(s, s.objects[-1])
    blind = replace(full, reachability_input=False)
    gat = replace(full, conv="gat")
    small = (0, 1)  # fig4 points: 4 and 8 objects
    rows: list[Row] = []
    for label, spec in (("full model", full), ("no reachability", blind), ("GAT", gat)):
        for p in small:
            objects = 4 * (p + 1)
            paper = PAPER_NO_REACHABILITY.get(objects) if spec is blind else None
            rows.append(
                Row(f"{label}, {objects} objects", EvalSpec(spec, "fig4", p, s.runs), paper, group=label)
            )
        paper18 = _paper_table1(spec) if spec is full else None
        rows.append(Row(f"{label}, 18 objects", EvalSpec(spec, "table1", 0, s.runs), paper18, group=label))
    for variant, label in (("obj_alone", "GNN_obj alone"), ("goal_alone", "GNN_goal alone")):
        rows.append(
            Row(
                f"{label}, 18 objects",
                EvalSpec(full, "table1", 0, s.runs, variant=variant),  # type: ignore[arg-type]
                PAPER_SINGLE_GNN[variant],  # type: ignore[index]
                group=label,
            )
        )
    return Experiment(
        "ablations",
        "V-D ablations: no reachability feature, one GNN alone, GAT against GraphSAGE "
        f"(all: 4 types, {full.demos} demos, {full.layers} layers, <= {full.max_objects} objects)",
        tuple(rows),
        plots=(training_curves,),
        note=f"GAT against SAGE, the paper: GAT {PAPER_GAT}. The full model's 18-object paper value is "
        "its Table I cell.",
    )


def beyond(s: Sizes) -> Experiment:
    """The shipped models against targets beyond the paper and on harder task distributions."""
    default, types8 = ShippedModel("default"), ShippedModel("types8")
    relational, sequence = ShippedModel("relational"), ShippedModel("sequence")
    cases = [
        (default, "table1", 0, "Table I task (target: raw completion >= 0.8, guard 1.0)"),
        (default, "fig4", 9, "40 objects (target: >= 0.99 replay, >= 0.9 end-of-ep., guard 1.0)"),
        (types8, "table2", 5, "8 types, 18 objects (target: >= 0.99 / >= 0.95)"),
        (default, "disc18", 0, "18 objects, all stacks in the held-out disc"),
        (default, "tall18", 0, "18 objects, one object stack, 1-2 goal stacks"),
        (default, "wide18", 0, "18 objects, 6-9 object and 6-9 goal stacks"),
        (default, "drawn18", 0, "Table I task drawn independently, kept when completable"),
        (default, "drawn40", 0, "40 objects drawn independently (target: >= 0.99 / >= 0.9)"),
        (types8, "drawn18x8", 0, "8 types, 18 objects, drawn independently (target: >= 0.99 / >= 0.95)"),
        (relational, "table1", 0, "Table I task (target: raw completion >= 0.8, guard 1.0)"),
        (relational, "drawn18", 0, "Table I task drawn independently, kept when completable"),
        (relational, "fig4", 9, "40 objects (target: >= 0.99 replay, >= 0.9 end-of-ep., guard 1.0)"),
        (relational, "wide18", 0, "18 objects, 6-9 object and 6-9 goal stacks"),
        (sequence, "table1", 0, "Table I task (target: raw completion >= 0.8, guard 1.0)"),
        (sequence, "drawn18", 0, "Table I task drawn independently, kept when completable"),
        (sequence, "fig4", 9, "40 objects (target: >= 0.99 replay, >= 0.9 end-of-ep., guard 1.0)"),
        (sequence, "tall18", 0, "18 objects, one object stack, 1-2 goal stacks"),
        (sequence, "wide18", 0, "18 objects, 6-9 object and 6-9 goal stacks"),
    ]
    rows = tuple(
        Row(f"{m.name}: {label}", EvalSpec(m, name, point, s.runs), group=m.name)
        for m, name, point, label in cases
    )
    return Experiment(
        "beyond",
        "Past the paper: the shipped models on our targets beyond the paper and on harder tasks",
        rows,
        note="No paper values: each label states its target.",
    )


EXPERIMENTS: dict[str, Callable[[Sizes], Experiment]] = {
    "table1": table1,
    "table2": table2,
    "fig4": fig4,
    "table3": table3,
    "ablations": ablations,
    "beyond": beyond,
}
"""Each experiment's definition at given sizes, in the order ``pickgraph experiment --list`` shows."""


def experiment(name: str, quick: bool = False) -> Experiment:
    """The experiment ``name`` at the paper's sizes, or at the tiny ones with ``quick``; KeyError
    naming the experiments for an unknown name."""
    if name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {name!r}; experiments are {', '.join(EXPERIMENTS)}")
    return replace(EXPERIMENTS[name](QUICK if quick else FULL), quick=quick)


def output_dir(out: Path, exp: Experiment) -> Path:
    """Where the experiment's report goes under ``out`` (a quick run apart from a full one)."""
    return out / (f"{exp.name}-quick" if exp.quick else exp.name)
