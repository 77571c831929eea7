"""Message-passing layers on dense, fully connected, padded graph batches.

A batch is ``h`` [B, M, F] with a node mask [B, M] (1 for real nodes, 0 for padding); every
real node is a neighbour of every other real node (the paper's fully connected scene graph).
"""

from __future__ import annotations

import torch
from torch import nn


class DenseSAGEConv(nn.Module):
    r"""GraphSAGE with mean aggregation (Hamilton et al., 2017; paper Sec. III).

    .. math::
        h_i' = \Theta_0 h_i + \Theta_1 \frac{1}{|\mathcal{N}_i|} \sum_{j \in \mathcal{N}_i} h_j,
        \qquad \mathcal{N}_i = \{ j \ne i \}

    On a fully connected graph the neighbour mean is ``(s - h_i) / (n - 1)`` with ``s = sum_j h_j``:
    one reduction per graph instead of an edge list. Since Theta_1 is linear it is applied before
    the mean, on the real nodes: ``Theta_1 mean_j h_j = (sum_j Theta_1 h_j - Theta_1 h_i) / (n - 1)``.
    (``inference.numpy_sage`` folds the two weights into one per graph size for inference.)
    The weights are stored as PyG's ``SAGEConv`` stores them (``root``, ``neighbours``).
    """

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.root = nn.Linear(in_features, out_features)
        self.neighbours = nn.Linear(in_features, out_features, bias=False)

    def forward(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        m = mask.unsqueeze(-1)
        degree = (m.sum(dim=1, keepdim=True) - 1.0).clamp(min=1.0)
        messages = self.neighbours(h) * m
        return self.root(h) + (messages.sum(dim=1, keepdim=True) - messages) / degree


class DenseGATConv(nn.Module):
    r"""Graph attention with a root weight (Veličković et al., 2018; paper Sec. III).

    .. math::
        h_i' = \Theta_0 h_i + \sum_{j \in \mathcal{N}_i} \alpha_{ij} \Theta_1 h_j, \qquad
        \alpha_{ij} = \operatorname{softmax}_j\big(\mathrm{LeakyReLU}(a_s^\top \Theta_1 h_i
        + a_t^\top \Theta_1 h_j)\big)

    with one attention head and the softmax over the other real nodes of the graph.
    """

    def __init__(self, in_features: int, out_features: int, negative_slope: float = 0.2):
        super().__init__()
        self.root = nn.Linear(in_features, out_features)
        self.value = nn.Linear(in_features, out_features, bias=False)
        self.att_self = nn.Parameter(torch.empty(out_features))
        self.att_other = nn.Parameter(torch.empty(out_features))
        self.negative_slope = negative_slope
        nn.init.normal_(self.att_self, std=out_features**-0.5)
        nn.init.normal_(self.att_other, std=out_features**-0.5)

    def forward(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        v = self.value(h)
        scores = (v @ self.att_self).unsqueeze(2) + (v @ self.att_other).unsqueeze(1)
        scores = nn.functional.leaky_relu(scores, self.negative_slope)
        n = h.shape[1]
        allowed = mask.bool().unsqueeze(1) & ~torch.eye(n, dtype=torch.bool, device=h.device)
        scores = scores.masked_fill(~allowed, float("-inf"))
        # A graph of one node has no neighbour: its row is all -inf, and contributes nothing.
        alpha = torch.nan_to_num(torch.softmax(scores, dim=-1), nan=0.0)
        return self.root(h) + alpha @ v


CONVOLUTIONS: dict[str, type[nn.Module]] = {"sage": DenseSAGEConv, "gat": DenseGATConv}
