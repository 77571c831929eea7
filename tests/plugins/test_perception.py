"""The ``hsv`` perception plugin on frames drawn by the cells' ray-casting camera."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from pickgraph.plugins import registry
from pickgraph.plugins.perception.hsv import HsvDepthPerception
from pickgraph.plugins.sim.camera import RayCastCamera, default_camera, under_light
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.scenarios import pyramid_goals
from pickgraph.proto import messages as m
from pickgraph.proto.cell import CellDescription, TypeColour, look_at
from pickgraph.proto.errors import ProtocolError
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.geometry import quaternion_to_matrix, wrap_quarter_turn, yaw_quaternion
from pickgraph.proto.plugins import PerceptionPlugin
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M
from pickgraph.service.convert import graph_of
from tests.helpers import client_for

NOISY = RayCastCamera(default_camera(), colour_noise=2.0, depth_noise_m=0.0005)


def low_camera(width: int = 640, height: int = 480) -> RayCastCamera:
    """The cells' camera before the cell description: lower and nearer, so that stacks hide more of
    each other and side faces near it span many pixels."""
    focal = 0.9 * width
    return RayCastCamera(
        m.CameraInfo(
            intrinsics=m.Intrinsics(fx=focal, fy=focal, cx=width / 2, cy=height / 2),
            pose=look_at((0.5, -0.42, TABLE_Z_M + 0.45), (0.5, 0.0, TABLE_Z_M)),
        ),
        width,
        height,
        colour_noise=2.0,
        depth_noise_m=0.0005,
    )


def cube(
    name: str,
    t: int,
    x: float,
    y: float,
    level: int = 0,
    yaw: float = 0.0,
    table: float = TABLE_Z_M,
    edge: float = CUBE_EDGE_M,
):
    z = table + edge * (level + 0.5)
    return m.EntityMsg(id=name, kind="object", type=t, position=(x, y, z), orientation=yaw_quaternion(yaw))


def yaw_of(entity: m.EntityMsg) -> float:
    rotation = quaternion_to_matrix(entity.orientation)
    return math.atan2(rotation[1, 0], rotation[0, 0])


def assert_read_back(
    truth: list[m.EntityMsg], seen: list[m.EntityMsg], tol_m: float = 3e-3, yaw_tol_deg: float = 3.0
) -> None:
    """Every true cube is seen once, with its type, within ``tol_m`` and ``yaw_tol_deg``."""
    assert len(seen) == len(truth), (truth, seen)
    for t in truth:
        close = [s for s in seen if np.linalg.norm(np.subtract(s.position, t.position)) < tol_m]
        assert len(close) == 1, (t, seen)
        assert close[0].type == t.type
        assert abs(math.degrees(wrap_quarter_turn(yaw_of(close[0]) - yaw_of(t)))) < yaw_tol_deg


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


@pytest.mark.parametrize("size", [(640, 480), pytest.param((2560, 1920), marks=pytest.mark.slow)])
def test_a_stack_reaching_up_near_the_camera_keeps_its_layers(size):
    """Near the camera, or in a larger image, a side face spans many pixels: its height changes
    little from one pixel to the next, yet it must not pass for a top face (it is steep, not level)."""
    rng = np.random.default_rng(2)
    types = [0, 1, 4, 3, 0, 1, 4, 3, 0, 1, 4, 0, 1, 3, 4, 0]
    truth = [cube(f"o{k}", t, 0.5, -0.18, k, yaw=rng.uniform(-0.7, 0.7)) for k, t in enumerate(types)]
    seen = HsvDepthPerception(types=5).perceive(low_camera(*size).render(m.SceneGraph(entities=truth)))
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

    examples = Path(__file__).resolve().parents[2] / "pickgraph" / "examples"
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


def stack(name: str, types: list[int], x: float, y: float, yaws_deg: list[float], edge: float = CUBE_EDGE_M):
    return [
        cube(f"{name}{k}", t, x, y, k, math.radians(yaw), edge=edge)
        for k, (t, yaw) in enumerate(zip(types, yaws_deg, strict=True))
    ]


def test_a_cube_seen_in_pieces_behind_another_stack_is_one_cube():
    """Generated task 1 (12 cubes, 4 types), as the earlier low camera saw it: the stack in front
    hides the middle of a red side face of the stack behind; the piece right of it was read as a
    phantom red cube 18 mm behind (and the task refused with count_mismatch)."""
    behind_xy, front_xy = (0.5429412544001553, 0.158573127820543), (0.5469261071042502, 0.10513958345007324)
    behind = stack(
        "b", [0, 4, 4, 0, 3, 1, 3], *behind_xy, [-71.149, 68.877, 29.359, -52.118, -49.938, -44.447, 169.887]
    )
    front = stack("f", [0, 4, 4, 4, 3], *front_xy, [53.252, -64.934, -114.017, -76.645, 68.982])
    truth = behind + front
    seen = HsvDepthPerception(n_types=5).perceive(low_camera().render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities, tol_m=6e-3, yaw_tol_deg=6.0)


@pytest.mark.parametrize("height", [2, 6, 12, 18])
def test_stacks_of_mixed_yaws_are_one_cube_each_at_every_height(height):
    """The generator makes stacks up to its task size (18 cubes) with a random yaw per cube; the
    default camera sees them whole at the back corners of the workspace and in front. (A covered
    cube in a tall stack may show only a few dozen side-face pixels: yaws within 5°.)"""
    rng = np.random.default_rng(height)
    truth = []
    for name, (x, y) in zip("abc", [(0.32, 0.18), (0.68, 0.18), (0.5, -0.15)], strict=True):
        types = rng.integers(0, 5, height).tolist()
        truth += stack(name, types, x, y, rng.uniform(0.0, 360.0, height).tolist())
    reading = HsvDepthPerception(n_types=5).read(NOISY.render(m.SceneGraph(entities=truth)))
    assert reading.cut == []
    assert_read_back(truth, reading.graph().entities, yaw_tol_deg=5.0)


@pytest.mark.parametrize(("u", "v"), [(0.0, 240.0), (320.0, 0.0), (320.0, 479.0)])
def test_a_cube_cut_by_the_picture_edge_is_left_out_and_reported(u, v):
    """A cube whose top face's centre lies on the picture's border (left, top, bottom). At the
    bottom the seen half put it 10 mm off; now it is left out of the graph and reported as cut."""
    camera = default_camera()
    rotation = quaternion_to_matrix(camera.pose.orientation)
    k = camera.intrinsics
    ray = rotation @ np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
    origin = np.asarray(camera.pose.position)
    top_centre = origin + ray * (TABLE_Z_M + CUBE_EDGE_M - origin[2]) / ray[2]
    whole = cube("whole", 2, 0.5, 0.0)
    cut = cube("cut", 1, float(top_centre[0]), float(top_centre[1]))
    reading = HsvDepthPerception(n_types=5).read(NOISY.render(m.SceneGraph(entities=[whole, cut])))
    assert_read_back([whole], reading.graph().entities)
    assert len(reading.cut) == 1 and reading.cut[0].type == 1 and reading.cut[0].cut


SCENE_OF_EVERY_TYPE = [
    *(cube(f"lone{t}", t, 0.36 + 0.04 * t, -0.1 + 0.02 * (t % 2), yaw=0.2 * t) for t in range(8)),
    *stack("s", [4, 7, 0, 6], 0.45, 0.1, [0.0, 30.0, 10.0, 70.0]),
    *stack("r", [3, 5, 1, 2], 0.6, 0.08, [15.0, 50.0, 5.0, 80.0]),
]


@pytest.mark.parametrize(
    ("kelvin", "brightness"), [(3000, 1.0), (3600, 1.0), (4500, 1.0), (6500, 1.0), (3000, 0.4), (6500, 0.4)]
)
def test_every_palette_type_is_read_under_warm_cold_and_dim_light(kelvin, brightness):
    """All eight palette colours, white-balanced from the table. Without white balance a warm
    light (3600 K) loses magenta and mixes up red, orange and yellow."""
    frame = under_light(NOISY.render(m.SceneGraph(entities=SCENE_OF_EVERY_TYPE)), kelvin, brightness)
    seen = HsvDepthPerception(n_types=8).perceive(frame)
    assert_read_back(SCENE_OF_EVERY_TYPE, seen.entities)


def test_without_white_balance_a_warm_light_loses_types():
    """The test above can fail: the same scene at 3600 K, not balanced, is misread."""
    frame = under_light(NOISY.render(m.SceneGraph(entities=SCENE_OF_EVERY_TYPE)), 3600, 1.0)
    seen = HsvDepthPerception(n_types=8, white_balance=False).perceive(frame).entities
    read = sum(
        any(s.type == t.type and np.linalg.norm(np.subtract(s.position, t.position)) < 3e-3 for s in seen)
        for t in SCENE_OF_EVERY_TYPE
    )
    assert read < len(SCENE_OF_EVERY_TYPE) - 2


@pytest.mark.parametrize("edge", [0.025, 0.04, 0.05])
def test_cubes_of_the_cells_edge_are_read_back(edge):
    """The cube edge comes from the cell description: stacks and lone cubes of 2.5 to 5 cm."""
    cell = CellDescription.default().model_copy(update={"cube_edge_m": edge})
    camera = RayCastCamera(default_camera(), colour_noise=2.0, depth_noise_m=0.0005, cell=cell)
    scale = edge / CUBE_EDGE_M
    truth = [
        *stack("a", [0, 2, 1, 3], 0.5 - 0.06 * scale, 0.0, [10.0, 40.0, 70.0, 20.0], edge=edge),
        cube("b", 4, 0.5 + 0.05 * scale, -0.08, yaw=0.5, edge=edge),
        *stack("c", [1, 1], 0.5 + 0.06 * scale, 0.09, [0.0, 30.0], edge=edge),
    ]
    seen = HsvDepthPerception(cell=cell, n_types=5).perceive(camera.render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities, tol_m=3e-3 * scale)


def test_the_palette_comes_from_the_cell():
    """Two types of colours not in the default palette; the old option name ``types`` still works."""
    palette = [TypeColour(name="teal", rgb=(0, 128, 128)), TypeColour(name="pink", rgb=(250, 80, 160))]
    cell = CellDescription.default().with_palette(palette)
    camera = RayCastCamera(default_camera(), colour_noise=2.0, depth_noise_m=0.0005, cell=cell)
    truth = [cube("a", 0, 0.45, 0.0), cube("b", 1, 0.55, 0.05, yaw=0.4), cube("c", 1, 0.55, 0.05, 1)]
    seen = HsvDepthPerception(cell=cell).perceive(camera.render(m.SceneGraph(entities=truth)))
    assert_read_back(truth, seen.entities)
    with pytest.raises(ValueError, match=r"1\.\.2"):
        HsvDepthPerception(cell=cell, n_types=3)
    assert HsvDepthPerception(types=3).n_types == 3


KNOWN_CUBES = [cube(f"k{t}", t, 0.36 + 0.04 * t, 0.05 * (t % 2), yaw=0.1 * t) for t in range(8)]


def test_calibration_learns_the_palette_under_the_pictures_light():
    """One picture, under a warm dim light (3200 K, 0.7), of one cube per type of a cell whose
    colours are not the default palette's: the learnt hues are the cubes' (within 4°), and the
    learnt cell reads a new scene of those types under the warm light and under a cold one."""
    from pickgraph.plugins.perception.calibrate import learn_palette

    palette = [
        TypeColour(name="teal", rgb=(0, 128, 128)),
        TypeColour(name="pink", rgb=(250, 80, 160)),
        TypeColour(name="lime", rgb=(150, 220, 30)),
    ]
    true_cell = CellDescription.default().with_palette(palette)
    camera = RayCastCamera(default_camera(), colour_noise=2.0, depth_noise_m=0.0005, cell=true_cell)
    known = KNOWN_CUBES[:3]
    warm = under_light(camera.render(m.SceneGraph(entities=known)), 3200, 0.7)
    cell = learn_palette(warm, m.SceneGraph(entities=known), CellDescription.default(), ["a", "b", "c"])
    assert [c.name for c in cell.palette] == ["a", "b", "c"]
    for learnt, true in zip(cell.palette, palette, strict=True):
        assert abs((learnt.hue_deg - true.hue_deg + 180.0) % 360.0 - 180.0) < 4.0, (learnt, true)
    scene = [cube("a", 0, 0.45, 0.0), cube("b", 1, 0.55, 0.05, yaw=0.4), cube("c", 2, 0.55, 0.05, 1)]
    perception = HsvDepthPerception(cell=cell)
    for kelvin, brightness in ((3200, 0.7), (6500, 1.0)):
        frame = under_light(camera.render(m.SceneGraph(entities=scene)), kelvin, brightness)
        assert_read_back(scene, perception.perceive(frame).entities)


def test_pickgraph_calibrate_writes_a_cell_file_and_refuses_two_types_of_one_colour(tmp_path):
    import cv2

    from pickgraph.cli import main
    from pickgraph.proto.cell import load_cell

    frame = NOISY.render(m.SceneGraph(entities=KNOWN_CUBES[:3]))
    cv2.imwrite(str(tmp_path / "c.png"), frame.colour[..., ::-1])
    cv2.imwrite(str(tmp_path / "d.png"), frame.depth)
    (tmp_path / "camera.json").write_text(frame.camera.model_dump_json())
    (tmp_path / "cubes.json").write_text(m.SceneGraph(entities=KNOWN_CUBES[:3]).model_dump_json())
    files = ["--colour", "c.png", "--depth", "d.png", "--camera", "camera.json"]
    arguments = [str(tmp_path / a) if a.endswith((".png", ".json")) else a for a in files]
    out = tmp_path / "cell.json"
    assert (
        main(
            [
                "calibrate",
                *arguments,
                "--cubes",
                str(tmp_path / "cubes.json"),
                "--names",
                "r,g,b",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert [c.name for c in load_cell(out).palette] == ["r", "g", "b"]
    # Both cubes are red; the file says they are types 0 and 1.
    twice_red = [
        KNOWN_CUBES[0],
        KNOWN_CUBES[0].model_copy(update={"id": "other", "type": 1, "position": (0.5, 0.1, 0.21)}),
    ]
    frame = NOISY.render(m.SceneGraph(entities=[KNOWN_CUBES[0], twice_red[1].model_copy(update={"type": 0})]))
    cv2.imwrite(str(tmp_path / "c.png"), frame.colour[..., ::-1])
    cv2.imwrite(str(tmp_path / "d.png"), frame.depth)
    (tmp_path / "cubes.json").write_text(m.SceneGraph(entities=twice_red).model_dump_json())
    bad = tmp_path / "bad.json"
    assert main(["calibrate", *arguments, "--cubes", str(tmp_path / "cubes.json"), "--out", str(bad)]) == 2
    assert not bad.exists()


# --- several views of one instant ----------------------------------------------------------------

HIDDEN = [*stack("t", [0, 1, 2, 3] * 3, 0.5, -0.05, [7.0 * k for k in range(12)]), cube("h", 4, 0.5, 0.02)]
"""A 12-cube stack with a lone cube 7 cm behind it, where the fixed camera cannot see it."""


def wrist_picture(scene: list[m.EntityMsg], cell: CellDescription | None = None):
    cell = cell or CellDescription.default()

    def take(camera: str, link_pose: m.Pose) -> RgbdFrame:
        return RayCastCamera.of(cell, camera, link_pose, colour_noise=2.0, depth_noise_m=0.0005).render(
            m.SceneGraph(entities=scene)
        )

    return take


def test_looking_again_from_the_wrist_finds_a_cube_hidden_behind_a_stack():
    from pickgraph.looking import look_again

    perception = HsvDepthPerception(n_types=5)
    fixed = NOISY.render(m.SceneGraph(entities=HIDDEN))
    assert len(perception.perceive(fixed).entities) == 12  # the fixed camera alone misses one
    expected = {t: sum(e.type == t for e in HIDDEN) for t in range(5)}
    result = look_again(perception, [("fixed", fixed)], wrist_picture(HIDDEN), perception.cell, expected)
    assert result.complete and result.looks, result
    graph = result.graph
    assert_read_back(HIDDEN, graph.entities, yaw_tol_deg=5.0)
    views = result.views
    hidden = next(e.id for e in graph.entities if e.type == 4)
    assert "fixed" not in views[hidden] and views[hidden]
    assert any("fixed" in v and len(v) > 1 for v in views.values())  # seen by both: merged once


def test_looking_again_looks_first_under_a_cube_that_rests_on_nothing_seen():
    """Behind a tall stack the fixed camera sees the top of a 3-cube stack and not the two under
    it: the first wrist look goes to that column, and it is read whole."""
    from pickgraph.looking import look_again

    scene = [
        *stack("t", [0, 1, 2, 3] * 3, 0.5, -0.05, [7.0 * k for k in range(12)]),
        *stack("b", [4, 4, 1], 0.5, 0.1, [0, 20, 40]),
    ]
    perception = HsvDepthPerception(n_types=5)
    fixed = NOISY.render(m.SceneGraph(entities=scene))
    seen = perception.perceive(fixed).entities
    assert len(seen) < len(scene) and any(e.type == 1 and e.position[2] > 0.24 for e in seen)
    expected = {t: sum(e.type == t for e in scene) for t in range(5)}
    result = look_again(perception, [("fixed", fixed)], wrist_picture(scene), perception.cell, expected)
    assert result.complete, result
    first = re.match(r"wrist#1: looked toward \(([-\d.]+), ([-\d.]+), ([-\d.]+)\)", result.looks[0])
    assert first, result.looks
    assert np.allclose([float(v) for v in first.groups()], (0.5, 0.1, 0.225), atol=0.002), result.looks
    assert_read_back(scene, result.graph.entities, yaw_tol_deg=5.0)


def test_looking_again_says_what_is_still_in_doubt_when_the_poses_run_out():
    from pickgraph.looking import look_again

    perception = HsvDepthPerception(n_types=5)
    fixed = NOISY.render(m.SceneGraph(entities=HIDDEN))
    expected = {t: sum(e.type == t for e in HIDDEN) + (t == 2) for t in range(5)}  # one too many
    result = look_again(
        perception, [("fixed", fixed)], wrist_picture(HIDDEN), perception.cell, expected, max_looks=3
    )
    assert not result.complete and result.doubts == ["type 2: 3 seen, 4 expected"]
    assert len(result.looks) == 3


def test_a_cube_cut_in_one_view_and_whole_in_another_counts_once():
    from pickgraph.plugins.perception.fusion import perceive_views

    camera = default_camera()
    rotation, k = quaternion_to_matrix(camera.pose.orientation), camera.intrinsics
    ray = rotation @ np.array([0.0, (479.0 - k.cy) / k.fy, 1.0])
    origin = np.asarray(camera.pose.position)
    top_centre = origin + ray * (TABLE_Z_M + CUBE_EDGE_M - origin[2]) / ray[2]
    scene = [cube("cut", 1, float(top_centre[0]), float(top_centre[1])), cube("whole", 2, 0.5, 0.0)]
    fixed = NOISY.render(m.SceneGraph(entities=scene))
    from pickgraph.looking import wrist_link_poses

    pose = wrist_link_poses(CellDescription.default(), "wrist", np.asarray(scene[0].position), 0.3)[0]
    wrist = wrist_picture(scene)("wrist", pose)
    fused = perceive_views(HsvDepthPerception(n_types=5), [("fixed", fixed), ("wrist", wrist)])
    assert fused.cut == []
    assert_read_back(scene, fused.graph().entities, yaw_tol_deg=5.0)


def test_a_sliver_of_a_cube_guessed_off_is_still_that_cube():
    """A wrist view that sees 12 pixels of a cube guesses its centre 10.9 mm off (the hidden part
    unknown): within 0.8 edges of the cube another view saw whole, of its type, it is that cube;
    a cube of another type that near is still a disagreement."""
    from pickgraph.plugins.perception.fusion import ViewsDisagree, fuse
    from pickgraph.plugins.perception.hsv import Reading, SeenCube

    whole = SeenCube(1, np.array([0.42, -0.15, 0.21]), 0.1, 900)
    sliver = SeenCube(1, np.array([0.4299, -0.1549, 0.21]), 0.3, 12)
    views = [
        ("fixed", Reading([whole], [], 0.2, (1.0, 1.0, 1.0))),
        ("wrist", Reading([sliver], [], 0.2, (1.0, 1.0, 1.0))),
    ]
    fused = fuse(views, CUBE_EDGE_M)
    assert len(fused.cubes) == 1 and fused.cubes[0].views == ["fixed", "wrist"]
    assert np.linalg.norm(fused.cubes[0].position - whole.position) < 0.0002
    other = SeenCube(2, np.array([0.4249, -0.1549, 0.21]), 0.3, 12)
    with pytest.raises(ViewsDisagree):
        fuse([views[0], ("wrist", Reading([other], [], 0.2, (1.0, 1.0, 1.0)))], CUBE_EDGE_M)


def test_a_cut_piece_where_a_whole_cube_is_seen_is_no_doubt():
    """A wrist view's sliver of a tall stack, cut by its border and read a layer off (another
    type), where the fixed view saw a whole cube: no doubt; elsewhere it stays a doubt."""
    from pickgraph.plugins.perception.fusion import fuse
    from pickgraph.plugins.perception.hsv import Reading, SeenCube

    whole = SeenCube(4, np.array([0.392, -0.031, 0.31]), 0.1, 900)
    misread = SeenCube(0, np.array([0.3925, -0.0312, 0.31]), 0.3, 40, cut=True)
    elsewhere = SeenCube(0, np.array([0.45, -0.031, 0.21]), 0.3, 40, cut=True)
    gains = (1.0, 1.0, 1.0)
    fused = fuse(
        [
            ("fixed", Reading([whole], [], 0.2, gains)),
            ("wrist", Reading([], [misread, elsewhere], 0.2, gains)),
        ],
        CUBE_EDGE_M,
    )
    assert [c.type for c in fused.cubes] == [4]
    assert fused.cut == [("wrist", elsewhere)]


def test_views_that_disagree_are_refused():
    from pickgraph.plugins.perception.fusion import ViewsDisagree, perceive_views

    perception = HsvDepthPerception(n_types=5)
    one = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    other = NOISY.render(m.SceneGraph(entities=[cube("a", 3, 0.5, 0.0)]))
    with pytest.raises(ViewsDisagree, match="type 1") as caught:
        perceive_views(perception, [("fixed", one), ("later", other)])
    assert caught.value.code == "views_disagree" and set(caught.value.views) == {"fixed", "later"}
    raised = RayCastCamera(default_camera(), table_z=0.26).render(m.SceneGraph(entities=[]))
    with pytest.raises(ViewsDisagree, match="table"):
        perceive_views(perception, [("fixed", one), ("raised", raised)])


def _frame_set_request(views):
    """A FrameWriter holding ``views`` ((frame, camera_name or None, link_pose or None) each) and
    the FrameSet of their headers."""
    from pickgraph.proto.frames import FrameWriter

    writer = FrameWriter()
    frame_set = m.FrameSet(
        frames=[writer.add(f, camera_name=name, link_pose=pose) for f, name, pose in views]
    )
    return writer, frame_set


def test_the_service_perceives_a_frame_set_naming_the_cells_wrist_camera(service_factory):
    """The fixed frame sends its camera; the wrist frame names the cell's wrist camera and gives its
    link's pose, and the service places it. The reply says which views saw each cube."""
    from pickgraph.looking import wrist_link_poses

    service = service_factory(perception=HsvDepthPerception(n_types=5), instance="views")
    fixed = NOISY.render(m.SceneGraph(entities=HIDDEN))
    pose = wrist_link_poses(CellDescription.default(), "wrist", np.array([0.5, 0.0, 0.3]), 0.55)[0]
    wrist = wrist_picture(HIDDEN)("wrist", pose)
    with client_for(service) as client:
        reply = client.perceive_views([(fixed, None, None), (wrist, "wrist", pose)])
    assert_read_back(HIDDEN, reply.scene.entities, yaw_tol_deg=5.0)
    assert reply.views is not None and set(reply.views) == {e.id for e in reply.scene.entities}
    assert {"frames.frames.0", "wrist"} <= {v for seen_by in reply.views.values() for v in seen_by}


@pytest.mark.parametrize("fault", ["no_link_pose", "disagree", "unknown_camera"])
def test_the_service_refuses_frame_sets_that_cannot_be_one_instant(service_factory, fault):
    from pickgraph.clients.client import PickgraphError
    from pickgraph.looking import wrist_link_poses
    from pickgraph.proto.transport import FRAMES_ENCODING

    service = service_factory(perception=HsvDepthPerception(n_types=5), instance="views")
    fixed = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    pose = wrist_link_poses(CellDescription.default(), "wrist", np.array([0.5, 0.0, 0.21]), 0.3)[0]
    scene = [cube("a", 3 if fault == "disagree" else 1, 0.5, 0.0)]
    wrist = wrist_picture(scene)("wrist", pose)
    name = "ceiling" if fault == "unknown_camera" else "wrist"
    writer, frame_set = _frame_set_request(
        [(fixed, None, None), (wrist, name, None if fault == "no_link_pose" else pose)]
    )
    goal = m.SceneGraph(entities=[m.EntityMsg(id="g", kind="goal", type=1, position=(0.6, 0.1, 0.21))])
    request = m.DecideRequest(goal=goal, current=frame_set)
    expected = {
        "no_link_pose": "missing_link_pose",
        "disagree": "views_disagree",
        "unknown_camera": "unknown_camera",
    }
    with client_for(service) as client, pytest.raises(PickgraphError) as caught:
        client._call("decide", writer.encode(request), FRAMES_ENCODING, m.DecideReply)
    assert caught.value.code == expected[fault]
    assert caught.value.field is not None and caught.value.field.startswith("current")


def test_the_service_decides_from_a_frame_set(service_factory):

    service = service_factory(perception=HsvDepthPerception(n_types=5), instance="views")
    current = [cube("o0", 1, 0.40, -0.1, 0)]
    goal = m.SceneGraph(entities=[m.EntityMsg(id="g", kind="goal", type=1, position=(0.6, 0.1, 0.21))])
    view = (NOISY.render(m.SceneGraph(entities=current)), None, None)
    with client_for(service) as client:
        reply = client.decide(goal=goal, current=[view, view])  # two views of one instant
    assert reply.status == "ok" and reply.object is not None
    assert np.allclose(reply.object.position, current[0].position, atol=3e-3)


def test_a_frame_header_needs_a_camera_or_a_camera_name():
    from pydantic import ValidationError

    blob = m.BlobRef(offset=0, length=0)
    with pytest.raises(ValidationError, match="camera or camera_name"):
        m.FrameHeader(width=4, height=4, colour=blob, depth=blob)
    assert m.FrameHeader(width=4, height=4, colour=blob, depth=blob, camera_name="fixed").camera is None


# --- bounded by construction (issue 21): what no table scene can be, and frames that stress hsv ---


def _user_frame() -> RgbdFrame:
    """Issue 21's frame: float32 depth in millimetres declared as metres (640x480)."""
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    return RgbdFrame(frame.colour, frame.depth.astype(np.float32), frame.camera, depth_unit_m=1.0)


def _peak_bytes(call) -> tuple[int, object]:
    """The peak of traced allocations while ``call()`` runs, and what it returned or raised."""
    import tracemalloc

    tracemalloc.start()
    try:
        out = call()
    except ValueError as exc:
        out = exc
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, out


def test_depth_in_the_wrong_unit_costs_hsv_no_more_than_the_frame():
    """Read directly (no service checks), the frame that took 24 GB is no table scene: every depth
    is past MAX_DEPTH_M, so no measurement."""
    import time

    frame = _user_frame()
    start = time.perf_counter()
    peak, out = _peak_bytes(lambda: HsvDepthPerception().read(frame))
    assert isinstance(out, ValueError) and "table" in str(out)
    assert time.perf_counter() - start < 1.0
    assert peak < 4 * frame.depth.nbytes


def test_adversarial_cube_pixels_stay_within_the_budgets():
    """Blocks of palette colours at random cube heights over most of the picture: thousands of
    would-be cubes in every type and layer. Refused (or read) within the memory bound and in well
    under a second of work."""
    import time

    from pickgraph.plugins.perception.hsv import MEMORY_BYTES_PER_PIXEL

    base = NOISY.render(m.SceneGraph(entities=[]))
    rng = np.random.default_rng(0)
    palette = np.array([c.rgb for c in CellDescription.default().palette], np.uint8)
    metres = base.depth.astype(np.float32) * np.float32(base.depth_unit_m)
    for side, share in ((1, 0.95), (3, 0.8), (16, 0.8)):
        blocks = (base.height // side + 1, base.width // side + 1)
        lift = (rng.integers(1, 20, blocks) * CUBE_EDGE_M).astype(np.float32) * (rng.random(blocks) < share)
        lifted = np.kron(lift, np.ones((side, side), np.float32))[: base.height, : base.width]
        painted = np.kron(palette[rng.integers(0, len(palette), blocks)], np.ones((side, side, 1), np.uint8))
        colour = np.where((lifted > 0)[..., None], painted[: base.height, : base.width], base.colour)
        frame = RgbdFrame(colour.astype(np.uint8), metres - lifted, base.camera, depth_unit_m=1.0)
        start = time.thread_time()
        peak, out = _peak_bytes(lambda frame=frame: HsvDepthPerception().read(frame))
        assert time.thread_time() - start < 1.5, side
        assert peak < MEMORY_BYTES_PER_PIXEL * base.width * base.height + (8 << 20), (side, peak)
        assert isinstance(out, ValueError) and "not a" in str(out), (side, out)


def test_footprints_are_the_same_on_the_grid_and_without_it():
    """The sparse patches are the dense grid's, in the same order; points kilometres apart cost no
    grid as wide as they are."""
    from pickgraph.plugins.perception.hsv import grouping

    rng = np.random.default_rng(2)
    for _ in range(60):
        xy = rng.normal(0.5, float(rng.choice([0.01, 0.05, 0.2])), (int(rng.integers(1, 300)), 2))
        dense = grouping.footprints(xy, CUBE_EDGE_M)
        cells = np.floor(xy / (CUBE_EDGE_M / 8)).astype(np.int64)
        count, of_point = grouping._sparse_patches(cells - cells.min(axis=0) + 1)
        sparse = [np.flatnonzero(of_point == k) for k in range(1, count)]
        assert len(dense) == len(sparse) and all(
            np.array_equal(a, b) for a, b in zip(dense, sparse, strict=True)
        )
    far = np.concatenate([rng.normal(0.5, 0.01, (200, 2)), rng.uniform(-1e6, 1e6, (200, 2))])
    peak, groups = _peak_bytes(lambda: grouping.footprints(far, CUBE_EDGE_M))
    assert sum(len(g) for g in groups) == 400 and peak < 4 << 20


def _checked(frame: RgbdFrame, **header_changes):
    """``frame`` through a frames payload (its header's ``a__b`` set to the value given) and the
    service's checks (``scene_frame``): the frame, or the ProtocolError."""
    from pickgraph.proto.frames import decode_frames
    from tests.frame_cases import perceive_payload

    def change(header: dict) -> None:
        for path, value in header_changes.items():
            node = header
            *steps, last = path.split("__")
            for step in steps:
                node = node[step]
            node[last] = value

    try:
        message, frames = decode_frames(m.PerceiveRequest, perceive_payload(frame, change))
        return frames.scene_frame(message.frame, "frame", CellDescription.default())
    except ProtocolError as error:
        return error


@pytest.mark.parametrize(
    ("depth", "unit", "code", "words"),
    [
        ("mm_float", 1.0, "bad_depth", "millimetres declared as metres"),
        ("mm", 1.0, "bad_depth", "millimetres declared as metres"),
        ("m_float", 0.001, "bad_depth", "metres declared as millimetres"),
        ("zero", 0.001, "bad_depth", "no measured pixel"),
        ("nan", 1.0, "bad_depth", "no measured pixel"),
        ("noise", 1.0, "bad_depth", "noise"),
        ("counts", 0.001, "bad_depth", "measured pixels lie within"),
        ("mm", 1e-9, "bad_depth", "no depth camera"),
        ("mm", 0.0, "bad_depth", "greater than 0"),
    ],
)
def test_depth_that_cannot_show_a_table_scene_is_refused_naming_the_field(depth, unit, code, words):
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    rng = np.random.default_rng(0)
    metres = frame.depth.astype(np.float32) * np.float32(0.001)
    values = {
        "mm_float": metres * np.float32(1e3),
        "mm": frame.depth,
        "m_float": metres,
        "zero": np.zeros_like(frame.depth),
        "nan": np.full(frame.depth.shape, np.nan, np.float32),
        "noise": rng.uniform(0.05, 5.0, frame.depth.shape).astype(np.float32),
        "counts": rng.integers(0, 65536, frame.depth.shape).astype(np.uint16),
    }[depth]
    error = _checked(RgbdFrame(frame.colour, values, frame.camera, depth_unit_m=1.0), depth_unit_m=unit)
    assert isinstance(error, ProtocolError) and error.code == code, error
    assert error.field.startswith("depth") or error.field.startswith("frame.depth"), error.field
    assert words in error.message


@pytest.mark.parametrize(
    ("changes", "code", "field"),
    [
        ({"camera__intrinsics__fx": 0.0}, "bad_intrinsics", "frame.camera.intrinsics.fx"),
        ({"camera__intrinsics__fy": -600.0}, "bad_intrinsics", "frame.camera.intrinsics.fy"),
        ({"camera__intrinsics__cx": -1.0}, "bad_intrinsics", "frame.camera.intrinsics.cx"),
        ({"camera__intrinsics__cy": 481.0}, "bad_intrinsics", "frame.camera.intrinsics.cy"),
        ({"camera__intrinsics__fx": 1.0}, "bad_intrinsics", "frame.camera.intrinsics.fx"),  # 179 degrees
        (
            {"camera__pose__orientation": [0.0, 0.0, 0.0, 0.0]},
            "bad_orientation",
            "frame.camera.pose.orientation",
        ),
        (
            {"camera__pose__orientation": [0.0, 2.0, 0.0, 0.0]},
            "bad_orientation",
            "frame.camera.pose.orientation",
        ),
        ({"width": 5000}, "image_too_large", "frame.width"),
        ({"colour__length": 7}, "bad_frame", "frame.colour"),
    ],
)
def test_cameras_and_arrays_that_cannot_be_are_refused_naming_the_field(changes, code, field):
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    error = _checked(frame, **changes)
    assert isinstance(error, ProtocolError), error
    assert (error.code, error.field) == (code, field), error


def test_a_good_frame_passes_and_a_nearly_unit_camera_quaternion_is_normalised():
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    checked = _checked(frame)
    assert isinstance(checked, RgbdFrame) and checked.camera == frame.camera
    q = [1.005 * v for v in frame.camera.pose.orientation]
    checked = _checked(frame, camera__pose__orientation=q)
    assert isinstance(checked, RgbdFrame)
    assert np.linalg.norm(checked.camera.pose.orientation) == pytest.approx(1.0, abs=1e-12)
    assert len(HsvDepthPerception().perceive(checked).entities) == 1


def test_a_marker_like_frame_with_few_measured_pixels_passes_the_checks():
    """Sparse depth (a few measured pixels) is no noise: the plugin decides what it shows."""
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    sparse = np.zeros_like(frame.depth)
    sparse[::97, ::89] = frame.depth[::97, ::89]
    assert isinstance(_checked(RgbdFrame(frame.colour, sparse, frame.camera)), RgbdFrame)


def test_cube_pixels_of_no_type_the_model_knows_are_no_cube():
    """Saturated pixels above the table whose hue is no known type's: an empty scene, not an error."""
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 4, 0.5, 0.0), cube("b", 3, 0.45, 0.05)]))
    assert HsvDepthPerception(n_types=2).perceive(frame).entities == []


def test_kept_readings_do_not_keep_the_frames():
    """A service's frame is a view of its request's payload: the readings hsv keeps must not hold
    it (16 kept requests of 128 MiB would be 2 GiB); a frame still held is read once."""
    import gc
    import weakref

    perception = HsvDepthPerception()
    frame = NOISY.render(m.SceneGraph(entities=[cube("a", 1, 0.5, 0.0)]))
    first = perception.read(frame)
    assert perception.read(frame) is first  # held by the caller: the kept reading
    copy = RgbdFrame(frame.colour.copy(), frame.depth.copy(), frame.camera)
    gone = weakref.ref(copy)
    perception.read(copy)
    del copy
    gc.collect()
    assert gone() is None
