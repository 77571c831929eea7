"""Synthetic demonstrations: distributions, completability, the held-out disc."""

import math

import numpy as np
import pytest

from pickgraph.policy.generator import (
    TaskSpec,
    demonstrate,
    draw_completable_task,
    sample_task,
    sample_unfiltered_task,
)
from pickgraph.policy.rules import TaskState
from pickgraph.policy.search import Feasibility
from pickgraph.proto.world import CUBE_EDGE_M, TEST_DISC_CENTRE_M, TEST_DISC_RADIUS_M


def test_training_tasks_cover_the_ranges_and_never_enter_the_test_disc():
    rng = np.random.default_rng(0)
    spec = TaskSpec(type_slots=5, types=(1, 5), objects=(1, 12))
    counts, types, object_stacks, goal_stacks = set(), set(), set(), set()
    for _ in range(400):
        scene = sample_task(spec, rng)
        counts.add(len(scene.objects))
        types.add(len({o.type for o in scene.objects}))
        object_stacks.add(len({o.position[:2] for o in scene.objects}))
        goal_stacks.add(len({g.position[:2] for g in scene.goals}))
        for e in scene.entities:
            assert 0.3 < e.position[0] < 0.7 and -0.2 < e.position[1] < 0.2
            assert math.dist(e.position[:2], TEST_DISC_CENTRE_M) >= TEST_DISC_RADIUS_M
            assert abs(math.hypot(*e.orientation) - 1) < 1e-9
            level = (e.position[2] - spec.table_z) / CUBE_EDGE_M - 0.5
            assert abs(level - round(level)) < 1e-9
        scene.validate(n_types=5)
    assert counts == set(range(1, 13))
    assert types == {1, 2, 3, 4, 5}
    assert object_stacks == goal_stacks == {1, 2, 3, 4}


def test_test_tasks_do_use_the_disc():
    rng = np.random.default_rng(1)
    spec = TaskSpec(region="anywhere", objects=(18, 18), types=(4, 4))
    inside = sum(
        math.dist(e.position[:2], TEST_DISC_CENTRE_M) < TEST_DISC_RADIUS_M
        for _ in range(50)
        for e in sample_task(spec, rng).entities
    )
    assert inside > 0


def test_tasks_are_completable_and_the_expert_completes_them_with_valid_moves():
    rng = np.random.default_rng(2)
    spec = TaskSpec(type_slots=8, types=(8, 8), objects=(18, 18), region="anywhere")
    for _ in range(30):
        scene = sample_task(spec, rng)
        state = TaskState.of(scene)
        assert Feasibility(state.layout).completable(state)
        steps = demonstrate(scene, rng)
        assert len(steps) == 18
        for step in steps:
            assert step.state.is_valid(step.object, step.goal)
            rederived = TaskState.of(step.scene)  # the abstract state agrees with the geometry
            assert (rederived.remaining, rederived.occupied) == (step.state.remaining, step.state.occupied)
        last = steps[-1]
        assert TaskState.of(last.scene.move(last.object, last.goal)).done


def test_the_mobility_expert_takes_a_good_move_that_leaves_the_most_valid_moves():
    rng = np.random.default_rng(3)
    spec = TaskSpec(types=(4, 4), objects=(12, 12), region="anywhere")
    chose_apart = False  # some state where a random good move could leave fewer moves
    for _ in range(20):
        scene = sample_task(spec, rng)
        search = Feasibility(TaskState.of(scene).layout)
        for step in demonstrate(scene, rng, expert="mobility"):
            good = search.good_moves(step.state)
            left = {move: len(step.state.apply(*move).moves()) for move in good}
            assert (step.object, step.goal) in good
            assert left[(step.object, step.goal)] == max(left.values())
            chose_apart |= len(set(left.values())) > 1
    assert chose_apart


def test_the_generator_is_seeded():
    spec = TaskSpec()
    a = sample_task(spec, np.random.default_rng(7))
    b = sample_task(spec, np.random.default_rng(7))
    assert a == b


def test_a_stack_cap_keeps_every_stack_within_it_and_splits_uniformly():
    from collections import Counter

    from pickgraph.policy.generator import capped_composition, composition

    rng = np.random.default_rng(0)
    splits = Counter(tuple(capped_composition(6, 3, 3, rng)) for _ in range(7000))
    # The splits of 6 into 3 parts of 1..3: 7 of them, each drawn about 1000 times.
    assert len(splits) == 7 and all(sum(s) == 6 and max(s) <= 3 for s in splits)
    assert min(splits.values()) > 850 and max(splits.values()) < 1150
    spec = TaskSpec(types=(5, 5), objects=(18, 18), region="anywhere", max_stack=9)
    for seed in range(50):
        for draw in (sample_task, sample_unfiltered_task):
            scene = draw(spec, np.random.default_rng(seed))
            assert max(e.position[2] for e in (*scene.objects, *scene.goals)) < spec.table_z + 9 * spec.edge
    # Where the cap does not bind, the draws are the paper's: the same from the same generator state.
    for cap in (None, 18):
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        assert TaskSpec(max_stack=cap).stack_split(18, (1, 4), a) == composition(18, int(b.integers(1, 5)), b)
    with pytest.raises(ValueError, match="do not fit"):
        TaskSpec(max_stack=2).stack_split(18, (1, 4), rng)


def test_drawn_tasks_are_independent_draws_kept_when_completable():
    spec = TaskSpec(type_slots=4, types=(4, 4), objects=(12, 12), region="anywhere")
    rng = np.random.default_rng(4)
    for _ in range(20):
        scene = draw_completable_task(spec, rng)
        state = TaskState.of(scene)
        assert len(scene.objects) == 12 and Feasibility(state.layout).completable(state)
    # the draws it throws away: most independent draws of this size cannot be completed
    kept = 0
    for _ in range(200):
        state = TaskState.of(sample_unfiltered_task(spec, rng))
        kept += Feasibility(state.layout).completable(state)
    assert kept < 150
    rarely_completable = TaskSpec(type_slots=8, types=(8, 8), objects=(18, 18))  # ~1 % of draws
    with pytest.raises(ValueError, match="no completable task"):
        draw_completable_task(rarely_completable, np.random.default_rng(0), tries=1)
