"""The paper's values, typed in from its text: Tables I-III and the V-D ablations."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the values need no torch
    from pickgraph.experiments.specs import Variant

Paper = tuple[float, float | None]
"""A value of the paper and its standard deviation (None where the paper gives none)."""

# Table I: accuracy with replay on 18 objects, 4 types; [demos][layers] -> (<=4, <=8, <=12 objects).
PAPER_TABLE1: dict[int, dict[int, tuple[float, float, float]]] = {
    20: {2: (0.56, 0.52, 0.47), 4: (0.56, 0.47, 0.52), 8: (0.53, 0.49, 0.48)},
    300: {2: (0.61, 0.70, 0.51), 4: (0.61, 0.79, 0.92), 8: (0.65, 0.80, 0.97)},
    1000: {2: (0.49, 0.76, 0.93), 4: (0.70, 1.0, 1.0), 8: (0.76, 1.0, 1.0)},
}
PAPER_TABLE1_OBJECTS = (4, 8, 12)
"""The max training objects of Table I's three columns per layer count."""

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


def paper_table1(demos: int, layers: int, max_objects: int) -> Paper | None:
    """Table I's cell for a training configuration; None where the paper has no such cell."""
    by_objects = dict(zip(PAPER_TABLE1_OBJECTS, PAPER_TABLE1.get(demos, {}).get(layers, ()), strict=False))
    return (by_objects[max_objects], None) if max_objects in by_objects else None


def paper_text(value: Paper | None) -> str:
    """A paper value as the tables print it: ``mean ± std``, ``mean`` or ``n.a.``."""
    if value is None:
        return "n.a."
    mean, std = value
    return f"{mean:g}" if std is None else f"{mean:g} ± {std:g}"
