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

    def forward(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        m = mask[..., None]
        inv_degree = 1.0 / np.maximum(m.sum(axis=1) - 1.0, 1.0)  # [B, 1]
        h = x
        for w_root, w_neigh, bias in layers:
            total = (h * m).sum(axis=1)  # [B, F]
            shared = (total @ w_neigh.T) * inv_degree + bias  # [B, H]
            if len(h) == 1:  # one graph: one product with the folded weight
                own = h[0] @ (w_root - inv_degree[0, 0] * w_neigh).T
                h = np.maximum(own + shared, 0.0)[None]
            else:  # many graphs: two large products beat one small product per graph
                own = h @ w_root.T - (h @ w_neigh.T) * inv_degree[:, :, None]
                h = np.maximum(own + shared[:, None, :], 0.0)
        return h @ readout_w + readout_b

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
