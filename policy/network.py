"""The two-GNN policy of the paper (IV-D): GNN_obj scores objects, GNN_goal scores goals."""

from __future__ import annotations

import itertools

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from pickgraph.policy.convolutions import CONVOLUTIONS, ConvolutionName, help_text, widenings
from pickgraph.policy.features import POSITION, feature_size, reachable_column
from pickgraph.policy.layers import (
    counterparts,
    movable_counterparts,
    peers,
    profile_size,
    stack_profile,
    type_groups,
    vertical_neighbours,
)
from pickgraph.proto.world import CUBE_EDGE_M


class PolicyConfig(BaseModel):
    """Architecture of both GNNs (the paper's search space: SAGE or GAT, 2/4/8 layers, 100 units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    n_types: int = Field(5, ge=1, le=32, description="types the feature encoding has room for (N)")
    conv: ConvolutionName = Field("sage", description=help_text())
    layers: int = Field(8, ge=1, le=16, description="message-passing layers per GNN")
    hidden: int = Field(100, ge=1, le=1024)
    reachability_input: bool = Field(
        True,
        description="False: both GNNs are blind to the reachability feature (the paper's V-D ablation)",
    )


class NodeClassifier(nn.Module):
    """Message-passing layers with ReLU, then one logit per node (a sigmoid gives p(v))."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        convolution = CONVOLUTIONS[config.conv]
        sizes = [feature_size(config.n_types)] + [config.hidden] * config.layers
        extra = (profile_size(config.n_types),) if "profile" in convolution.relations else ()
        self.convs = nn.ModuleList(convolution.layer(a, b, *extra) for a, b in itertools.pairwise(sizes))
        self.readout = nn.Linear(config.hidden, 1)
        self.n_types = config.n_types
        self.needs = convolution.relations
        """What the layers take beside ``h`` (``Convolution.relations``)."""
        if not config.reachability_input:
            self._ignore_input(sizes[0], reachable_column(config.n_types))

    def _ignore_input(self, in_features: int, column: int) -> None:
        """Make the first layer blind to one input feature: its weight columns are zero and get no
        gradient (so Adam never moves them). Removing the feature this way keeps the input layout,
        so every forward path (torch, the planner's numpy one) and every model file stays as it is."""
        for weight in self.convs[0].parameters():
            if weight.ndim == 2 and weight.shape[1] == in_features:
                keep = torch.ones_like(weight)
                keep[:, column] = 0.0
                with torch.no_grad():
                    weight.mul_(keep)
                weight.register_hook(lambda grad, keep=keep: grad * keep)

    def relations(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """What the layers take beside ``h``, in the order of ``self.needs``: the [B, M, M] weights,
        then for the extremal layer the type groups [B, M, 2N] (two tensors)."""
        if not self.needs:
            return ()
        n = self.n_types
        objects, goals = x[..., :n] * mask.unsqueeze(-1), x[..., n : 2 * n] * mask.unsqueeze(-1)
        # features hold positions scaled to cubes of CUBE_EDGE_M (size_invariant)
        under = vertical_neighbours(x[..., POSITION], mask, CUBE_EDGE_M)
        made = {
            "under": lambda: (under,),
            # the type one-hots and the placed/filled flag of every node
            "profile": lambda: (stack_profile(under, torch.cat([objects, goals, x[..., -1:]], dim=-1)),),
            "counterparts": lambda: (counterparts(objects, goals, mask),),
            "peers": lambda: (peers(objects, goals, mask),),
            "movable": lambda: (movable_counterparts(objects, goals, x[..., reachable_column(n)], mask),),
            "groups": lambda: type_groups(objects, goals),
        }
        return tuple(t for need in self.needs for t in made[need]())

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Logits [B, M] for features [B, M, 2N+9] and node mask [B, M]."""
        h, relations = x, self.relations(x, mask)
        for conv in self.convs:
            h = torch.relu(conv(h, mask, *relations))
        return self.readout(h).squeeze(-1)


class TwoGNNPolicy(nn.Module):
    """GNN_obj and GNN_goal; trained separately, applied one after the other."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        self.gnn_obj = NodeClassifier(config)
        self.gnn_goal = NodeClassifier(config)


ADDED = (".under.", ".over.", ".counterparts.", ".extra.", ".extremes.", ".profile.")
"""Parts of the names of the weights a wider convolution adds (``initial_weights`` zeroes them)."""


def initial_weights(start: TwoGNNPolicy, config: PolicyConfig) -> dict[str, torch.Tensor]:
    """``start``'s weights for a policy of ``config``, so that training starts from ``start``'s very
    decisions: as they are for the same architecture; for a wider one (``convolutions.widenings``),
    each added weight zero; for a deeper one, the layers past ``start``'s depth are identities (root
    weight I, every other weight and bias zero: after a ReLU, ``h >= 0`` and ``ReLU(I h) = h``)."""
    weights = start.state_dict()
    if start.config == config:
        return weights
    same_size = start.config == config.model_copy(
        update={"conv": start.config.conv, "layers": start.config.layers}
    )
    wider = config.conv == start.config.conv or config.conv in widenings(start.config.conv)
    if not same_size or not wider or config.layers < start.config.layers:
        widened = {name: widenings(name) for name in CONVOLUTIONS if widenings(name)}
        raise ValueError(
            f"--init model has architecture {start.config}, not {config} (nor one it widens: {widened}, "
            "or deepens)"
        )

    def core(name: str) -> str:  # the name without the wrapping layers' parts
        return name.replace(".relational.", ".").replace(".stack.", ".").replace(".sage.", ".")

    def added_layer(name: str) -> bool:
        parts = name.split(".")
        return parts[1] == "convs" and int(parts[2]) >= start.config.layers

    known = {core(name): value for name, value in weights.items()}
    out = {}
    for name, fresh in TwoGNNPolicy(config).state_dict().items():
        if added_layer(name):
            out[name] = (
                torch.eye(fresh.shape[0]) if core(name).endswith(".root.weight") else torch.zeros_like(fresh)
            )
        elif any(a in name for a in ADDED) and core(name) not in known:
            out[name] = torch.zeros_like(fresh)
        else:
            out[name] = known[core(name)]
    return out


def average(policies: list[TwoGNNPolicy]) -> TwoGNNPolicy:
    """A policy whose every weight is the mean of ``policies``' (one architecture)."""
    config = policies[0].config
    if any(p.config != config for p in policies):
        raise ValueError(f"models of different architectures: {sorted({str(p.config) for p in policies})}")
    out = TwoGNNPolicy(config)
    states = [p.state_dict() for p in policies]
    out.load_state_dict({name: sum(s[name] for s in states) / len(states) for name in states[0]})
    return out.eval()
