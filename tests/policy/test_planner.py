"""The planner's cascade, its statuses and the guard."""

import numpy as np
import pytest

from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.geometry import SceneError
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.search import Feasibility
from tests.helpers import stacks


@pytest.fixture(scope="module")
def untrained():
    return Planner.random(n_types=4, seed=1)


def test_done_and_deadlock_statuses(untrained):
    done = stacks([[0]], [[0]]).move(0, 0)
    assert untrained.decide(done).status == "done"
    # No placement is valid: raw, a deadlock; guarded, the type-1 cube on top is set aside.
    blocked = stacks([[0, 1]], [[0, 1]])
    stuck = untrained.decide(blocked, guard=False)
    assert stuck.status == "deadlock" and stuck.object is None and stuck.goal is None
    freed = untrained.decide(blocked)
    assert (freed.status, freed.action, freed.object.id, freed.goal) == ("ok", "set_aside", "o1", None)
    # An object in a goal of another type can never be undone: a deadlock even for the guard.
    wrong = stacks([[1], [0]], [[0], [1]]).move(0, 0)
    lost = untrained.decide(wrong)
    assert lost.status == "deadlock" and lost.outlook is not None and not lost.outlook.completable


def test_raw_decisions_are_the_argmax_of_each_gnn(untrained):
    scene = sample_task(TaskSpec(type_slots=4, types=(4, 4), objects=(10, 10)), np.random.default_rng(0))
    d = untrained.decide(scene, guard=False)
    assert d.status == "ok" and not d.corrected
    assert d.object.id == max(d.object_scores, key=d.object_scores.get)
    assert d.goal.id == max(d.goal_scores, key=d.goal_scores.get)
    assert set(d.object_scores) == {o.id for o in scene.objects}
    assert all(0.0 <= p <= 1.0 for p in (*d.object_scores.values(), *d.goal_scores.values()))


def test_the_guard_only_returns_moves_that_keep_the_task_completable(untrained):
    rng = np.random.default_rng(5)
    scenes = [sample_task(TaskSpec(type_slots=4, types=(4, 4), objects=(12, 12)), rng) for _ in range(40)]
    raw = untrained.decide_batch(scenes, guard=False)
    guarded = untrained.decide_batch(scenes, guard=True)
    n_corrected = 0
    for scene, r, g in zip(scenes, raw, guarded, strict=True):
        state = TaskState.of(scene)
        o = [e.id for e in scene.objects].index(g.object.id)
        goal = [e.id for e in scene.goals].index(g.goal.id)
        assert state.is_valid(o, goal)
        assert Feasibility(state.layout).completable(state.apply(o, goal))
        if g.corrected:
            n_corrected += 1
            assert g.correction
        else:
            assert (g.object.id, g.goal.id) == (r.object.id, r.goal.id)
    assert n_corrected > 0  # an untrained network errs, so the guard had work to do


def test_a_batch_answers_each_scene_as_alone(untrained):
    rng = np.random.default_rng(6)
    scenes = [sample_task(TaskSpec(type_slots=4, objects=(2, 12)), rng) for _ in range(8)]
    batch = untrained.decide_batch(scenes)
    for scene, d in zip(scenes, batch, strict=True):
        alone = untrained.decide(scene)
        assert (d.object.id, d.goal.id) == (alone.object.id, alone.goal.id)
        assert d.object_scores == pytest.approx(alone.object_scores, abs=1e-5)


def test_a_type_beyond_the_model_is_refused(untrained):
    with pytest.raises(SceneError) as info:
        untrained.decide(stacks([[4]], [[4]]))
    assert info.value.code == "type_out_of_range"


def test_the_numpy_inference_equals_the_torch_network():
    import torch

    from pickgraph.policy.inference import numpy_sage

    planner = Planner.load()
    x = np.random.default_rng(0).normal(size=(3, 9, planner.feature_width)).astype(np.float32)
    mask = np.ones((3, 9), np.float32)
    mask[1, 6:] = 0.0
    mask[2, 1:] = 0.0  # a graph of one node: no neighbour
    for net in (planner.policy.gnn_obj, planner.policy.gnn_goal):
        with torch.no_grad():
            expected = net(torch.from_numpy(x), torch.from_numpy(mask)).numpy()
        forward = numpy_sage(net)
        assert np.allclose(forward(x, mask) * mask, expected * mask, atol=1e-4)
        assert np.allclose(forward(x[:1], mask[:1]), expected[:1], atol=1e-4)  # the single-graph path
