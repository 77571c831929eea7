"""Figures: accuracy against a swept variable, in the layout of the paper's Fig. 4."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")  # files only: no display, no GUI toolkit
import matplotlib.pyplot as plt

from pickgraph.policy.evaluation import PointResult, Summary


def plot_sweep(results: Sequence[PointResult], sweep: str, title: str, path: Path) -> None:
    """Left: accuracy with replay (and strict); right: end-of-episode and task completion."""
    x = [r.x for r in results]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, metric, label in (
        (left, "accuracy_replay", "accuracy with replay"),
        (right, "accuracy_end_of_episode", "accuracy end-of-episode"),
    ):
        summaries: list[Summary] = [getattr(r, metric) for r in results]
        means = np.array([s.mean for s in summaries])
        stds = np.array([s.std for s in summaries])
        # mean ± std, cut at the bounds an accuracy can take
        spread = [np.minimum(stds, means), np.minimum(stds, 1.0 - means)]
        ax.errorbar(x, means, spread, marker="o", capsize=3, label=label)
    left.plot(x, [r.strict_accuracy.mean for r in results], marker="s", ls="--", label="strict accuracy")
    right.plot(x, [r.completion_raw for r in results], marker="^", ls="--", label="task completion (raw GNN)")
    right.plot(
        x, [r.completion_guarded for r in results], marker="v", ls=":", label="task completion (guard)"
    )
    for ax in (left, right):
        ax.set_xlabel(f"number of {sweep}")
        ax.set_ylim(-0.02, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    left.set_ylabel("mean over runs")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
