"""The feature vector f(v) in R^(2N+9), laid out as the paper's Fig. 3."""

import math

import numpy as np

from pickgraph.policy.features import encode, feature_size, mark_chosen, reachable_column
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Entity, Scene
from tests.helpers import stacks


def test_layout_of_every_column():
    scene = stacks([[2, 1]], [[1], [2]])
    turned = Entity("o1", "object", 1, scene.objects[1].position, (-math.sqrt(0.5), 0, 0, -math.sqrt(0.5)))
    scene = Scene((scene.objects[0], turned), scene.goals)
    n = 3
    f = encode(scene, TaskState.of(scene), n)
    assert f.shape == (4, feature_size(n)) == (4, 15)
    # one-hot object type, then one-hot goal type
    assert f[0, :3].tolist() == [0, 0, 1] and f[0, 3:6].tolist() == [0, 0, 0]
    assert f[2, :3].tolist() == [0, 0, 0] and f[2, 3:6].tolist() == [0, 1, 0]
    assert np.allclose(f[1, 6:9], scene.objects[1].position)
    # quaternion with w >= 0: (-a, 0, 0, -a) is the same rotation as (a, 0, 0, a)
    assert np.allclose(f[1, 9:13], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    # reachable: o1 (top, type 1) and g0 (type 1); o0 is covered, g1 (type 2) has no free type-2 object
    assert f[:, reachable_column(n)].tolist() == [0, 1, 1, 0]
    assert f[:, -1].tolist() == [0, 0, 0, 0]


def test_placed_and_filled_flags_follow_a_move():
    scene = stacks([[0]], [[0]]).move(0, 0)
    f = encode(scene, TaskState.of(scene), 2)
    assert f[:, -1].tolist() == [1, 1]
    assert f[:, reachable_column(2)].tolist() == [0, 0]


def test_gnn_goal_sees_the_chosen_object_as_the_only_reachable_one():
    scene = stacks([[0], [0], [1]], [[0], [0], [1]])
    f = encode(scene, TaskState.of(scene), 2)
    col = reachable_column(2)
    assert f[:3, col].tolist() == [1, 1, 1]
    marked = mark_chosen(f, 3, 2, 2)
    assert marked[:3, col].tolist() == [0, 0, 1]
    assert marked[3:, col].tolist() == f[3:, col].tolist()  # goals unchanged
    assert f[:3, col].tolist() == [1, 1, 1]  # the input is not modified
