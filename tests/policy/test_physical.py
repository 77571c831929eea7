"""Physically impossible scenes are refused naming the entity; the rule holds for any cube size."""

import math

import numpy as np
import pytest

from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.geometry import SceneError, Workspace
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scene import Entity, Scene
from pickgraph.proto.geometry import yaw_quaternion

Z0 = 0.21


def _refusal(scene: Scene, workspace: Workspace | None = None) -> tuple[str, str | None]:
    with pytest.raises(SceneError) as info:
        scene.validate(n_types=5, workspace=workspace)
    return info.value.code, info.value.entity


def test_a_goal_with_nothing_under_it_is_floating():
    objects = (Entity("o0", "object", 0, (0.4, 0, Z0)), Entity("o1", "object", 0, (0.45, 0, Z0)))
    goals = (Entity("g0", "goal", 0, (0.5, 0.1, Z0)), Entity("g1", "goal", 0, (0.6, 0.1, Z0 + 0.06)))
    assert _refusal(Scene(objects, goals)) == ("floating", "g1")
    resting = (goals[0], Entity("g1", "goal", 0, (0.5, 0.1, Z0 + 0.02)))
    Scene(objects, resting).validate(n_types=5)  # on the goal under it: fine


def test_an_object_resting_on_a_goal_only_is_floating():
    """Goals are places, not cubes: an object cannot stand on an empty goal."""
    objects = (Entity("o0", "object", 0, (0.4, 0, Z0)), Entity("o1", "object", 0, (0.5, 0.1, Z0 + 0.02)))
    goals = (Entity("g0", "goal", 0, (0.5, 0.1, Z0)), Entity("g1", "goal", 0, (0.5, 0.1, Z0 + 0.02)))
    assert _refusal(Scene(objects, goals)) == ("floating", "o1")


def test_interpenetrating_cubes_are_refused_and_touching_ones_are_not():
    goals = (Entity("g0", "goal", 0, (0.6, 0.1, Z0)), Entity("g1", "goal", 0, (0.6, -0.1, Z0)))
    side = (Entity("o0", "object", 0, (0.4, 0, Z0)), Entity("o1", "object", 0, (0.42, 0, Z0)))
    Scene(side, goals).validate(n_types=5)  # faces touching, one edge apart
    # Turned by 45° the second cube's corner reaches 0.71 edge from its centre: 4 mm into the first.
    turned = (side[0], Entity("o1", "object", 0, (0.42, 0, Z0), yaw_quaternion(math.pi / 4)))
    assert _refusal(Scene(turned, goals)) == ("interpenetrating", "o1")
    half = (side[0], Entity("o1", "object", 0, (0.415, 0, Z0)))
    assert _refusal(Scene(half, goals)) == ("interpenetrating", "o1")


def test_cubes_off_the_table_are_refused_before_anything_overflows():
    goals = (Entity("g0", "goal", 0, (0.5, 0.1, Z0)),)
    far = (Entity("o0", "object", 0, (3.5e38, 0, Z0)),)
    assert _refusal(Scene(far, goals), Workspace()) == ("outside_workspace", "o0")
    planner = Planner.random(n_types=5)
    with pytest.raises(SceneError, match="outside the table"):
        planner.decide(Scene(far, goals))
    inside = (Entity("o0", "object", 0, (0.69, -0.19, Z0)),)
    Scene(inside, goals).validate(n_types=5, workspace=Workspace())


def test_objects_may_lie_anywhere_on_the_table_and_goals_only_in_the_workspace():
    """A knocked cube 4.5 cm outside the workspace is still on the table: planned on, and picked."""
    goals = (Entity("g0", "goal", 0, (0.5, 0.1, Z0)),)
    knocked = (Entity("o0", "object", 0, (0.5, -0.245, Z0)),)
    scene = Scene(knocked, goals)
    scene.validate(n_types=5, workspace=Workspace())
    decision = Planner.random(n_types=5).decide(scene)
    assert decision.status == "ok" and decision.object is not None and decision.object.id == "o0"
    off_table = (Entity("o0", "object", 0, (0.5, -0.6, Z0)),)
    assert _refusal(Scene(off_table, goals), Workspace()) == ("outside_workspace", "o0")
    far_goal = (Entity("g0", "goal", 0, (0.5, -0.245, Z0)),)
    assert _refusal(Scene(knocked, far_goal), Workspace()) == ("outside_workspace", "g0")


def _about_x(degrees: float) -> tuple[float, float, float, float]:
    half = math.radians(degrees) / 2
    return (math.cos(half), math.sin(half), 0.0, 0.0)


@pytest.mark.parametrize("kind", ["object", "goal"])
def test_a_cube_on_an_edge_is_refused_and_one_on_any_face_is_not(kind):
    other = "goal" if kind == "object" else "object"
    spare = Entity(f"{other[0]}0", other, 0, (0.4, 0.0, Z0))
    for degrees, refused in ((45, True), (11, True), (9, False), (90, False), (180, False), (-88, False)):
        cube = Entity(f"{kind[0]}1", kind, 0, (0.6, 0.1, Z0), _about_x(degrees))
        scene = Scene((cube,), (spare,)) if kind == "object" else Scene((spare,), (cube,))
        if refused:
            assert _refusal(scene) == ("tilted", cube.id), degrees
        else:
            scene.validate(n_types=5)
    assert np.allclose(scene.tilt_deg(), [2.0, 0.0], atol=1e-6) or np.allclose(
        scene.tilt_deg(), [0.0, 2.0], atol=1e-6
    )


def test_quaternions_near_unit_length_are_normalised_and_others_refused():
    goals = (Entity("g0", "goal", 0, (0.5, 0.1, Z0)),)
    near = Scene((Entity("o0", "object", 0, (0.4, 0, Z0), (1.005, 0.0, 0.0, 0.0)),), goals)
    near.validate(n_types=5)
    assert np.allclose(near.orientations[0], [1, 0, 0, 0]) and near.object(0).orientation == (1, 0, 0, 0)
    for q in ((2.0, 0.0, 0.0, 0.0), (0.98, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)):
        scene = Scene((Entity("o0", "object", 0, (0.4, 0, Z0), q),), goals)
        assert _refusal(scene) == ("bad_orientation", "o0"), q
    # Normalising keeps the rotation: a yaw sent at length 1.008 is the same yaw.
    yawed = np.array(yaw_quaternion(0.3)) * 1.008
    scene = Scene.from_arrays(
        ["o0", "g0"],
        1,
        np.array([0, 0]),
        np.array([[0.4, 0, Z0], [0.5, 0.1, Z0]]),
        np.stack([yawed, [1, 0, 0, 0]]),
    )
    assert np.allclose(scene.orientations[0], yaw_quaternion(0.3))


def test_a_scene_without_goals_has_its_own_status():
    objects = (Entity("o0", "object", 0, (0.4, 0, Z0)),)
    assert Planner.random(n_types=5).decide(Scene(objects, ())).status == "no_goals"
    filled = Scene(objects, (Entity("g0", "goal", 0, (0.4, 0, Z0)),))
    assert Planner.random(n_types=5).decide(filled).status == "done"


@pytest.mark.parametrize("edge", [0.02, 0.025, 0.03, 0.04, 0.05])
def test_stacks_are_derived_alike_at_every_cube_size(edge):
    """The same task drawn with cubes of ``edge``: the same precedence, and the same features."""
    reference = sample_task(TaskSpec(objects=(12, 12), region="anywhere"), np.random.default_rng(1))
    state = TaskState.of(reference)
    scaled = Scene.from_arrays(
        reference.ids,
        reference.n_objects,
        reference.types,
        _scaled(reference.positions, edge / 0.02),
        reference.orientations,
        edge,
    )
    scaled.validate(n_types=5)
    derived = TaskState.of(scaled)
    assert derived.layout == state.layout and derived.pickable() == state.pickable()
    from pickgraph.policy.features import encode

    assert np.allclose(encode(scaled, derived, 5), encode(reference, state, 5), atol=1e-5)


def test_a_wrong_edge_breaks_the_stacks():
    """Without its edge a 4 cm scene is read with 2 cm tolerances: no cube rests on another."""
    reference = sample_task(TaskSpec(objects=(12, 12), region="anywhere"), np.random.default_rng(1))
    positions = _scaled(reference.positions, 2.0)
    wrong = Scene.from_arrays(
        reference.ids, reference.n_objects, reference.types, positions, reference.orientations
    )
    with pytest.raises(SceneError) as info:
        wrong.validate(n_types=5)
    assert info.value.code == "floating"


def _scaled(positions: np.ndarray, factor: float) -> np.ndarray:
    centre = np.array([0.5, 0.0, 0.2])
    return centre + (positions - centre) * factor


def test_a_reply_never_carries_a_non_finite_number():
    from pydantic import ValidationError

    from pickgraph.policy.planner import Decision
    from pickgraph.service.convert import reply_of

    entity = Entity("o0", "object", 0, (0.4, 0, Z0))
    goal = Entity("g0", "goal", 0, (0.5, 0, Z0))
    broken = Decision(
        "ok", entity, goal, {"o0": float("nan")}, {"g0": 0.5}, target=(goal.position, goal.orientation)
    )
    with pytest.raises(ValidationError):
        reply_of(broken, model_id="m", instance="i", scores=True)
    fine = Decision("ok", entity, goal, {"o0": 0.9}, {"g0": 0.5}, target=(goal.position, goal.orientation))
    assert reply_of(fine, model_id="m", instance="i", scores=True).object_scores == {"o0": 0.9}


def test_the_service_takes_the_cube_edge_from_its_cell_or_the_scene():
    """A 4 cm scene sent without its edge: refused by a 2 cm cell (no cube rests on another),
    planned by a 4 cm cell, and by any cell when the scene graph carries cube_edge_m."""
    from pickgraph.clients.client import PickgraphClient, PickgraphError
    from pickgraph.proto.cell import CellDescription
    from pickgraph.service.convert import graph_of
    from pickgraph.service.server import PlannerService
    from pickgraph.service.settings import ServiceSettings
    from tests.helpers import endpoint, free_port, unique_fleet

    low, high = 0.22, 0.26  # centres of 4 cm cubes on the table (0.2) and on one of them
    big = Scene(
        (Entity("o0", "object", 0, (0.45, -0.05, low)), Entity("o1", "object", 1, (0.45, -0.05, high))),
        (Entity("g0", "goal", 1, (0.55, 0.05, low)), Entity("g1", "goal", 0, (0.55, 0.05, high))),
    )
    bare = graph_of(big)
    tagged = bare.model_copy(update={"cube_edge_m": 0.04})
    planner = Planner.random(n_types=4, seed=1)
    for edge in (0.02, 0.04):
        settings = ServiceSettings(fleet=unique_fleet(), instance="cell", listen=(endpoint(free_port()),))
        cell = CellDescription(cube_edge_m=edge)
        with (
            PlannerService(planner, settings, cell=cell) as service,
            PickgraphClient(fleet=settings.fleet, connect=list(settings.listen), timeout=5.0) as client,
        ):
            assert client.decide(tagged).object.id == "o1"
            if edge == 0.02:
                with pytest.raises(PickgraphError) as refused:
                    client.decide(bare)
                assert refused.value.code == "floating"
            else:
                assert client.decide(bare).object.id == "o1"
            del service
