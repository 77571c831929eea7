"""Inference without autograd: the trained GNNs as plain numpy, for the planner's hot path.

A decision is two forward passes over one small graph (18 objects: 36 nodes, 8 layers of 100
units); at that size torch's per-call overhead outweighs the arithmetic. numpy runs the SAGE layer
(see ``layers.DenseSAGEConv``) with the root and neighbour weights folded into one matrix per graph
size, so graphs of one size share one matrix product per layer; the stack layer (see
``layers.DenseStackConv``) is that plus two products with the graph's under-kernel. GAT layers are
left to torch.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from pickgraph.policy.features import POSITION
from pickgraph.policy.layers import DenseSAGEConv, DenseStackConv, vertical_neighbours
from pickgraph.policy.network import NodeClassifier
from pickgraph.proto.world import CUBE_EDGE_M

Forward = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Features [B, M, F] and node mask [B, M] (float32) to logits [B, M]."""


def numpy_sage(net: NodeClassifier) -> Forward:
    r"""``net`` as numpy; each layer is

    .. math:: h' = \mathrm{ReLU}\big((\Theta_0 - \Theta_1/(n-1))\, h + \Theta_1 s/(n-1) + b\big)
    """
    layers = [
        (
            conv.root.weight.detach().numpy().copy(),
            conv.neighbours.weight.detach().numpy().copy(),
            conv.root.bias.detach().numpy().copy(),
        )
        for conv in net.convs
    ]
    readout_w = net.readout.weight.detach().numpy()[0].copy()
    readout_b = float(net.readout.bias.detach()[0])

    folded: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}

    def fold(n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per layer, for graphs of n nodes: (Theta_0 - Theta_1/(n-1))^T, Theta_1^T/(n-1), b."""
        if n not in folded:
            inv = 1.0 / max(n - 1, 1)
            folded[n] = [
                (np.ascontiguousarray((w0 - inv * w1).T), np.ascontiguousarray(w1.T * inv), b)
                for w0, w1, b in layers
            ]
        return folded[n]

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


def numpy_stack(net: NodeClassifier) -> Forward:
    r"""``net`` of stack layers as numpy; each layer is

    .. math:: h' = \mathrm{ReLU}\big((\Theta_0 - \Theta_1/(n-1))\, h + \Theta_1 s/(n-1) + b
              + K h \Theta_2 + K^\top h \Theta_3\big)

    with ``K`` the graph's ``layers.vertical_neighbours`` (computed once per call). The three
    products with ``h`` are one, with the weights side by side, folded once per graph size.
    """
    layers = [
        (
            conv.sage.root.weight.detach().numpy().copy(),
            conv.sage.neighbours.weight.detach().numpy().copy(),
            conv.sage.root.bias.detach().numpy().copy(),
            conv.under.weight.detach().numpy().copy(),
            conv.over.weight.detach().numpy().copy(),
        )
        for conv in net.convs
    ]
    readout_w = net.readout.weight.detach().numpy()[0].copy()
    readout_b = float(net.readout.bias.detach()[0])
    folded: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}

    def fold(n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per layer, for graphs of n nodes: [own | under | over]^T, Theta_1^T/(n-1), b."""
        if n not in folded:
            inv = 1.0 / max(n - 1, 1)
            folded[n] = [
                (np.ascontiguousarray(np.concatenate([w0 - inv * w1, wu, wo]).T), w1.T * inv, b)
                for w0, w1, b, wu, wo in layers
            ]
        return folded[n]

    def same_size(h: np.ndarray, under: np.ndarray) -> np.ndarray:
        """Logits [b, n] of b unpadded graphs of n nodes, ``h`` [b, n, F], ``under`` [b, n, n]."""
        over = under.transpose(0, 2, 1)
        for weights, neighbours, bias in fold(h.shape[1]):
            hidden = bias.shape[0]
            parts = h @ weights  # [b, n, 3H]: own, and the messages before the kernel
            h = parts[..., :hidden] + (h.sum(axis=1) @ neighbours + bias)[:, None, :]
            h += under @ parts[..., hidden : 2 * hidden]
            h += over @ parts[..., 2 * hidden :]
            np.maximum(h, 0.0, out=h)
        return h @ readout_w + readout_b

    def forward(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Real nodes come first in each row of ``x``; graphs are grouped by size."""
        sizes = mask.sum(axis=1).astype(int)
        out = np.zeros(mask.shape, dtype=np.float32)
        for n in np.unique(sizes):
            rows = np.flatnonzero(sizes == n)
            h = x[rows, :n]
            positions = torch.from_numpy(np.ascontiguousarray(h[..., POSITION]))
            with torch.no_grad():
                under = vertical_neighbours(positions, torch.ones(len(rows), n), CUBE_EDGE_M).numpy()
            out[rows, :n] = same_size(h, under)
        return out

    return forward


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
    if all(isinstance(c, DenseStackConv) for c in net.convs):
        return numpy_stack(net)
    return torch_forward(net)
