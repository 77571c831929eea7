"""Inference without autograd: the trained GNNs as plain numpy, for the planner's hot path.

A decision is two forward passes over one small graph (18 objects: 36 nodes, 8 layers of 100
units); at that size torch's per-call overhead outweighs the arithmetic. numpy runs the SAGE layer
(see ``layers.DenseSAGEConv``) with the root and neighbour weights folded into one matrix per graph
size, so graphs of one size share one matrix product per layer; the stack, relational and matching
layers (see ``layers``) are that plus a product with each of the graph's relation matrices, the
extremal layer plus a maximum per type, the sequence layer plus a product with the stack profile.
GAT layers are left to torch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeAlias

import numpy as np
import torch

from pickgraph.policy.layers import (
    DenseExtremalConv,
    DenseRelationalConv,
    DenseSAGEConv,
    DenseStackConv,
    RelationalPlusOne,
)
from pickgraph.policy.network import NodeClassifier

Stacked: TypeAlias = DenseStackConv | DenseRelationalConv | RelationalPlusOne | DenseExtremalConv
"""The layers ``numpy_stack`` runs."""

Forward = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Features [B, M, F] and node mask [B, M] (float32) to logits [B, M]."""


Folded = list[tuple[np.ndarray, np.ndarray, np.ndarray]]


def _folding(layers: list[tuple[np.ndarray, ...]]) -> Callable[[int], Folded]:
    """For layers of (Theta_0, Theta_1, b, *message weights), memoised per graph size n: per layer
    [Theta_0 - Theta_1/(n-1) | message weights]^T, Theta_1^T/(n-1) and b."""
    folded: dict[int, Folded] = {}

    def fold(n: int) -> Folded:
        if n not in folded:
            inv = 1.0 / max(n - 1, 1)
            folded[n] = [
                (
                    np.ascontiguousarray(np.concatenate([w0 - inv * w1, *messages]).T),
                    np.ascontiguousarray(w1.T * inv),
                    b,
                )
                for w0, w1, b, *messages in layers
            ]
        return folded[n]

    return fold


def _readout(net: NodeClassifier) -> tuple[np.ndarray, float]:
    return net.readout.weight.detach().numpy()[0].copy(), float(net.readout.bias.detach()[0])


def numpy_sage(net: NodeClassifier) -> Forward:
    r"""``net`` as numpy; each layer is

    .. math:: h' = \mathrm{ReLU}\big((\Theta_0 - \Theta_1/(n-1))\, h + \Theta_1 s/(n-1) + b\big)
    """
    layers = [
        tuple(t.detach().numpy().copy() for t in (conv.root.weight, conv.neighbours.weight, conv.root.bias))
        for conv in net.convs
    ]
    readout_w, readout_b = _readout(net)
    fold = _folding(layers)

    def same_size(h: np.ndarray) -> np.ndarray:
        """Logits [b, n] of b unpadded graphs of n nodes each, ``h`` [b, n, F]."""
        b, n = h.shape[:2]
        flat = h.reshape(b * n, -1)
        ones = np.ones(n, dtype=h.dtype)
        for own, neighbours, bias in fold(n):
            # The node sums as a product (faster than sum()); one graph stays 2-D (cheaper calls).
            if b == 1:
                shared = (ones @ flat) @ neighbours + bias
                flat = flat @ own
                flat += shared
            else:
                shared = (ones @ flat.reshape(b, n, -1)) @ neighbours + bias  # [b, H]
                flat = flat @ own
                flat.reshape(b, n, -1)[...] += shared[:, None, :]
            np.maximum(flat, 0.0, out=flat)
        return (flat @ readout_w + readout_b).reshape(b, n)

    def forward(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Real nodes come first in each row of ``x``; graphs are grouped by size."""
        if mask.all():  # no padding: every graph has the same size
            return same_size(x)
        sizes = mask.sum(axis=1).astype(int)
        out = np.zeros(mask.shape, dtype=np.float32)
        for n in np.unique(sizes):
            rows = np.flatnonzero(sizes == n)
            out[rows, :n] = same_size(x[rows, :n])
        return out

    return forward


def _stack_weights(conv: Stacked) -> tuple[np.ndarray, ...]:
    """Theta_0, Theta_1, b, then the message weights in the order of ``NodeClassifier.relations``."""
    extra = [conv.extra] if isinstance(conv, RelationalPlusOne) else []
    typed: Stacked = conv.relational if isinstance(conv, RelationalPlusOne | DenseExtremalConv) else conv
    if isinstance(typed, DenseRelationalConv):
        extra.insert(0, typed.counterparts)
    stack = typed.stack if isinstance(typed, DenseRelationalConv) else typed
    messages = [stack.under, stack.over, *extra]
    sage = stack.sage
    tensors = (sage.root.weight, sage.neighbours.weight, sage.root.bias, *(m.weight for m in messages))
    return tuple(t.detach().numpy().copy() for t in tensors)


def numpy_stack(net: NodeClassifier) -> Forward:
    r"""``net`` of stack (relational, matching, moves, extremal, sequence) layers as numpy; each layer is

    .. math:: h' = \mathrm{ReLU}\big((\Theta_0 - \Theta_1/(n-1))\, h + \Theta_1 s/(n-1) + b
              + K h \Theta_2 + K^\top h \Theta_3 \; [+ C h \Theta_4 \; [+ R h \Theta_5]]
              \; [+ \max_C(h)\, \Theta_5] \; [+ \pi \Theta_6]\big)

    with ``K`` (``C``, ``R``: peers or reachable counterparts) the graph's
    ``NodeClassifier.relations`` (computed once per call). The products with ``h`` are one, with the
    weights side by side, folded once per graph size; the extremal layer's maximum over
    counterparts is taken once per (kind, type) group, as ``layers.counterpart_max`` takes it.
    """
    layers = [_stack_weights(conv) for conv in net.convs]
    profiled = "profile" in net.needs
    profile_weights = (
        np.concatenate([conv.profile.weight.detach().numpy().T for conv in net.convs], axis=1)
        if profiled
        else None
    )
    extremes = [
        conv.extremes.weight.detach().numpy().T.copy() if isinstance(conv, DenseExtremalConv) else None
        for conv in net.convs
    ]
    readout_w, readout_b = _readout(net)
    fold = _folding(layers)
    extremal = "groups" in net.needs

    def same_size(
        h: np.ndarray,
        relations: list[np.ndarray],
        groups: tuple[np.ndarray, ...],
        profile: np.ndarray | None,
    ) -> np.ndarray:
        """Logits [b, n] of b unpadded graphs of n nodes, ``h`` [b, n, F]; ``relations`` [b, n, n]
        in the order of the layers' message weights; ``groups`` the extremal layers' kinds and
        partners (``layers.type_groups``); ``profile`` the sequence layers' input
        (``layers.stack_profile``)."""
        # the profile is every layer's input: its products with all the layers' weights are one
        profiles = None if profile is None else profile @ profile_weights
        for depth, ((weights, neighbours, bias), extreme) in enumerate(
            zip(fold(h.shape[1]), extremes, strict=True)
        ):
            hidden = bias.shape[0]
            top = None if extreme is None else _counterpart_max(h, *groups) @ extreme
            parts = h @ weights  # [b, n, (1 + relations) H]: own, and the messages before weighting
            h = parts[..., :hidden] + (h.sum(axis=1) @ neighbours + bias)[:, None, :]
            for k, relation in enumerate(relations, 1):
                h += relation @ parts[..., k * hidden : (k + 1) * hidden]
            if top is not None:
                h += top
            if profiles is not None:
                h += profiles[..., depth * hidden : (depth + 1) * hidden]
            np.maximum(h, 0.0, out=h)
        return h @ readout_w + readout_b

    def forward(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Real nodes come first in each row of ``x``; graphs are grouped by size."""
        sizes = mask.sum(axis=1).astype(int)
        out = np.zeros(mask.shape, dtype=np.float32)
        for n in np.unique(sizes):
            rows = np.flatnonzero(sizes == n)
            h = x[rows, :n]
            with torch.no_grad():
                under, *others = (
                    r.numpy() for r in net.relations(torch.from_numpy(h), torch.ones(len(rows), n))
                )
            profile = others.pop() if profiled else None
            groups = tuple(others[-2:]) if extremal else ()
            matrices = others[:-2] if extremal else others
            out[rows, :n] = same_size(h, [under, under.transpose(0, 2, 1), *matrices], groups, profile)
        return out

    return forward


def _counterpart_max(h: np.ndarray, kinds: np.ndarray, partners: np.ndarray) -> np.ndarray:
    """``layers.counterpart_max`` in numpy (``kinds``, ``partners``: ``layers.type_groups``)."""
    grouped = np.where(kinds.transpose(0, 2, 1)[..., None], h[:, None], -np.inf).max(axis=2)
    grouped[np.isinf(grouped)] = 0.0
    return partners @ grouped


def torch_forward(net: NodeClassifier) -> Forward:
    def forward(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.from_numpy(x), torch.from_numpy(mask)).numpy()

    return forward


def inference(net: NodeClassifier) -> Forward:
    """The fastest exact forward pass available for ``net``."""
    net.eval()
    if all(isinstance(c, DenseSAGEConv) for c in net.convs):
        return numpy_sage(net)
    if all(isinstance(c, Stacked) for c in net.convs):
        return numpy_stack(net)
    return torch_forward(net)
