"""The node feature vector f(v) in R^(2N+9) of the paper (Fig. 3), in one place.

Layout, for N types::

    [0, N)       one-hot object type (zeros on goal nodes)
    [N, 2N)      one-hot goal type (zeros on object nodes)
    2N .. 2N+2   x, y, z (world frame, metres; scaled about the workspace centre on the table so that
                 a scene of any cube edge looks like one of 2 cm cubes: one model for 2–5 cm)
    2N+3 .. 2N+6 quaternion q0..q3 = (w, x, y, z), sign fixed so that w >= 0
    2N+7         reachable (paper IV-C)
    2N+8         placed (object in a goal of its type) / filled (goal holding an object of its type)

Nodes are ordered objects first, then goals.
"""

from __future__ import annotations

import numpy as np

from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Scene
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M, WORKSPACE_X_M, WORKSPACE_Y_M

POSITION = slice(-9, -6)


def feature_size(n_types: int) -> int:
    return 2 * n_types + 9


def reachable_column(n_types: int) -> int:
    return 2 * n_types + 7


SCALE_CENTRE_M = (
    (WORKSPACE_X_M[0] + WORKSPACE_X_M[1]) / 2,
    (WORKSPACE_Y_M[0] + WORKSPACE_Y_M[1]) / 2,
    TABLE_Z_M,
)
"""The point about which positions are scaled: the centre of the workspace, on the table."""


def size_invariant(positions: np.ndarray, edge: float) -> np.ndarray:
    """Positions as they would be with cubes of the training edge (``CUBE_EDGE_M``): the scene
    scaled by ``CUBE_EDGE_M / edge`` about ``SCALE_CENTRE_M``. Stacking is a matter of edges, not of
    metres, so a 4 cm stack scaled by 0.5 is a 2 cm stack, and identity for 2 cm cubes."""
    if edge == CUBE_EDGE_M:
        return positions
    centre = np.asarray(SCALE_CENTRE_M)
    return centre + (positions - centre) * (CUBE_EDGE_M / edge)


def encode(scene: Scene, state: TaskState, n_types: int) -> np.ndarray:
    """Features of every node of ``scene`` as float32 [n_objects + n_goals, 2N+9]."""
    n, n_o = len(scene), scene.n_objects
    out = np.zeros((n, feature_size(n_types)), dtype=np.float32)
    type_columns = scene.types.copy()
    type_columns[n_o:] += n_types  # goals' one-hots after the objects'
    out[np.arange(n), type_columns] = 1.0
    q = scene.orientations
    quat = q / np.sqrt(np.add.reduce(q * q, axis=1, keepdims=True))  # np.linalg.norm's arithmetic
    np.negative(quat, out=quat, where=quat[:, :1] < 0)  # w >= 0
    out[:, POSITION] = size_invariant(scene.positions, scene.edge)
    out[:, 2 * n_types + 3 : 2 * n_types + 7] = quat
    obj_reach, goal_reach = state.reachability()
    out[:, reachable_column(n_types)] = obj_reach + goal_reach
    out[:, -1] = state.placed() + state.filled()
    return out


def mark_chosen(features: np.ndarray, n_objects: int, chosen: int, n_types: int) -> np.ndarray:
    """GNN_goal's input: the chosen object is the only reachable object (paper IV-D)."""
    out = features.copy()
    column = reachable_column(n_types)
    out[:n_objects, column] = 0.0
    out[chosen, column] = 1.0
    return out
