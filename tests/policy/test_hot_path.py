"""The planner's hot path computes exactly what its plain definitions say (speed-ups keep the
values bit for bit; benchmarks/check_decisions.py compares whole decisions between two trees)."""

from __future__ import annotations

import numpy as np
import pytest

from pickgraph.policy.generator import TaskSpec, sample_unfiltered_task
from pickgraph.policy.geometry import SceneError
from pickgraph.policy.rules import Layout, row_bits
from pickgraph.policy.scene import Scene
from tests.helpers import stacks


@pytest.mark.parametrize("width", [0, 1, 61, 62, 63, 130])
def test_row_bits_are_the_rows_as_integers_at_any_width(width: int) -> None:
    flags = np.random.default_rng(width).random((width + 3, width)) < 0.3
    expected = tuple(sum(1 << j for j in range(width) if flags[i, j]) for i in range(len(flags)))
    got = row_bits(flags)
    assert got == expected
    assert all(type(bits) is int for bits in got)  # Python ints: the search shifts them past 64 bits


def test_pairwise_geometry_is_the_definition_bit_for_bit() -> None:
    scene = sample_unfiltered_task(TaskSpec(), np.random.default_rng(3), 12)
    delta = scene.positions[:, None, :] - scene.positions[None, :, :]
    dxy = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
    dist = np.sqrt(dxy**2 + delta[..., 2] ** 2)
    got = scene.pairwise
    assert all(np.array_equal(a, b) for a, b in zip(got, (dist, dxy, delta[..., 2]), strict=True))


def test_layout_of_seventy_objects_matches_the_resting_relation() -> None:
    scene = sample_unfiltered_task(TaskSpec(), np.random.default_rng(5), 70)
    layout = Layout.of(scene)
    on_objects, _ = scene.rests_on()
    for i in range(scene.n_objects):
        assert [bool(layout.object_supports[i] >> j & 1) for j in range(scene.n_objects)] == list(
            on_objects[i]
        )
        assert [bool(layout.object_blockers[i] >> j & 1) for j in range(scene.n_objects)] == list(
            on_objects[:, i]
        )


def test_layout_of_hand_built_stacks_is_their_bitmasks() -> None:
    layout = Layout.of(stacks([[0, 1, 2], [3]], [[0], [1, 2, 3]]))  # bottom up
    assert layout.object_supports == (0, 1 << 0, 1 << 1, 0)
    assert layout.object_blockers == (1 << 1, 1 << 2, 0, 0)
    assert layout.goal_supports == (0, 0, 1 << 1, 1 << 2)
    assert layout.goal_carries == (0, 1 << 2, 1 << 3, 0)


def test_a_cube_pushed_into_its_neighbour_is_still_refused() -> None:
    """The interpenetration check's shortcut (no pair of one kind close) must not hide a real one."""
    scene = sample_unfiltered_task(TaskSpec(), np.random.default_rng(7), 8)
    scene.validate()
    positions = scene.positions.copy()
    positions[1] = positions[0] + [0.7 * scene.edge, 0.0, 0.0]  # farther than "one place", overlapping
    pushed = Scene.from_arrays(
        scene.ids, scene.n_objects, scene.types, positions, scene.orientations, scene.edge
    )
    with pytest.raises(SceneError) as refused:
        pushed.validate()
    assert refused.value.code == "interpenetrating"
    assert refused.value.entity == scene.ids[1]
