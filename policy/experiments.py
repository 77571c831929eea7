"""The paper's experiments (Tables I-III, Fig. 4, the V-D ablations), one definition each, with the
paper's values typed in from its text beside ours.

Each experiment names the models it trains and the points it evaluates (``experiments_runner``
trains, evaluates and resumes); its report writes ``OUT/<name>/results.json``, a Markdown table
``OUT/<name>/<name>.md`` and its plots. Every table has the paper's two accuracies and, beside
them, strict accuracy and task completion (raw GNN and with the guard).

Choices the paper leaves open, made here:

- training runs the project's defaults (``TrainConfig``: Adam 1e-3, batch 64, up to 200 epochs, no
  early stop before 80, patience 30, validation on held-out demonstrations) for every configuration;
- Table II trains one model per type count N on demonstrations of 1..N types;
- Table III's model has one type slot (one type in training and test);
- "no reachability" makes both GNNs blind to the reachability column; GNN_goal learns of the
  chosen object through that column (IV-D), so it is blind to that too;
- "GNN_obj alone" / "GNN_goal alone" evaluate the Table I model (1000 demonstrations, 8 layers,
  at most 12 objects) with one GNN choosing both object and goal from one pass.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from pickgraph.policy.evaluation import PointResult, Summary
from pickgraph.policy.experiments_plots import fig4_curves, table1_heatmap, training_curves
from pickgraph.policy.experiments_runner import EvalSpec, Model, ModelSpec, ShippedModel, Store, Variant

Paper = tuple[float, float | None]
"""A value of the paper and its standard deviation (None where the paper gives none)."""

# Table I: accuracy with replay on 18 objects, 4 types; [demos][layers] -> (<=4, <=8, <=12 objects).
PAPER_TABLE1: dict[int, dict[int, tuple[float, float, float]]] = {
    20: {2: (0.56, 0.52, 0.47), 4: (0.56, 0.47, 0.52), 8: (0.53, 0.49, 0.48)},
    300: {2: (0.61, 0.70, 0.51), 4: (0.61, 0.79, 0.92), 8: (0.65, 0.80, 0.97)},
    1000: {2: (0.49, 0.76, 0.93), 4: (0.70, 1.0, 1.0), 8: (0.76, 1.0, 1.0)},
}
# Table II: [demos][N] -> (replay, end-of-episode). The text we have lists seven values in the
# 600-demonstration replay row, "0.99 ± 0.01" twice; read as a repeated cell, the row fits its
# end-of-episode row (each replay value above its end-of-episode value).
PAPER_TABLE2: dict[int, dict[int, tuple[Paper, Paper]]] = {
    600: {
        3: ((1.0, 0.0), (1.0, 0.0)),
        4: ((0.99, 0.01), (0.97, 0.16)),
        5: ((0.99, 0.03), (0.91, 0.28)),
        6: ((0.89, 0.10), (0.40, 0.4)),
        7: ((0.87, 0.1), (0.34, 0.37)),
        8: ((0.11, 0.12), (0.04, 0.12)),
    },
    1000: {
        3: ((1.0, 0.0), (1.0, 0.0)),
        4: ((1.0, 0.0), (1.0, 0.0)),
        5: ((1.0, 0.0), (1.0, 0.0)),
        6: ((0.99, 0.003), (0.98, 0.06)),
        7: ((0.99, 0.014), (0.95, 0.21)),
        8: ((0.87, 0.11), (0.34, 0.3)),
    },
}
# Table III (the metric is not named; ours is 1.0 ± 0.0 on all three): scenario -> method -> value.
PAPER_TABLE3: dict[str, dict[str, Paper | None]] = {
    "pyramid6": {"ours": (1.0, 0.0), "IL-GNN": (1.0, 0.0), "RL-GNN": (0.2, None), "RL-GNN-Seq": (0.19, None)},
    "stack3x3": {
        "ours": (1.0, 0.0),
        "IL-GNN": (1.0, 0.0),
        "RL-GNN": (0.13, None),
        "RL-GNN-Seq": (0.14, None),
    },
    "stack40": {"ours": (1.0, 0.0), "IL-GNN": (0.75, None), "RL-GNN": None, "RL-GNN-Seq": None},
}
# V-D: accuracy with replay of the ablated models.
PAPER_NO_REACHABILITY: dict[int, Paper] = {4: (0.18, 0.12), 8: (0.06, 0.06)}
PAPER_SINGLE_GNN: dict[Variant, Paper] = {"obj_alone": (0.49, 0.18), "goal_alone": (0.75, 0.16)}
PAPER_GAT = "fails to reach the training accuracies of SAGE (no value given)"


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
    by_objects = dict(zip((4, 8, 12), PAPER_TABLE1.get(spec.demos, {}).get(spec.layers, ()), strict=False))
    return (by_objects[spec.max_objects], None) if spec.max_objects in by_objects else None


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
                f"{method} {_paper(v)}" for method, v in PAPER_TABLE3[name].items() if method != "ours"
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
    """The shipped models against the issue's past-the-paper targets and on harder distributions."""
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
        "Past the paper: the shipped models on the issue's targets and harder tasks",
        rows,
        note="No paper values: the targets of the issue are in the labels.",
    )


EXPERIMENTS: dict[str, Callable[[Sizes], Experiment]] = {
    "table1": table1,
    "table2": table2,
    "fig4": fig4,
    "table3": table3,
    "ablations": ablations,
    "beyond": beyond,
}
DESCRIPTIONS = {
    "table1": "27 models: demonstrations {20, 300, 1000} x layers {2, 4, 8} x max objects {4, 8, 12}",
    "table2": "12 models: 600 and 1000 demonstrations x N = 3..8 types",
    "fig4": "Table I's three 8-layer, 1000-demonstration models against 4..40 objects",
    "table3": "one model of 20 single-type tasks on 6-pyramid, 3x3 stacks, 40-block stacking",
    "ablations": "no reachability, GNN_obj alone, GNN_goal alone, GAT against SAGE",
    "beyond": "the shipped models on the issue's past-the-paper targets and harder task distributions",
}


def experiment(name: str, quick: bool = False) -> Experiment:
    if name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {name!r}; experiments are {', '.join(EXPERIMENTS)}")
    return replace(EXPERIMENTS[name](QUICK if quick else FULL), quick=quick)


def output_dir(out: Path, exp: Experiment) -> Path:
    return out / (f"{exp.name}-quick" if exp.quick else exp.name)


# The report ---------------------------------------------------------------------------------------


def _paper(value: Paper | None) -> str:
    if value is None:
        return "n.a."
    mean, std = value
    return f"{mean:g}" if std is None else f"{mean:g} ± {std:g}"


def _fmt(s: Summary) -> str:
    return f"{s.mean:.3f} ± {s.std:.3f}"


def _versus(ours: Summary, paper: Paper | None) -> str:
    """Ours against the paper: the difference, flagged when beyond the paper's std."""
    if paper is None:
        return "—"
    diff = ours.mean - paper[0]
    beyond = paper[1] is not None and abs(diff) > paper[1]
    return f"{diff:+.3f}" + (" (beyond std)" if beyond else "")


def write_report(exp: Experiment, store: Store) -> Path:
    """``results.json``, the Markdown table and the plots, from whatever is finished so far."""
    out = output_dir(store.out, exp)
    out.mkdir(parents=True, exist_ok=True)
    rows = [(row, store.result(row.eval)) for row in exp.rows]
    finished = sum(r is not None for _, r in rows)
    partial = finished < len(rows) or any(not store.has_model(m) for m in exp.models)
    data = {
        "experiment": exp.name,
        "title": exp.title,
        "quick": exp.quick,
        "complete": not partial,
        "rows": [
            {
                "label": row.label,
                "group": row.group,
                "model": asdict(row.eval.model),
                "model_key": row.eval.model.key,
                "evaluation": {k: v for k, v in asdict(row.eval).items() if k != "model"},
                "result": asdict(result) if result else None,
                "paper_replay": row.paper_replay,
                "paper_end_of_episode": row.paper_end_of_episode,
            }
            for row, result in rows
        ],
        "training": {m.key: store.training_summary(m) for m in exp.models},
    }
    (out / "results.json").write_text(json.dumps(data, indent=1) + "\n")
    lines = [f"# {exp.title}", ""] + ([exp.note, ""] if exp.note else [])
    if partial:
        lines += [f"**Partial**: {finished} of {len(rows)} rows evaluated so far.", ""]
    if exp.name == "table1":
        lines += [*_table1_grid(rows), ""]
    lines += _markdown_table(exp, rows)
    lines += ["", _training_line(exp, store)]
    for plot in exp.plots:
        path = plot(exp, store, out)
        if path is not None:
            lines += ["", f"![{path.stem}]({path.name})"]
    markdown = out / f"{exp.name}.md"
    markdown.write_text("\n".join(lines) + "\n")
    return markdown


def _table1_grid(rows: Sequence[tuple[Row, PointResult | None]]) -> list[str]:
    """Accuracy with replay in the paper's layout: rows demonstrations, columns layers x max objects."""
    cells: dict[tuple[int, int, int], str] = {}
    for row, result in rows:
        m = row.eval.model
        if isinstance(m, ModelSpec):
            ours = f"{result.accuracy_replay.mean:.2f}" if result else "—"
            cells[(m.demos, m.layers, m.max_objects)] = f"{ours} ({_paper(row.paper_replay)})"
    demos = sorted({d for d, _, _ in cells})
    columns = sorted({(layers, objects) for _, layers, objects in cells})
    header = ["demos", *(f"{layers} L, ≤ {objects} obj." for layers, objects in columns)]
    lines = ["Accuracy with replay, ours (paper):", ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for d in demos:
        lines.append("| " + " | ".join([str(d), *(cells.get((d, *c), "") for c in columns)]) + " |")
    return lines


def _markdown_table(exp: Experiment, rows: Sequence[tuple[Row, PointResult | None]]) -> list[str]:
    header = [
        "configuration",
        "acc. replay",
        "paper",
        "Δ",
        "acc. end-of-ep.",
        "paper",
        "Δ",
        "strict acc.",
        "done (raw)",
        "done (guard)",
    ]
    if exp.name == "table3":
        header.append("paper, other methods")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row, r in rows:
        if r is None:
            cells = [
                row.label,
                "(not yet)",
                _paper(row.paper_replay),
                "",
                "",
                _paper(row.paper_end_of_episode),
            ]
            cells += [""] * (len(header) - len(cells))
        else:
            cells = [
                row.label,
                _fmt(r.accuracy_replay),
                _paper(row.paper_replay),
                _versus(r.accuracy_replay, row.paper_replay),
                _fmt(r.accuracy_end_of_episode),
                _paper(row.paper_end_of_episode),
                _versus(r.accuracy_end_of_episode, row.paper_end_of_episode),
                _fmt(r.strict_accuracy),
                f"{r.completion_raw:.3f}",
                f"{r.completion_guarded:.3f}",
            ]
            if exp.name == "table3":
                cells.append(row.group)
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _training_line(exp: Experiment, store: Store) -> str:
    runs = "/".join(map(str, sorted({r.eval.runs for r in exp.rows})))
    trained = [m for m in exp.models if isinstance(m, ModelSpec)]
    summaries = [s for s in (store.training_summary(m) for m in trained) if s]
    seconds = sum(float(s["seconds"]) for s in summaries)
    parts = [f"{runs} test tasks per row."]
    if trained:
        parts.append(
            f"{len(summaries)} of {len(trained)} models trained ({math.ceil(seconds / 60)} min of training "
            "in all): " + ", ".join(f"`{m.key}`" for m in trained) + "."
        )
    shipped = [m for m in exp.models if isinstance(m, ShippedModel)]
    if shipped:
        parts.append("Shipped models: " + ", ".join(f"`{m.key}`" for m in shipped) + ".")
    return " ".join(parts)
