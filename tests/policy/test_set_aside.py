"""Set-aside moves: the fewest that finish a task, the spots they go to, and tasks with spare cubes."""

from collections import deque

import numpy as np
import pytest

from pickgraph.policy.evaluation import play
from pickgraph.policy.generator import TaskSpec, sample_unfiltered_task
from pickgraph.policy.geometry import SceneError
from pickgraph.policy.guard import Avoid
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import Layout, TaskState
from pickgraph.policy.search import Feasibility
from pickgraph.policy.table import TableArea, free_spot
from tests.helpers import stacks


def _fewest_set_asides(layout: Layout, remaining: int, occupied: int) -> int | None:
    """The definition, by 0-1 breadth-first search over (remaining, occupied, set aside): any
    pickable object may be set aside at any time (cost 1), placements cost 0. None: impossible."""
    n_o, n_g = len(layout.object_types), len(layout.goal_types)
    all_goals = (1 << n_g) - 1
    if layout.misplaced_objects:
        return None
    start = (remaining, occupied, 0)
    best = {start: 0}
    queue = deque([start])
    while queue:
        rem, occ, aside = queue.popleft()
        cost = best[(rem, occ, aside)]
        if occ == all_goals:
            return cost
        blocking = rem & ~aside
        pickable = [
            o
            for o in range(n_o)
            if rem >> o & 1 and (aside >> o & 1 or not layout.object_blockers[o] & blocking)
        ]
        open_goals = [g for g in range(n_g) if not occ >> g & 1 and not layout.goal_supports[g] & ~occ]
        steps = [
            ((rem & ~(1 << o), occ | 1 << g, aside & ~(1 << o)), 0)
            for o in pickable
            for g in open_goals
            if layout.object_types[o] == layout.goal_types[g]
        ] + [((rem, occ, aside | 1 << o), 1) for o in pickable if not aside >> o & 1]
        for state, step in steps:
            if cost + step < best.get(state, 1 << 30):
                best[state] = cost + step
                (queue.appendleft if step == 0 else queue.append)(state)
    return None


def _random_task(rng: np.random.Generator):
    n = int(rng.integers(2, 8))
    spec = TaskSpec(type_slots=3, types=(1, 3), objects=(n, n), region="anywhere")
    return sample_unfiltered_task(spec, rng, spare=int(rng.integers(0, 3)) if n > 3 else 0)


def test_the_search_finds_the_fewest_set_asides_of_the_definition():
    rng = np.random.default_rng(3)
    needed = []
    for _ in range(200):
        state = TaskState.of(_random_task(rng))
        expected = _fewest_set_asides(state.layout, state.remaining, state.occupied)
        outlook = Feasibility(state.layout).outlook(state)
        assert outlook.exact and outlook.completable
        assert outlook.set_asides == expected
        needed.append(expected)
    assert needed.count(0) > 20 and max(needed) >= 3  # direct tasks and ones needing several


def test_good_moves_keep_the_fewest_and_a_good_set_aside_saves_one():
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(200):
        state = TaskState.of(_random_task(rng))
        search = Feasibility(state.layout)
        k = search.outlook(state).set_asides
        good = search.good_placements(state, k)
        for o, g in state.moves():
            after = state.apply(o, g)
            fewest = _fewest_set_asides(state.layout, after.remaining, after.occupied)
            assert ((o, g) in good) == (fewest == k)
        if not good:
            assert k > 0 and search.good_set_asides(state, k)
            checked += 1
    assert checked > 10


def test_guarded_episodes_finish_unfiltered_tasks_with_the_fewest_set_asides():
    planner = Planner.random(n_types=4, seed=2)
    rng = np.random.default_rng(8)
    spec = TaskSpec(type_slots=4, types=(3, 3), objects=(8, 8), region="anywhere")
    tasks = [sample_unfiltered_task(spec, rng, spare=int(rng.integers(0, 2))) for _ in range(30)]
    optimum = [Feasibility(TaskState.of(t).layout).outlook(TaskState.of(t)).set_asides for t in tasks]
    result = play(planner, tasks, guard=True)
    assert all(result.completed)
    assert result.set_asides == optimum
    assert sum(optimum) > 10


def test_a_set_aside_goes_to_a_free_table_spot_and_says_why():
    scene = stacks([[0, 1]], [[0, 1]])  # type 1 must wait for type 0, which is under it
    decision = Planner.random(n_types=4, seed=1).decide(scene)
    assert decision.action == "set_aside" and decision.object.id == "o1" and decision.goal is None
    assert "o1 is set aside to free o0" in decision.correction
    assert decision.outlook.set_asides == 1 and decision.outlook.exact and not decision.outlook.direct
    (x, y, z), _ = decision.target
    area = TableArea()
    assert area.workspace.x[0] < x < area.workspace.x[1] and area.workspace.y[0] < y < area.workspace.y[1]
    assert z == pytest.approx(scene.positions[:, 2].min())  # on the table
    others = np.delete(scene.positions[:, :2], 1, axis=0)
    assert np.linalg.norm(others - [x, y], axis=1).min() >= area.clearance_m


def test_a_cube_on_the_table_is_set_aside_somewhere_else():
    """A cube set aside from the table (to be picked anew) goes to another spot, not its own,
    which is always the nearest free one (the hardware protocol's episode 4 set one cube 38 times
    onto the spot it stood on)."""
    from pickgraph.policy.scene import Scene

    table = 0.2 + 0.01  # cube centres on the table
    positions = np.array(
        [[0.5, -0.12, table], [0.35, 0.15, table], [0.62, 0.15, table], [0.62, 0.15, table + 0.02]]
    )
    scene = Scene.from_arrays(
        ["o0", "o1", "g0", "g1"], 2, np.array([0, 1, 0, 1]), positions, np.tile([1.0, 0, 0, 0], (4, 1)), 0.02
    )
    area = TableArea()
    for obj in range(scene.n_objects):  # each stands 12 cm or more from the others: roomy where it is
        x, y, _ = free_spot(scene, obj, area)
        assert np.linalg.norm(scene.positions[obj, :2] - [x, y]) >= area.clearance_m


def test_a_full_table_has_no_free_spot():
    scene = stacks([[0, 1]], [[0, 1]])
    tiny = TableArea(clearance_m=0.5, preferred_clearance_m=0.6)
    assert free_spot(scene, 1, tiny) is None
    planner = Planner.random(n_types=4, seed=1)
    planner.table = tiny
    decision = planner.decide(scene)
    assert decision.refusal is not None and decision.refusal.code == "no_free_spot"
    assert decision.refusal.entity == "o1"


def test_spare_objects_stay_and_more_goals_than_objects_are_refused():
    spare = stacks([[0, 0], [1]], [[0, 1]])  # one type-0 cube is spare
    state = TaskState.of(spare)
    assert Feasibility(state.layout).outlook(state).set_asides == 0
    done = spare.move(1, 0).move(2, 1)
    assert TaskState.of(done).done  # o0 left over
    with pytest.raises(SceneError) as info:
        stacks([[0], [1]], [[0, 1, 1]]).validate(n_types=4)
    assert info.value.code == "goals_exceed_objects" and "type 1" in info.value.message


def test_the_budget_bounds_the_search_and_the_outlook_says_what_it_proved():
    rng = np.random.default_rng(0)
    spec = TaskSpec(type_slots=8, types=(8, 8), objects=(18, 18), region="anywhere")
    task = sample_unfiltered_task(spec, rng)
    state = TaskState.of(task)
    exact = Feasibility(state.layout).outlook(state)
    bounded = Feasibility(state.layout, budget=50).outlook(state)
    assert exact.exact and exact.set_asides > 2
    assert not bounded.exact and bounded.lower_bound <= exact.set_asides <= bounded.set_asides
    assert bounded.visited <= 51


def test_the_service_answers_a_set_aside_with_its_target_and_the_outlook(service_factory):
    from pickgraph.clients.client import PickgraphError
    from pickgraph.service.convert import graph_of
    from tests.helpers import client_for

    tiny = Planner.random(n_types=4, seed=1)
    tiny.table = TableArea(clearance_m=0.5, preferred_clearance_m=0.6)
    graph = graph_of(stacks([[0, 1]], [[0, 1]]))
    service, crowded = service_factory(), service_factory(planner_override=tiny)
    with client_for(service) as client:
        reply = client.decide(graph)
        assert (reply.status, reply.action, reply.object.id, reply.goal) == ("ok", "set_aside", "o1", None)
        assert reply.corrected and "set aside" in reply.correction
        assert reply.outlook.set_asides == 1 and not reply.outlook.direct and reply.outlook.exact
        assert reply.target.position[2] == pytest.approx(graph.entities[0].position[2])
        placing_only = client.decide(graph, set_aside=False)
        assert placing_only.status == "deadlock" and placing_only.outlook.set_asides == 1
        direct = client.decide(graph_of(stacks([[1, 0]], [[0, 1]])))
        assert direct.action == "place" and direct.target.position == direct.goal.position
        assert direct.outlook.direct
    with client_for(crowded) as client, pytest.raises(PickgraphError) as refused:
        client.decide(graph)
    assert refused.value.code == "no_free_spot" and refused.value.entity == "o1"


def test_moves_the_cell_cannot_carry_out_are_avoided():
    """A cell refuses a motion (e.g. no_clearance): the guard takes the next good move instead."""
    planner = Planner.random(n_types=4, seed=1)
    scene = stacks([[0], [0]], [[0]])  # two type-0 cubes, one goal: either placement finishes
    first = planner.decide(scene)
    other = "o1" if first.object.id == "o0" else "o0"
    refused = {(first.object.id, first.goal.id): "no_clearance: the hand passes 3 mm from o9"}
    second = planner.decide(scene, avoid=Avoid(refused))
    assert second.object.id == other and second.corrected and "no_clearance" in second.correction
    both = {**refused, (other, "g0"): "no_clearance"}
    # With no cube named in the way, none is moved from the table to the table again ...
    stuck = planner.decide(scene, avoid=Avoid(both))
    assert stuck.status == "deadlock" and "cannot carry out" in stuck.correction
    # ... unless the cell cleared the way for it: then it is set aside, to be picked anew.
    anew = planner.decide(scene, avoid=Avoid(both, clear_for=[other]))
    assert (anew.action, anew.object.id) == ("set_aside", other) and "picked anew" in anew.correction
    nowhere = {**both, (other, None): "no_free_spot"}
    assert planner.decide(scene, avoid=Avoid(nowhere, clear_for=[other])).status == "deadlock"
    # When the refusals name a pickable cube in the way, it is set aside to clear the way.
    cleared = planner.decide(scene, avoid=Avoid(both, blockers=[other]))
    assert cleared.action == "set_aside" and cleared.object.id == other and "in the way" in cleared.correction
    # A refused set-aside: another cube is set aside, or none can be.
    blocked = stacks([[0, 1], [0, 1]], [[0, 1]])
    aside = planner.decide(blocked)
    assert aside.action == "set_aside"
    again = planner.decide(blocked, avoid=Avoid({(aside.object.id, None): "unreachable"}))
    assert again.action == "set_aside" and again.object.id != aside.object.id
    # A set-aside refused at its spot: the same cube goes to another spot, clear of the refused one.
    elsewhere = planner.decide(blocked, avoid=Avoid(spots=[aside.target[0]]))
    assert elsewhere.object.id == aside.object.id
    gap = np.linalg.norm(np.subtract(elsewhere.target[0][:2], aside.target[0][:2]))
    assert gap >= TableArea().clearance_m


def test_the_service_avoids_the_moves_a_request_names(service_factory):
    from pickgraph.proto.messages import AvoidMove
    from pickgraph.service.convert import graph_of
    from tests.helpers import client_for

    graph = graph_of(stacks([[0], [0]], [[0]]))
    with client_for(service_factory()) as client:
        first = client.decide(graph)
        refused = AvoidMove(object=first.object.id, goal=first.goal.id, reason="no_clearance: o9")
        second = client.decide(graph, avoid=[refused])
        assert second.object.id != first.object.id and "no_clearance: o9" in second.correction


def test_a_cube_implied_by_the_executed_moves_is_inferred_and_flagged(service_factory):
    """A cube the cameras miss (hidden) but the loop put into a goal is added, flagged inferred, and
    a decision on it says so."""
    from pickgraph.looking import infer_placed
    from pickgraph.proto.messages import EntityMsg, SceneGraph
    from tests.helpers import client_for

    seen = SceneGraph(entities=[EntityMsg(id="c0", kind="object", type=1, position=(0.4, -0.1, 0.21))])
    placed = [(0, (0.5, 0.1, 0.21)), (1, (0.4, -0.1, 0.21))]  # the type-1 one is seen where it was put
    implied = infer_placed(seen, {0: 2, 1: 1}, placed, 0.02)
    assert [(e.type, e.position, e.inferred) for e in implied] == [(0, (0.5, 0.1, 0.21), True)]
    assert infer_placed(seen, {1: 1}, placed, 0.02) == []  # nothing missing: nothing invented
    goal = SceneGraph(entities=[EntityMsg(id="g0", kind="goal", type=0, position=(0.6, 0.1, 0.21))])
    hidden = EntityMsg(id="h", kind="object", type=0, position=(0.45, 0.05, 0.21), inferred=True)
    with client_for(service_factory()) as client:
        reply = client.decide(goal=goal, current=SceneGraph(entities=[hidden]))
    assert reply.object.id == "h" and reply.object.inferred and not reply.goal.inferred


def test_a_placed_cube_in_the_way_is_taken_out_and_held_back():
    """The only move left is refused because the hand would pass a cube already placed: that cube,
    on top of its goal stack, is set aside to clear the way (and the demo holds it back)."""
    from pickgraph.proto.messages import AvoidMove, SceneGraph
    from pickgraph.refusals import HeldBack
    from pickgraph.service.convert import graph_of, reply_of

    planner = Planner.random(n_types=4, seed=1)
    scene = stacks([[0], [1]], [[0], [1]]).move(0, 0)  # o0 placed in g0; o1 waits for g1
    refused = Avoid({("o1", "g1"): "no_clearance: passes o0"}, blockers=["o0"])
    decision = planner.decide(scene, avoid=refused)
    assert (
        decision.action == "set_aside" and decision.object.id == "o0" and "in the way" in decision.correction
    )
    held = HeldBack()
    goals = SceneGraph(entities=[e for e in graph_of(scene).entities if e.kind == "goal"])
    reply = reply_of(decision, model_id="m", instance="i", scores=False)
    refusal = AvoidMove(object="o1", goal="goal/g1", blocker="o0", reason="no_clearance")
    # A first set-aside spot of o0's own was refused too: it is not what o0 clears the way for, and
    # o0 moving must not end the hold (demo --rgbd 18x5 seed 29 put it back into g0 at once, 16 times).
    own = AvoidMove(object="o0", target=(0.6, 0.15, 0.21), blocker="o1", reason="no_clearance")
    held.hold(reply, goals, [refusal, own], graph_of(scene), scene.edge)
    after = graph_of(scene.moved(0, *decision.target))
    # o0 goes nowhere, and nothing of its type refills g0, until the refused cube o1 has moved.
    assert {(a.object, a.goal, a.stage) for a in held.avoid(after, scene.edge)} == {
        ("o0", None, "pick"),
        ("o0", "goal/g0", "place"),
    }
    done = graph_of(scene.moved(0, *decision.target).move(1, 1))
    assert held.avoid(done, scene.edge) == [] and held.held == []


def test_a_covered_cube_in_the_way_is_uncovered_top_down():
    """The cube a refusal names sits in its goal under another placed cube: the one on top is set
    aside first, then the cube in the way; each decision says which it clears."""
    planner = Planner.random(n_types=4, seed=1)
    scene = stacks([[0, 1], [2]], [[0, 1], [2]]).move(1, 1).move(0, 0)  # o0 in g0, o1 on it in g1
    refused = {("o2", "g2"): "no_clearance: passes o0"}
    first = planner.decide(scene, avoid=Avoid(refused, blockers=["o0"]))
    assert (first.action, first.object.id) == ("set_aside", "o1")
    assert "to uncover o0" in first.correction
    uncovered = scene.moved(1, *first.target)
    held = {**refused, ("o1", "g1"): "held back"}
    second = planner.decide(uncovered, avoid=Avoid(held, blockers=["o0"]))
    assert (second.action, second.object.id) == (
        "set_aside",
        "o0",
    ) and "it is in the way" in second.correction
    # Without a blocker named, nothing placed is taken apart.
    assert planner.decide(scene, avoid=Avoid(refused)).status == "deadlock"
    anew = planner.decide(scene, avoid=Avoid(refused, clear_for=["o2"]))
    assert (anew.action, anew.object.id) == ("set_aside", "o2") and "picked anew" in anew.correction


def test_an_object_the_cell_cannot_pick_is_never_chosen():
    """A refusal at the pick (the arm cannot reach or clear the cube itself) rules out every move of
    that cube: its placements and its set-aside."""
    from pickgraph.proto.messages import AvoidMove, DecideOptions
    from pickgraph.service.convert import avoid_of

    planner = Planner.random(n_types=4, seed=1)
    scene = stacks([[0], [0]], [[0]])
    first = planner.decide(scene)
    other = "o1" if first.object.id == "o0" else "o0"
    options = DecideOptions(avoid=[AvoidMove(object=first.object.id, stage="pick", reason="unreachable")])
    avoid = avoid_of(options)
    assert avoid is not None and avoid.unpickable == {first.object.id: "unreachable"} and not avoid.moves
    second = planner.decide(scene, avoid=avoid)
    assert second.object.id == other and "no move of it: unreachable" in second.correction
    blocked = stacks([[0, 1], [0, 1]], [[0, 1]])  # a set-aside is needed: not of the unpickable cube
    aside = planner.decide(blocked)
    again = planner.decide(blocked, avoid=Avoid(unpickable={aside.object.id: "no_clearance"}))
    assert again.action == "set_aside" and again.object.id != aside.object.id


def test_low_first_fills_the_lowest_good_goal():
    """build_order low_first: of the good placements, one into the lowest goal, whatever the
    network prefers; the network's pair stands when it is as low."""
    scene = stacks([[0], [0], [1]], [[1, 0], [0]]).move(2, 0)  # g1 (type 0) now open on g0; g2 below
    for seed in range(8):  # the network's pair: o1 -> g1 at seed 2, o0 -> g2 at seed 7
        planner = Planner.random(n_types=4, seed=seed)
        decision = planner.decide(scene, avoid=Avoid(low_first=True))
        assert decision.goal.id == "g2"
        raw = planner.decide(scene, guard=False)
        valid = TaskState.of(scene).is_valid(scene.ids.index(raw.object.id), int(raw.goal.id[1:]))
        if valid and raw.goal.id == "g1":
            assert "low first" in decision.correction
        elif valid:
            assert not decision.corrected


def test_refusals_stand_while_their_blocker_stays_and_defer_the_goals_that_would_wall_in():
    """A refused placement stands from step to step while its cube and its blocker stay put; while
    it stands, placements into the unfilled goals above its goal's level, within the hand's
    footprint, are deferred."""
    from pickgraph.proto.messages import AvoidMove, SceneGraph
    from pickgraph.refusals import StandingRefusals
    from pickgraph.service.convert import graph_of

    # Goal g0 alone at x = 0.35; a stack g1 (type 0) < g2 (type 1) at x = 0.41, 6 cm away.
    scene = stacks([[0], [1], [0]], [[0], [0, 1]])
    objects = SceneGraph(entities=[e for e in graph_of(scene).entities if e.kind == "object"])
    shown = SceneGraph(entities=[e for e in graph_of(scene).entities if e.kind == "goal"])
    refused = AvoidMove(object="o0", goal="goal/g0", blocker="o1", reason="no_clearance")
    standing = StandingRefusals(footprint=0.114)
    standing.add([refused, refused, AvoidMove(object="o2", goal="goal/g1", reason="no blocker")], objects)
    assert [(m.object, m.goal) for m in standing.moves(objects, scene.edge)] == [("o0", "goal/g0")]
    deferred = standing.deferred(objects, shown, scene.edge)
    assert {(m.object, m.goal) for m in deferred} == {("o1", "goal/g2")}  # above g0's level, 6 cm away
    narrower = StandingRefusals(footprint=0.05, refusals=standing.refusals)
    assert narrower.deferred(objects, shown, scene.edge) == []
    # The blocker moved: the refusal is gone, and so are the deferrals.
    moved = scene.moved(1, (0.6, 0.15, scene.objects[1].position[2]), scene.objects[1].orientation)
    after = SceneGraph(entities=[e for e in graph_of(moved).entities if e.kind == "object"])
    assert standing.moves(after, scene.edge) == [] and standing.deferred(after, shown, scene.edge) == []


def test_the_service_takes_the_build_order_and_the_cubes_cleared_for(service_factory):
    from pickgraph.proto.messages import AvoidMove
    from pickgraph.service.convert import graph_of
    from tests.helpers import client_for

    lower = graph_of(stacks([[0], [0], [1]], [[1, 0], [0]]).move(2, 0))
    refused = graph_of(stacks([[0], [0]], [[0]]))
    both = [AvoidMove(object=o, goal="g0", reason="no_clearance") for o in ("o0", "o1")]
    with client_for(service_factory()) as client:
        assert client.decide(lower, build_order="low_first").goal.id == "g2"
        assert client.decide(refused, avoid=both).status == "deadlock"
        anew = client.decide(refused, avoid=both, clear_for=["o1"])
        assert (anew.action, anew.object.id) == ("set_aside", "o1")
