"""The evaluation metrics, on scripted policies whose scores are known."""

import numpy as np
import pytest

from pickgraph.policy.evaluation import play, replay_scores
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.search import Feasibility
from tests.helpers import ScriptedPolicy, stacks


def expert(state, scene):
    return Feasibility(state.layout).good_moves(state)[0]


def invalid(state, scene):
    covered = [o for o in range(len(scene.objects)) if o not in state.pickable() and state.remaining >> o & 1]
    if covered:
        return covered[0], state.open_goals()[0]
    o = state.pickable()[0]
    wrong = [g for g in range(len(scene.goals)) if (o, g) not in state.moves()]
    return o, wrong[0]


def valid_but_careless(state, scene):
    """A valid move that walks into a deadlock whenever there is one."""
    good = Feasibility(state.layout).good_moves(state)
    bad = [m for m in state.moves() if m not in good]
    return (bad or good)[0]


@pytest.fixture(scope="module")
def tasks():
    rng = np.random.default_rng(3)
    return [
        sample_task(TaskSpec(type_slots=4, types=(4, 4), objects=(12, 12), region="anywhere"), rng)
        for _ in range(20)
    ]


def test_the_expert_scores_one_everywhere(tasks):
    replay, strict = replay_scores(ScriptedPolicy(expert), tasks, np.random.default_rng(0))
    episodes = play(ScriptedPolicy(expert), tasks, guard=False)
    eoe, completed = episodes.accuracy, episodes.completed
    assert replay == strict == eoe == [1.0] * len(tasks)
    assert all(completed)


def test_an_always_invalid_policy_scores_zero(tasks):
    replay, strict = replay_scores(ScriptedPolicy(invalid), tasks, np.random.default_rng(0))
    episodes = play(ScriptedPolicy(invalid), tasks, guard=False)
    eoe, completed = episodes.accuracy, episodes.completed
    assert replay == strict == eoe == [0.0] * len(tasks)
    assert not any(completed)


def test_end_of_episode_counts_every_move_after_the_first_error_as_wrong():
    scene = stacks([[0, 0, 0, 0]], [[0], [0], [0], [0]])
    calls = {"n": 0}

    def wrong_at_third(state, scene):
        calls["n"] += 1
        return invalid(state, scene) if calls["n"] == 3 else expert(state, scene)

    episodes = play(ScriptedPolicy(wrong_at_third), [scene], guard=False)
    eoe, completed = episodes.accuracy, episodes.completed
    assert eoe == [0.5]  # two right, then the third and fourth count as wrong
    assert completed == [False]


def test_the_papers_metrics_forgive_a_valid_move_into_a_deadlock_and_ours_do_not():
    scene = stacks([[1, 0], [0]], [[0, 1, 0]])  # one of the two first moves deadlocks
    policy = ScriptedPolicy(valid_but_careless)
    replay, strict = replay_scores(policy, [scene], np.random.default_rng(0))
    episodes = play(policy, [scene], guard=False)
    eoe, completed = episodes.accuracy, episodes.completed
    assert replay == [1.0] and eoe == [1.0]
    assert strict[0] < 1.0
    assert completed == [False]
