"""The stacking rule, derived from geometry, on hand-built scenes."""

import numpy as np
import pytest

from pickgraph.policy.geometry import SceneError
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scenarios import pyramid_goals
from pickgraph.policy.scene import Entity, Scene
from pickgraph.policy.search import Feasibility, SearchBudgetExceeded
from pickgraph.proto.world import CUBE_EDGE_M
from tests.helpers import stacks


def test_only_the_top_of_a_stack_is_pickable_and_only_the_bottom_goal_is_open():
    scene = stacks([[0, 1, 2]], [[2, 1, 0]])
    state = TaskState.of(scene)
    assert state.pickable() == [2]  # o2 is the top of the object stack
    assert state.open_goals() == [0]  # g0 is the bottom of the goal stack
    assert state.moves() == [(2, 0)]
    assert state.reachability() == ([False, False, True], [True, False, False])


def test_reachability_needs_a_matching_type_on_the_other_side():
    scene = stacks([[0], [1]], [[1, 0]])
    state = TaskState.of(scene)
    obj_reach, goal_reach = state.reachability()
    assert obj_reach == [False, True]  # type 0 is pickable, but only a type-1 goal is open
    assert goal_reach == [True, False]


def test_a_type_mismatch_between_free_objects_and_open_goals_is_a_deadlock():
    scene = stacks([[1, 0]], [[1], [0]])
    state = TaskState.of(scene)
    assert state.moves() == [(1, 1)]
    scene2 = stacks([[0, 1]], [[0, 1]])
    state2 = TaskState.of(scene2)
    assert state2.moves() == [] and state2.deadlocked and not state2.done
    assert not Feasibility(state2.layout).completable(state2)


def test_placing_fills_the_goal_and_opens_the_one_above():
    scene = stacks([[1], [0]], [[0, 1]])
    state = TaskState.of(scene)
    assert state.moves() == [(1, 0)]
    after = scene.move(1, 0)
    derived = TaskState.of(after)
    assert (derived.remaining, derived.occupied) == (state.apply(1, 0).remaining, state.apply(1, 0).occupied)
    assert derived.placed() == [False, True] and derived.filled() == [True, False]
    assert derived.open_goals() == [1] and derived.moves() == [(0, 1)]
    final = TaskState.of(after.move(0, 1))
    assert final.done and not final.deadlocked


def test_an_object_in_a_goal_of_another_type_is_occupying_but_not_filling():
    scene = stacks([[1], [0]], [[0], [1]])
    wrong = scene.move(0, 0)  # the type-1 object into the type-0 goal
    state = TaskState.of(wrong)
    assert state.filled() == [False, False] and state.placed() == [False, False]
    assert 0 not in state.open_goals()
    assert not Feasibility(state.layout).completable(state)


def test_pyramid_goals_rest_on_two_goals():
    goals = pyramid_goals(0, (0.5, 0.1))
    objects = [Entity(f"o{k}", "object", 0, (0.4, -0.1, 0.21 + CUBE_EDGE_M * k)) for k in range(6)]
    scene = Scene(tuple(objects), tuple(goals))
    state = TaskState.of(scene)
    assert state.open_goals() == [0, 1, 2]
    assert state.layout.goal_supports[3] == 0b011 and state.layout.goal_supports[4] == 0b110
    half = state.apply(5, 0)
    assert half.open_goals() == [1, 2]  # g3 still needs g1
    both = half.apply(4, 1)
    assert 3 in both.open_goals() and 4 not in both.open_goals()
    assert Feasibility(state.layout).completable(state)


def test_the_search_finds_the_one_order_that_completes():
    # Two stacks: picking type 0 from the left first would bury the goal of type 1 under a 0.
    scene = stacks([[1, 0], [0]], [[0, 1, 0]])
    state = TaskState.of(scene)
    search = Feasibility(state.layout)
    assert sorted(state.moves()) == [(1, 0), (2, 0)]
    assert search.completable(state)
    assert search.good_moves(state) == [(1, 0)] or search.good_moves(state) == [(2, 0)]
    # whichever is good, the other walks into a deadlock
    bad = [m for m in state.moves() if m not in search.good_moves(state)]
    assert len(bad) == 1 and not search.completable(state.apply(*bad[0]))


def _plainly_completable(state: TaskState) -> bool:
    """The definition, with nothing incremental and no memo: some valid move leads to completion."""
    return state.done or any(_plainly_completable(state.apply(o, g)) for o, g in state.moves())


def _random_stacks(rng: np.random.Generator) -> Scene:
    """Object and goal stacks drawn independently (often not completable), a few cubes of 2-3 types."""
    types = rng.integers(0, int(rng.integers(2, 4)), size=int(rng.integers(3, 8))).tolist()
    goal_types = rng.permutation(types).tolist()

    def split(seq: list[int]) -> list[list[int]]:
        cuts = sorted(rng.choice(np.arange(1, len(seq)), size=int(rng.integers(0, 3)), replace=False))
        return [seq[a:b] for a, b in zip([0, *cuts], [*cuts, len(seq)], strict=True)]

    return stacks(split(types), split(goal_types))


def test_the_incremental_search_agrees_with_the_definition_on_random_states():
    rng = np.random.default_rng(3)
    checked = {True: 0, False: 0}
    for _ in range(150):
        state = TaskState.of(_random_stacks(rng))
        search = Feasibility(state.layout)
        while state.moves():
            expected = _plainly_completable(state)
            assert search.completable(state) == expected
            checked[expected] += 1
            moves = state.moves()
            state = state.apply(*moves[rng.integers(len(moves))])
    assert checked[True] > 50 and checked[False] > 50  # both answers were exercised


def test_the_search_budget_is_enforced():
    scene = stacks([[0] * 6, [0] * 6], [[0] * 6, [0] * 6])
    with pytest.raises(SearchBudgetExceeded):
        search = Feasibility(TaskState.of(scene).layout, budget=3)
        state = TaskState.of(scene)
        # a completable state's first path is 12 deep: more than 3 states
        search.completable(state)


@pytest.mark.parametrize(
    ("scene", "code", "entity"),
    [
        (stacks([[0, 1]], [[0, 0]]), "goals_exceed_objects", "g0"),
        (stacks([[0, 7]], [[0, 7]]), "type_out_of_range", "o1"),
        (
            Scene(
                (Entity("o0", "object", 0, (float("nan"), 0, 0.21)),),
                (Entity("g0", "goal", 0, (0.5, 0, 0.21)),),
            ),
            "non_finite",
            "o0",
        ),
        (
            Scene(
                (Entity("o0", "object", 0, (0.4, 0, 0.21)), Entity("o1", "object", 0, (0.401, 0, 0.21))),
                (Entity("g0", "goal", 0, (0.5, 0, 0.21)), Entity("g1", "goal", 0, (0.6, 0, 0.21))),
            ),
            "overlap",
            "o1",
        ),
        (
            Scene((Entity("x", "object", 0, (0.4, 0, 0.21)),), (Entity("x", "goal", 0, (0.5, 0, 0.21)),)),
            "duplicate_id",
            "x",
        ),
        (
            Scene(
                (Entity("o0", "object", 0, (0.4, 0, 0.21), (0, 0, 0, 0)),),
                (Entity("g0", "goal", 0, (0.5, 0, 0.21)),),
            ),
            "bad_orientation",
            "o0",
        ),
    ],
)
def test_bad_scenes_are_refused_naming_the_entity(scene, code, entity):
    with pytest.raises(SceneError) as info:
        scene.validate(n_types=5)
    assert info.value.code == code
    assert info.value.entity == entity
