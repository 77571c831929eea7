"""An experiment's report, from whatever is finished so far: ``OUT/<name>/results.json``, a Markdown
table ``OUT/<name>/<name>.md`` and its plots. Every table has the paper's two accuracies and,
beside them, strict accuracy and task completion (raw GNN and with the guard).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from pickgraph.experiments.configuration import Experiment, Row, output_dir
from pickgraph.experiments.paper import Paper, paper_text
from pickgraph.experiments.specs import ModelSpec, ShippedModel
from pickgraph.experiments.store import Store
from pickgraph.policy.evaluation import PointResult, Summary


def _fmt(s: Summary) -> str:
    return f"{s.mean:.3f} ± {s.std:.3f}"


def versus(ours: Summary, paper: Paper | None) -> str:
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
            cells[(m.demos, m.layers, m.max_objects)] = f"{ours} ({paper_text(row.paper_replay)})"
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
                paper_text(row.paper_replay),
                "",
                "",
                paper_text(row.paper_end_of_episode),
            ]
            cells += [""] * (len(header) - len(cells))
        else:
            cells = [
                row.label,
                _fmt(r.accuracy_replay),
                paper_text(row.paper_replay),
                versus(r.accuracy_replay, row.paper_replay),
                _fmt(r.accuracy_end_of_episode),
                paper_text(row.paper_end_of_episode),
                versus(r.accuracy_end_of_episode, row.paper_end_of_episode),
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
