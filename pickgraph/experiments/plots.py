"""The experiments' figures: Table I as a heat map, Fig. 4's curves, the ablations' training curves.

Each takes an experiment and the store, draws what is finished so far, and returns the file it
wrote (None when nothing is finished yet).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pickgraph.experiments.specs import ModelSpec

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from pickgraph.experiments.configuration import Experiment
    from pickgraph.experiments.store import Store


def _pyplot() -> Any:
    """matplotlib's pyplot drawing to files only, imported when a figure is drawn (not for
    ``--list`` or ``--plan``)."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display, no GUI toolkit
    import matplotlib.pyplot as plt

    return plt


def table1_heatmap(exp: Experiment, store: Store, out: Path) -> Path | None:
    """Rows: demonstrations; columns: layers x max training objects, as in the paper's Table I.
    Colour: our accuracy with replay; text: ours and (the paper's)."""
    rows = [row for row in exp.rows if isinstance(row.eval.model, ModelSpec)]
    specs = [row.eval.model for row in rows if isinstance(row.eval.model, ModelSpec)]
    demos = sorted({m.demos for m in specs})
    columns = sorted({(m.layers, m.max_objects) for m in specs})
    grid = np.full((len(demos), len(columns)), np.nan)
    text = [["" for _ in columns] for _ in demos]
    for row, m in zip(rows, specs, strict=True):
        i, j = demos.index(m.demos), columns.index((m.layers, m.max_objects))
        result = store.result(row.eval)
        paper = f"\n({row.paper_replay[0]:g})" if row.paper_replay else ""
        if result is not None:
            grid[i, j] = result.accuracy_replay.mean
            text[i][j] = f"{result.accuracy_replay.mean:.2f}{paper}"
        else:
            text[i][j] = f"—{paper}"
    if np.isnan(grid).all():
        return None
    fig, ax = _pyplot().subplots(figsize=(1.1 * len(columns) + 2, 0.9 * len(demos) + 1.6))
    image = ax.imshow(grid, cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    for i in range(len(demos)):
        for j in range(len(columns)):
            value = grid[i, j]
            colour = "white" if value < 0.6 else "black"  # NaN (not yet evaluated): black on white
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=8, color=colour)
    ax.set_xticks(range(len(columns)), [f"{layers} L\n≤{objects} obj" for layers, objects in columns])
    ax.set_yticks(range(len(demos)), [f"{d} demos" for d in demos])
    fig.colorbar(image, ax=ax, label="accuracy with replay (ours)")
    ax.set_title("Table I: ours (paper), 18 objects, 4 types", fontsize=10)
    fig.tight_layout()
    return _save(fig, out / "table1_heatmap.png")


def fig4_curves(exp: Experiment, store: Store, out: Path) -> Path | None:
    """Top: the paper's two panels (accuracy with replay, end-of-episode) for the three models;
    bottom: strict accuracy, and task completion raw (solid) and with the guard (dotted)."""
    groups: dict[str, list] = {}
    for row in exp.rows:
        result = store.result(row.eval)
        if result is not None:
            groups.setdefault(row.group, []).append(result)
    if not groups:
        return None
    fig, axes = _pyplot().subplots(2, 2, figsize=(11, 7.5), sharex=True, sharey=True)
    for n, (group, results) in enumerate(groups.items()):
        colour = f"C{n}"
        results.sort(key=lambda r: r.x)
        x = [r.x for r in results]
        for ax, metric in ((axes[0, 0], "accuracy_replay"), (axes[0, 1], "accuracy_end_of_episode")):
            ax.plot(x, [getattr(r, metric).mean for r in results], "o-", color=colour, label=group)
        axes[1, 0].plot(x, [r.strict_accuracy.mean for r in results], "s-", color=colour, label=group)
        axes[1, 1].plot(x, [r.completion_raw for r in results], "^-", color=colour, label=f"{group}, raw")
        axes[1, 1].plot(
            x, [r.completion_guarded for r in results], "v:", color=colour, label=f"{group}, guard"
        )
    titles = ("accuracy with replay", "accuracy end-of-episode", "strict accuracy", "task completion")
    for ax, title in zip(axes.flat, titles, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_ylim(-0.02, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("number of test objects")
    fig.suptitle(exp.title, fontsize=10)
    fig.tight_layout()
    return _save(fig, out / "fig4.png")


def training_curves(exp: Experiment, store: Store, out: Path) -> Path | None:
    """Per model: validation accuracy (the cascade's valid-move share on held-out states) and the two
    BCE losses against the epoch."""
    histories = {m.key: store.history(m) for m in exp.models}
    labels: dict[str, str] = {}
    for row in exp.rows:
        labels.setdefault(row.eval.model.key, row.group)
    drawn = {key: h for key, h in histories.items() if h}
    if not drawn:
        return None
    fig, (acc, loss) = _pyplot().subplots(1, 2, figsize=(11, 4.2))
    for n, (key, history) in enumerate(drawn.items()):
        epochs = [h["epoch"] for h in history]
        label = labels.get(key, key)
        acc.plot(epochs, [h["validation_accuracy"] for h in history], color=f"C{n}", label=label)
        loss.plot(epochs, [h["loss_obj"] for h in history], color=f"C{n}", label=f"{label}: GNN_obj")
        loss.plot(epochs, [h["loss_goal"] for h in history], ":", color=f"C{n}", label=f"{label}: GNN_goal")
    acc.set_ylabel("validation accuracy")
    acc.set_ylim(-0.02, 1.02)
    loss.set_ylabel("training BCE")
    loss.set_yscale("log")
    for ax in (acc, loss):
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Training curves", fontsize=10)
    fig.tight_layout()
    return _save(fig, out / "training_curves.png")


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
    return path
