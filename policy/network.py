"""The two-GNN policy of the paper (IV-D): GNN_obj scores objects, GNN_goal scores goals."""

from __future__ import annotations

import itertools
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from pickgraph.policy.features import feature_size
from pickgraph.policy.layers import CONVOLUTIONS


class PolicyConfig(BaseModel):
    """Architecture of both GNNs (the paper's search space: SAGE or GAT, 2/4/8 layers, 100 units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    n_types: int = Field(5, ge=1, le=32, description="types the feature encoding has room for (N)")
    conv: Literal["sage", "gat"] = "sage"
    layers: int = Field(8, ge=1, le=16, description="message-passing layers per GNN")
    hidden: int = Field(100, ge=1, le=1024)


class NodeClassifier(nn.Module):
    """Message-passing layers with ReLU, then one logit per node (a sigmoid gives p(v))."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        conv = CONVOLUTIONS[config.conv]
        sizes = [feature_size(config.n_types)] + [config.hidden] * config.layers
        self.convs = nn.ModuleList(conv(a, b) for a, b in itertools.pairwise(sizes))
        self.readout = nn.Linear(config.hidden, 1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Logits [B, M] for features [B, M, 2N+9] and node mask [B, M]."""
        h = x
        for conv in self.convs:
            h = torch.relu(conv(h, mask))
        return self.readout(h).squeeze(-1)


class TwoGNNPolicy(nn.Module):
    """GNN_obj and GNN_goal; trained separately, applied one after the other."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        self.gnn_obj = NodeClassifier(config)
        self.gnn_goal = NodeClassifier(config)
