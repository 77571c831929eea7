"""Inference without autograd: the trained GNNs as plain numpy, for the planner's hot path.

A decision is two forward passes over one small graph (18 objects: 36 nodes, 8 layers of 100
units); at that size torch's per-call overhead outweighs the arithmetic, and numpy runs the same
SAGE layer (see ``layers.DenseSAGEConv``) in about two thirds of a traced torch module's time.
GAT layers are left to torch.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from pickgraph.policy.layers import DenseSAGEConv
from pickgraph.policy.network import NodeClassifier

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

    def forward(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if len(x) == 1 and mask.all():  # one unpadded graph: the folded weights, cached per size
            h = x[0]
            for own, neighbours, bias in fold(len(h)):
                h = h @ own + (h.sum(axis=0) @ neighbours + bias)
                np.maximum(h, 0.0, out=h)
            return (h @ readout_w + readout_b)[None]
        m = mask[..., None]
        inv_degree = 1.0 / np.maximum(m.sum(axis=1) - 1.0, 1.0)  # [B, 1]
        batch, size = x.shape[:2]
        h = x.reshape(batch * size, -1)  # one large product per weight, not one per graph
        for w_root, w_neigh, bias in layers:
            total = (h.reshape(batch, size, -1) * m).sum(axis=1)  # [B, F]
            shared = (total @ w_neigh.T) * inv_degree + bias  # [B, H]
            own = (h @ w_root.T).reshape(batch, size, -1) - (h @ w_neigh.T).reshape(
                batch, size, -1
            ) * inv_degree[:, :, None]
            h = np.maximum(own + shared[:, None, :], 0.0).reshape(batch * size, -1)
        return (h @ readout_w + readout_b).reshape(batch, size)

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
    return torch_forward(net)
