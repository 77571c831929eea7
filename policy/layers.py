"""Message-passing layers on dense, fully connected, padded graph batches.

A batch is ``h`` [B, M, F] with a node mask [B, M] (1 for real nodes, 0 for padding); every
real node is a neighbour of every other real node (the paper's fully connected scene graph).
Past the paper, ``DenseStackConv``, ``DenseRelationalConv``, ``DenseMatchingConv``,
``DenseMovesConv`` and ``DenseExtremalConv`` add messages along relations computed once per
graph ([B, M, M]: the cube under and over a node, its counterparts, its peers, its reachable
counterparts), the extremal one also the counterparts' maximum; ``DenseSequenceConv`` adds each
node's stack profile (the cubes eight deep under and over it) to the moves layer.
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


def vertical_neighbours(positions: torch.Tensor, mask: torch.Tensor, edge: float) -> torch.Tensor:
    r"""Soft "j lies one edge under i" weights [B, M, M] from node positions [B, M, 3] (metres):

    .. math::
        K_{ij} = \exp\Big(-\frac{\lVert p_j^{xy} - p_i^{xy} \rVert^2}{2 (0.4 e)^2}
                 - \frac{(p_j^z - p_i^z + e)^2}{2 (0.2 e)^2}\Big), \qquad K_{ii} = 0

    A kernel, not the stacking rule (``scene`` keeps that): it only weights messages, and a
    millimetre of perception noise on 2 cm cubes moves a weight by at most four per cent. A cube one
    edge under is weighted 1, a pyramid's half-edge-offset support 0.46, a cube one edge under
    and one aside 0.04, a cube two edges under 4e-6.
    """
    d = positions.unsqueeze(1) - positions.unsqueeze(2)  # d[b, i, j] = p_j - p_i
    horizontal = (d[..., 0] ** 2 + d[..., 1] ** 2) / (2 * (0.4 * edge) ** 2)
    vertical = (d[..., 2] + edge) ** 2 / (2 * (0.2 * edge) ** 2)
    others = mask.unsqueeze(1) * mask.unsqueeze(2) * (1 - torch.eye(mask.shape[1], device=mask.device))
    return torch.exp(-(horizontal + vertical)) * others


class DenseStackConv(nn.Module):
    r"""GraphSAGE plus the cube under and the cube over each node (past the paper).

    .. math::
        h_i' = \Theta_0 h_i + \Theta_1 \frac{1}{n-1} \sum_{j \ne i} h_j
             + \Theta_2 \sum_j K_{ij} h_j + \Theta_3 \sum_j K_{ji} h_j

    with ``K`` from :func:`vertical_neighbours`. Why: with the mean over a complete graph alone, a
    node sees its own features and sums over all nodes, never one other node, so it cannot tell
    what a move frees (the cube under a stack's top) or opens (the goal over an open goal), which
    is what decides whether a valid move walks into a deadlock. Eight layers carry that along a stack.

    Args:
        in_features: size of h_i.
        out_features: size of h_i'.

    Shapes:
        h [B, M, in_features], mask [B, M], under [B, M, M] -> [B, M, out_features]
    """

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.sage = DenseSAGEConv(in_features, out_features)
        self.under = nn.Linear(in_features, out_features, bias=False)
        self.over = nn.Linear(in_features, out_features, bias=False)

    def forward(self, h: torch.Tensor, mask: torch.Tensor, under: torch.Tensor) -> torch.Tensor:
        return self.sage(h, mask) + under @ self.under(h) + under.transpose(1, 2) @ self.over(h)


def counterparts(object_types: torch.Tensor, goal_types: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    r"""Row-normalised "j is a counterpart of i" weights [B, M, M] from the one-hot types [B, M, N]
    of the object and goal nodes (zero rows on the other kind): an object's counterparts are the
    goals of its type, a goal's the objects of its type.

    .. math:: C_{ij} = \frac{[t_i = t_j,\ \text{one an object, one a goal}]}{\sum_k [t_i = t_k, \dots]}
    """
    same = object_types @ goal_types.transpose(1, 2)
    same = (same + same.transpose(1, 2)) * mask.unsqueeze(1) * mask.unsqueeze(2)
    return same / same.sum(dim=2, keepdim=True).clamp(min=1.0)


class DenseRelationalConv(nn.Module):
    r"""The stack convolution plus the mean over each node's counterparts (past the paper).

    .. math::
        h_i' = \mathrm{stack}(h)_i + \Theta_4 \sum_j C_{ij} h_j

    with ``C`` from :func:`counterparts`. Why: whether a move walks into a deadlock is a matter of
    matching, what the goals of a type still need against where the cubes of that type lie (how deep
    in which stack); the global mean mixes every type into one sum.

    Shapes:
        h [B, M, in_features], mask [B, M], under and counterparts [B, M, M] -> [B, M, out_features]
    """

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.stack = DenseStackConv(in_features, out_features)
        self.counterparts = nn.Linear(in_features, out_features, bias=False)

    def forward(
        self, h: torch.Tensor, mask: torch.Tensor, under: torch.Tensor, pairs: torch.Tensor
    ) -> torch.Tensor:
        return self.stack(h, mask, under) + pairs @ self.counterparts(h)


def peers(object_types: torch.Tensor, goal_types: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    r"""Row-normalised "j is a peer of i" weights [B, M, M]: the other nodes of i's type and kind
    (an object's other objects of its type, a goal's other goals of its type).

    .. math:: P_{ij} = \frac{[t_i = t_j,\ \text{one kind},\ j \ne i]}{\sum_k [t_i = t_k, \dots]}
    """
    same = object_types @ object_types.transpose(1, 2) + goal_types @ goal_types.transpose(1, 2)
    n = mask.shape[1]
    same = same * mask.unsqueeze(1) * mask.unsqueeze(2) * (1 - torch.eye(n, device=mask.device))
    return same / same.sum(dim=2, keepdim=True).clamp(min=1.0)


class RelationalPlusOne(nn.Module):
    r"""The relational convolution plus the mean along one more relation ``R`` [B, M, M]:

    .. math::
        h_i' = \mathrm{relational}(h)_i + \Theta_5 \sum_j R_{ij} h_j

    The base of the layers that differ only in ``R`` (its weights are ``extra``).
    """

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.relational = DenseRelationalConv(in_features, out_features)
        self.extra = nn.Linear(in_features, out_features, bias=False)

    def forward(
        self,
        h: torch.Tensor,
        mask: torch.Tensor,
        under: torch.Tensor,
        pairs: torch.Tensor,
        relation: torch.Tensor,
    ) -> torch.Tensor:
        return self.relational(h, mask, under, pairs) + relation @ self.extra(h)


class DenseMatchingConv(RelationalPlusOne):
    r"""The relational convolution plus the mean over each node's peers (past the paper).

    .. math::
        h_i' = \mathrm{relational}(h)_i + \Theta_5 \sum_j P_{ij} h_j

    with ``P`` from :func:`peers`. Why: GNN_goal chooses among the open goals of one type, and
    GNN_obj among the cubes of one type; each needs to weigh a candidate against the others like it.
    Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".

    Shapes:
        h [B, M, in_features], mask [B, M], under, counterparts and peers [B, M, M]
        -> [B, M, out_features]
    """


def movable_counterparts(
    object_types: torch.Tensor, goal_types: torch.Tensor, reachable: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    r"""Row-normalised "j is a reachable counterpart of i" weights [B, M, M], from the one-hot types
    [B, M, N] and the reachable feature [B, M]: for an object, the reachable goals of its type; for a
    goal, the reachable objects of its type. For a reachable node, the other ends of the moves it
    can take part in now; in GNN_goal's input, the chosen object alone is reachable.

    .. math:: V_{ij} = \frac{[t_i = t_j,\ \text{one an object, one a goal}]\, r_j}{\sum_k [\dots]\, r_k}
    """
    same = object_types @ goal_types.transpose(1, 2)
    same = (same + same.transpose(1, 2)) * (mask * reachable).unsqueeze(1) * mask.unsqueeze(2)
    return same / same.sum(dim=2, keepdim=True).clamp(min=1.0)


class DenseMovesConv(RelationalPlusOne):
    r"""The relational convolution plus the mean over each node's reachable counterparts (past the
    paper).

    .. math::
        h_i' = \mathrm{relational}(h)_i + \Theta_5 \sum_j V_{ij} h_j

    with ``V`` from :func:`movable_counterparts`. Why: GNN_goal's choice between two open goals
    turns on the chosen cube's stack (the types under it) against each goal's stack (the types over
    it); the chosen cube reaches a goal through the mean over its counterparts diluted by the other
    cubes of its type, placed ones included, and through ``V`` alone.
    Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".

    Shapes:
        h [B, M, in_features], mask [B, M], under, counterparts and moves [B, M, M]
        -> [B, M, out_features]
    """


PROFILE_DEPTH = 8
"""Cubes of a stack a profile reads under and over a node (Table I's tallest stacks have 17)."""


def profile_size(n_types: int) -> int:
    """Features of :func:`stack_profile` for N types: 2N+1 a cube, ``PROFILE_DEPTH`` each way."""
    return 2 * PROFILE_DEPTH * (2 * n_types + 1)


def stack_profile(under: torch.Tensor, columns: torch.Tensor) -> torch.Tensor:
    r"""What lies under and over each node, cube by cube: [B, M, 2 D F] from the vertical weights
    ``under`` [B, M, M] (:func:`vertical_neighbours`) and per-node ``columns`` [B, M, F] (the
    type one-hots and the placed/filled flag):

    .. math:: \pi_i = \big[ (K^d c)_i,\ ((K^\top)^d c)_i \big]_{d = 1..D}

    For a stack's top the types of the cubes it frees, in order; for an open goal the types its goal
    stack still asks for over it. Why: whether a move walks into a deadlock turns on matching such
    sequences several cubes deep (docs/results.md, third round), and ``K`` carries one cube a layer.
    """
    down, up, parts = columns, columns, []
    over = under.transpose(1, 2)
    for _ in range(PROFILE_DEPTH):
        down, up = under @ down, over @ up
        parts += [down, up]
    return torch.cat(parts, dim=-1)


def type_groups(object_types: torch.Tensor, goal_types: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each node's group and its counterparts' group among the 2N groups of (kind, type), as
    one-hots [B, M, 2N] from the one-hot types [B, M, N] of the object and goal nodes: ``kinds``
    (bool; objects' types first, then goals'), and ``partners`` (float; the kinds swapped)."""
    kinds = torch.cat([object_types, goal_types], dim=-1) > 0.5
    return kinds, torch.cat([goal_types, object_types], dim=-1)


def counterpart_max(h: torch.Tensor, kinds: torch.Tensor, partners: torch.Tensor) -> torch.Tensor:
    r"""The channel-wise maximum over each node's counterparts [B, M, F], 0 where a node has none:

    .. math:: (\max_{j: C_{ij} > 0} h_j)_f

    from ``h`` [B, M, F] and the groups of :func:`type_groups`. The maximum is taken once per group
    ([B, 2N, M, F]) and handed to its counterparts by a product, not over the [B, M, M, F] pairs,
    which is faster. Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".
    """
    masked = h.unsqueeze(1).masked_fill(~kinds.transpose(1, 2).unsqueeze(-1), float("-inf"))
    best = masked.amax(dim=2)
    return partners @ torch.where(torch.isinf(best), torch.zeros_like(best), best)


class DenseExtremalConv(nn.Module):
    r"""The relational convolution plus the maximum over each node's counterparts (past the paper).

    .. math::
        h_i' = \mathrm{relational}(h)_i + \Theta_5 \max_{j: C_{ij} > 0} h_j

    with the maximum channel-wise (:func:`counterpart_max`). Why: a move is good when *some* open
    goal of the cube's type keeps the task finishable, an existence; the mean over a type's goals
    dilutes the one open goal among four to six closed ones, the maximum keeps it.
    Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".

    Shapes:
        h [B, M, in_features], mask [B, M], under and counterparts [B, M, M], kinds and partners
        [B, M, 2N] -> [B, M, out_features]
    """

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.relational = DenseRelationalConv(in_features, out_features)
        self.extremes = nn.Linear(in_features, out_features, bias=False)

    def forward(
        self,
        h: torch.Tensor,
        mask: torch.Tensor,
        under: torch.Tensor,
        pairs: torch.Tensor,
        kinds: torch.Tensor,
        partners: torch.Tensor,
    ) -> torch.Tensor:
        top = counterpart_max(h, kinds, partners)
        return self.relational(h, mask, under, pairs) + self.extremes(top)


class DenseSequenceConv(RelationalPlusOne):
    r"""The moves convolution plus each node's stack profile (past the paper).

    .. math::
        h_i' = \mathrm{moves}(h)_i + \Theta_6 \pi_i

    with ``pi`` from :func:`stack_profile`, the same input to every layer. Why: the choice between
    two open goals for a stack's top (or between two tops) turns on the types under the cube against
    the types over each goal, several cubes deep; message passing along ``K`` reads one cube a layer
    and mixes it with everything else, the profile hands every layer the whole sequence.
    Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".

    Args:
        in_features: size of h_i.
        out_features: size of h_i'.
        profile_features: size of pi_i (:func:`profile_size`).

    Shapes:
        h [B, M, in_features], mask [B, M], under, counterparts and moves [B, M, M], profile
        [B, M, profile_features] -> [B, M, out_features]
    """

    def __init__(self, in_features: int, out_features: int, profile_features: int):
        super().__init__(in_features, out_features)
        self.profile = nn.Linear(profile_features, out_features, bias=False)

    def forward(  # type: ignore[override]
        self,
        h: torch.Tensor,
        mask: torch.Tensor,
        under: torch.Tensor,
        pairs: torch.Tensor,
        relation: torch.Tensor,
        profile: torch.Tensor,
    ) -> torch.Tensor:
        return super().forward(h, mask, under, pairs, relation) + self.profile(profile)
