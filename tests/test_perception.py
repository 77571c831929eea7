"""The ``hsv`` perception plugin on frames drawn by the cells' ray-casting camera."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pickgraph.plugins import registry
from pickgraph.plugins.perception.hsv import HsvDepthPerception
from pickgraph.plugins.sim.camera import RayCastCamera, default_camera
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.scenarios import pyramid_goals
from pickgraph.proto import messages as m
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn, yaw_quaternion
from pickgraph.proto.plugins import PerceptionPlugin
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M
from pickgraph.service.convert import graph_of
from tests.conftest import client_for

NOISY = RayCastCamera(default_camera(), colour_noise=2.0, depth_noise_m=0.0005)


def cube(name: str, t: int, x: float, y: float, level: int = 0, yaw: float = 0.0, table: float = TABLE_Z_M):
    z = table + CUBE_EDGE_M * (level + 0.5)
    return m.EntityMsg(id=name, kind="object", type=t, position=(x, y, z), orientation=yaw_quaternion(yaw))


def yaw_of(entity: m.EntityMsg) -> float:
    rotation = quaternion_to_matrix(entity.orientation)
    return math.atan2(rotation[1, 0], rotation[0, 0])


def assert_read_back(truth: list[m.EntityMsg], seen: list[m.EntityMsg], tol_m: float = 3e-3) -> None:
    """Every true cube is seen once, with its type, within ``tol_m`` and 3 degrees of yaw."""
    assert len(seen) == len(truth), (truth, seen)
    for t in truth:
        close = [s for s in seen if np.linalg.norm(np.subtract(s.position, t.position)) < tol_m]
        assert len(close) == 1, (t, seen)
        assert close[0].type == t.type
        assert abs(math.degrees(wrap_quarter_turn(yaw_of(close[0]) - yaw_of(t)))) < 3.0


def test_stacks_and_lone_cubes_are_read_back_with_types_positions_and_yaws():
    truth = [
        cube("a", 0, 0.45, -0.05, 0, yaw=0.3),
        cube("b", 2, 0.45, -0.05, 1, yaw=-0.4),
        cube("c", 1, 0.45, -0.05, 2, yaw=0.1),
        cube("d", 3, 0.60, 0.08, 0, yaw=0.7),
        cube("e", 4, 0.38, 0.10, 0),
        cube("f", 4, 0.38, 0.10, 1, yaw=0.2),  # the same type on itself: told apart by height
    ]
    seen = HsvDepthPerception(types=5).perceive(NOISY.render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities)
    assert all(e.kind == "object" for e in seen.entities)


@pytest.mark.parametrize("size", [(640, 480), (2560, 1920)])
def test_a_stack_reaching_up_near_the_camera_keeps_its_layers(size):
    """Near the camera, or in a larger image, a side face spans many pixels: its height changes
    little from one pixel to the next, yet it must not pass for a top face (it is steep, not level)."""
    rng = np.random.default_rng(2)
    types = [0, 1, 4, 3, 0, 1, 4, 3, 0, 1, 4, 0, 1, 3, 4, 0]
    truth = [cube(f"o{k}", t, 0.5, -0.18, k, yaw=rng.uniform(-0.7, 0.7)) for k, t in enumerate(types)]
    camera = RayCastCamera(default_camera(*size), *size, colour_noise=2.0, depth_noise_m=0.0005)
    seen = HsvDepthPerception(types=5).perceive(camera.render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities)


def test_a_pyramid_of_one_type_is_split_into_its_cubes():
    goals = pyramid_goals(0, (0.5, 0.05))
    truth = [m.EntityMsg(id=g.id, kind="object", type=g.type, position=g.position) for g in goals]
    seen = HsvDepthPerception(types=5).perceive(NOISY.render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities)


def test_an_empty_table_is_an_empty_scene():
    assert HsvDepthPerception().perceive(NOISY.render(m.SceneGraph(entities=[]))).entities == []


def test_the_table_height_is_measured_in_the_frame():
    camera = RayCastCamera(default_camera(), table_z=0.26, colour_noise=2.0, depth_noise_m=0.0005)
    truth = [cube("a", 1, 0.5, 0.0, 0, table=0.26), cube("b", 2, 0.5, 0.0, 1, table=0.26)]
    seen = HsvDepthPerception(types=5).perceive(camera.render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities)


def test_a_frame_without_depth_is_refused():
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    blind = RgbdFrame(frame.colour, np.zeros_like(frame.depth), frame.camera)
    with pytest.raises(ValueError, match="table"):
        HsvDepthPerception().perceive(blind)


def test_generated_tasks_are_read_back_nearly_whole():
    """Tasks of the policy's generator: occlusion may hide a cube now and then, nothing is invented."""
    rng = np.random.default_rng(5)
    spec = TaskSpec(type_slots=5, types=(4, 4), objects=(8, 8), region="anywhere")
    perception = HsvDepthPerception(types=5)
    true, found, seen_total = 0, 0, 0
    for _ in range(6):
        graph = graph_of(sample_task(spec, rng))
        for kind in ("object", "goal"):
            truth = [e for e in graph.entities if e.kind == kind]
            seen = perception.perceive(NOISY.render(m.SceneGraph(entities=truth), rng)).entities
            true += len(truth)
            seen_total += len(seen)
            found += sum(
                any(
                    s.type == t.type and np.linalg.norm(np.subtract(s.position, t.position)) < 5e-3
                    for s in seen
                )
                for t in truth
            )
    assert found / true >= 0.95 and found / seen_total >= 0.98, (true, found, seen_total)


def test_hsv_is_an_installed_perception_plugin():
    plugin = registry.load("perception", "hsv", types=5)
    assert isinstance(plugin, PerceptionPlugin)
    with pytest.raises(ValueError, match="types"):
        registry.load("perception", "hsv", types=99)


def test_the_service_decides_from_two_pictures(service_factory):
    """The goal configuration and the current cubes as RGB-D frames, perceived by ``hsv``.

    Of the two valid first moves only one keeps the task completable: the type-1 cube on top of the
    type-0 one goes into the lone type-1 goal (moving the other type-1 cube there instead leaves the
    type-0 goal under the last type-1 goal with its type-0 cube buried). The guard must find it.
    """
    service = service_factory(perception=HsvDepthPerception(types=5), instance="hsv")
    goal = [cube("g0", 0, 0.62, 0.1, 0), cube("g1", 1, 0.62, 0.1, 1), cube("g2", 1, 0.45, 0.1, 0)]
    current = [cube("o0", 1, 0.40, -0.1, 0), cube("o1", 0, 0.55, -0.08, 0), cube("o2", 1, 0.55, -0.08, 1)]
    goal_frame, current_frame = (NOISY.render(m.SceneGraph(entities=e)) for e in (goal, current))
    with client_for(service) as client:
        reply = client.decide(goal=goal_frame, current=current_frame)
    assert reply.status == "ok" and reply.object is not None and reply.goal is not None
    assert np.allclose(reply.object.position, current[2].position, atol=3e-3)
    assert np.allclose(reply.goal.position, goal[2].position, atol=3e-3)
    assert reply.timings_ms.perceive > 0


def test_the_shipped_example_frames_show_the_example_scenes():
    """pickgraph/examples/rgbd: the 4-cube example scenes as the default camera sees them."""
    from pickgraph.clients.inputs import load_frame

    examples = Path(__file__).resolve().parents[1] / "pickgraph" / "examples"
    perception = HsvDepthPerception(types=5)
    for name, scene in (("goal", "goal_configuration_4.json"), ("current", "current_4.json")):
        rgbd = examples / "rgbd"
        frame = load_frame(rgbd / f"{name}_colour.png", rgbd / f"{name}_depth.png", rgbd / "camera.json")
        truth = m.SceneGraph.model_validate_json((examples / scene).read_bytes()).entities
        assert_read_back(truth, perception.perceive(frame).entities)


def test_float_depth_in_metres_and_colours_of_no_type():
    """Depth as float32 metres (NaN: no measurement) reads the same; a grey or white cube is no type."""
    truth = [cube("a", 1, 0.45, 0.0), cube("b", 3, 0.55, 0.05, yaw=0.4)]
    frame = NOISY.render(m.SceneGraph(entities=[*truth, cube("w", 0, 0.6, -0.1)]))
    stray = np.any(frame.colour != NOISY.render(m.SceneGraph(entities=truth)).colour, axis=-1)
    colour = frame.colour.copy()
    colour[stray] = colour[stray].max(axis=-1, keepdims=True)  # the third cube turned grey
    metres = frame.depth.astype(np.float32) / 1000.0
    metres[:5] = np.nan  # a few rows without measurement
    as_float = RgbdFrame(colour, metres, frame.camera, depth_unit_m=1.0)
    assert_read_back(truth, HsvDepthPerception(types=5).perceive(as_float).entities)
