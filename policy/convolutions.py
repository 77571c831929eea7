"""The registry of message-passing convolutions: the one place that names them.

Each ``Convolution`` gives its layer class (``policy.layers``), the relations its forward takes
beside ``h`` (``NodeClassifier.relations`` computes them, in this order), its help text, and the
convolution whose models' weights it can start from (``widens``: it only adds weight matrices).
``ConvolutionName`` and ``PaperConvolution`` are the same names as types, kept equal to the
registry by a test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torch import nn

from pickgraph.policy.layers import (
    DenseExtremalConv,
    DenseGATConv,
    DenseMatchingConv,
    DenseMovesConv,
    DenseRelationalConv,
    DenseSAGEConv,
    DenseSequenceConv,
    DenseStackConv,
)

ConvolutionName = Literal["sage", "gat", "stack", "relational", "matching", "extremal", "moves", "sequence"]
"""Every name in ``CONVOLUTIONS``, in its order."""

PaperConvolution = Literal["sage", "gat"]
"""The convolutions of the paper's search space (``Convolution.paper``)."""


@dataclass(frozen=True)
class Convolution:
    """One convolution: ``layer`` is built as ``layer(in_features, out_features)``, with the
    profile's size as a third argument when ``"profile"`` is among its ``relations``."""

    name: str
    layer: type[nn.Module]
    relations: tuple[str, ...]
    help: str
    widens: str | None = None
    """The convolution whose weights this one's model can start from (each added weight zero)."""
    paper: bool = False
    """One of the paper's two (IV-D)."""


CONVOLUTIONS: dict[str, Convolution] = {
    c.name: c
    for c in (
        Convolution("sage", DenseSAGEConv, (), "the paper's GraphSAGE", paper=True),
        Convolution("gat", DenseGATConv, (), "the paper's graph attention", paper=True),
        Convolution("stack", DenseStackConv, ("under",), "sage with the cubes under and over", "sage"),
        Convolution(
            "relational",
            DenseRelationalConv,
            ("under", "counterparts"),
            "stack with the mean over the nodes of the same type and the other kind",
            "stack",
        ),
        Convolution(
            "matching",
            DenseMatchingConv,
            ("under", "counterparts", "peers"),
            "relational with the mean over the other nodes of the same type and kind",
            "relational",
        ),
        Convolution(
            "extremal",
            DenseExtremalConv,
            ("under", "counterparts", "groups"),
            "relational with the maximum over the nodes of the same type and the other kind",
            "relational",
        ),
        Convolution(
            "moves",
            DenseMovesConv,
            ("under", "counterparts", "movable"),
            "relational with the mean over the reachable nodes of the same type and the other kind",
            "relational",
        ),
        Convolution(
            "sequence",
            DenseSequenceConv,
            ("under", "counterparts", "movable", "profile"),
            "moves with the types of the cubes under and over each node, eight deep",
            "moves",
        ),
    )
}


def widenings(name: str) -> tuple[str, ...]:
    """The convolutions whose models can start from a ``name`` model's weights: those that widen it,
    directly or through others, in registry order."""

    def widens(candidate: Convolution) -> bool:
        below = candidate.widens
        while below is not None:
            if below == name:
                return True
            below = CONVOLUTIONS[below].widens
        return False

    return tuple(c.name for c in CONVOLUTIONS.values() if widens(c))


def help_text() -> str:
    """Every convolution with its help, for ``PolicyConfig.conv``."""
    return "; ".join(f"{c.name}: {c.help}" for c in CONVOLUTIONS.values())
