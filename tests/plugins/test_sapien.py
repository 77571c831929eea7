"""The SAPIEN physics cell: the simulated Panda is the planner's Panda, and cubes move by contact."""

import argparse

import numpy as np
import pytest

from pickgraph import demo
from pickgraph.plugins import registry
from pickgraph.plugins.motion.kinematics import HAND_TCP_D, Q_MAX, Q_MIN, READY, forward_kinematics
from pickgraph.proto.errors import CodedError
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.world import CUBE_EDGE_M
from tests.helpers import Z0, cell_with, pick_and_place


def test_the_simulated_arm_is_the_planners_arm():
    cell = cell_with("sapien", [])
    robot = cell._robot
    hand = next(link for link in robot.links if link.name == "panda_hand")
    rng = np.random.default_rng(0)
    for q in [READY, *rng.uniform(Q_MIN, Q_MAX, size=(10, 7))]:
        robot.set_qpos(np.array([*q, 0.02, 0.02]))
        pose = hand.entity_pose
        tcp = np.eye(4)
        tcp[:3, :3] = quaternion_to_matrix(pose.q)
        tcp[:3, 3] = pose.p + tcp[:3, 2] * HAND_TCP_D
        assert np.abs(tcp - forward_kinematics(q)).max() < 1e-5


def test_a_planned_pick_and_place_carries_the_cube_by_friction():
    cell = cell_with(
        "sapien",
        [
            EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0)),
            EntityMsg(id="b", kind="object", type=1, position=(0.45, -0.1, Z0 + CUBE_EDGE_M)),
        ],
    )
    motion = registry.load("motion", "panda")
    report = cell.execute(motion.plan(pick_and_place(cell, (0.45, -0.1, Z0 + CUBE_EDGE_M), (0.55, 0.1, Z0))))
    assert report.carried == "b" and report.message == ""
    moved = {e.id: e.position for e in cell.observe().entities}
    assert moved["b"] == pytest.approx((0.55, 0.1, Z0), abs=2e-3)
    assert moved["a"] == pytest.approx((0.45, -0.1, Z0), abs=1e-3)


def test_closing_on_air_carries_nothing():
    cell = cell_with("sapien", [EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0))])
    motion = registry.load("motion", "panda")
    report = cell.execute(motion.plan(pick_and_place(cell, (0.60, 0.0, Z0), (0.55, 0.1, Z0))))
    assert report.carried is None and "no cube" in report.message
    assert cell.observe().entities[0].position == pytest.approx((0.45, -0.1, Z0), abs=1e-3)


def test_the_demo_completes_a_task_with_physics(capsys):
    """Seed 3's task (4 set-asides), with nothing knocked. Not every task can be finished in every
    order with the hand keeping 1 cm from its neighbours: seed 2's last goal stands where the hand
    cannot reach past the cubes placed beside it first (the motion plugin refuses: no_clearance)."""
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args(["--objects", "8", "--types", "3", "--seed", "3", "--cell", "sapien"])
    assert demo.run(args) == 0
    out = capsys.readouterr().out
    assert "8/8 goals filled" in out and "knocked" not in out


# --- collision geometry, knocks and faults -----------------------------------------------------------


def test_the_simulated_arm_has_the_planners_collision_model():
    from pickgraph.plugins.motion.kinematics import CAPSULES, FINGER_BOXES

    cell = cell_with("sapien", [])
    expected = {}
    for shape in (*CAPSULES, *FINGER_BOXES):
        expected[shape.link] = expected.get(shape.link, 0) + 1
    shapes = {link.name: len(link.get_collision_shapes()) for link in cell._robot.links}
    assert {name: count for name, count in shapes.items() if count} == expected


def test_a_stack_in_the_hands_way_is_knocked_and_reported():
    """The planner is not told of the stacks around the cube (its request leaves them out): the
    hand's capsule, 18 cm across the fingers' axis, sweeps them, and the report says which moved."""
    walls = [
        EntityMsg(
            id=f"w{side}{level}",
            kind="object",
            type=2,
            position=(0.45 + dx, -0.1 + dy, Z0 + level * CUBE_EDGE_M),
        )
        for side, (dx, dy) in enumerate(((0.045, 0.0), (-0.045, 0.0), (0.0, 0.045), (0.0, -0.045)))
        for level in range(3)
    ]
    cell = cell_with("sapien", [EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0)), *walls])
    motion = registry.load("motion", "panda")
    blind = pick_and_place(cell, (0.45, -0.1, Z0), (0.55, 0.1, Z0)).model_copy(update={"obstacles": []})
    report = cell.execute(motion.plan(blind))
    assert report.knocked and set(report.knocked) <= {w.id for w in walls}
    assert "knocked" in report.message
    # Told of them, the planner refuses rather than knock them.
    with pytest.raises(Exception) as refusal:
        motion.plan(pick_and_place(cell, (0.45, -0.1, Z0), (0.55, 0.1, Z0)))
    assert isinstance(refusal.value, CodedError) and refusal.value.code == "no_clearance"


def test_faults_knock_a_stack_and_drop_a_cube_the_same_way_for_a_seed():
    def run(seed: int) -> tuple[list[str], list[tuple[float, float, float]]]:
        cell = registry.load("sim", "sapien", fault_seed=seed)
        cell.reset(
            SceneGraph(
                entities=[
                    EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0)),
                    EntityMsg(id="b", kind="object", type=1, position=(0.45, -0.1, Z0 + CUBE_EDGE_M)),
                    EntityMsg(id="c", kind="object", type=2, position=(0.6, 0.1, Z0)),
                ]
            )
        )
        knocked = cell.knock()
        return knocked, [e.position for e in cell.observe().entities]

    knocked, positions = run(3)
    assert knocked == ["b"] or set(knocked) >= {"b"}
    assert positions[1][2] < Z0 + 0.5 * CUBE_EDGE_M  # b fell off a onto the table
    assert run(3) == (knocked, positions)  # seeded: the same fault again

    cell = cell_with("sapien", [EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0))])
    cell.drop_next()
    motion = registry.load("motion", "panda")
    report = cell.execute(motion.plan(pick_and_place(cell, (0.45, -0.1, Z0), (0.55, 0.1, Z0))))
    assert report.carried is None and "dropped" in report.message and report.knocked == []
    landed = cell.observe().entities[0].position
    assert np.linalg.norm(np.subtract(landed, (0.55, 0.1, Z0))) > CUBE_EDGE_M  # not at the goal
    # The next motion is not dropped.
    report = cell.execute(motion.plan(pick_and_place(cell, landed, (0.55, 0.1, Z0))))
    assert report.carried == "a"


def test_without_a_vulkan_device_pictures_are_ray_cast(monkeypatch):
    import sapien

    def no_device():
        raise RuntimeError("failed to find a rendering device")

    monkeypatch.setattr(sapien.render, "RenderSystem", no_device)
    cell = registry.load("sim", "sapien", render=True)
    cell.reset(SceneGraph(entities=[EntityMsg(id="a", kind="object", type=0, position=(0.5, 0.0, Z0))]))
    assert cell.renderer == "raycast"
    frame = cell.picture("fixed")
    assert frame.colour.shape == (480, 640, 3) and np.isfinite(frame.depth_m()).any()


# --- rendered pictures (one rendering cell for all: conftest's rendering_cell) -------------------------


def _pixel(frame, point):
    """Where ``point`` (world) falls in ``frame``'s picture, and its depth (OpenCV pinhole)."""
    from pickgraph.proto.geometry import quaternion_to_matrix

    k, pose = frame.camera.intrinsics, frame.camera.pose
    x, y, z = quaternion_to_matrix(pose.orientation).T @ (np.asarray(point) - np.asarray(pose.position))
    return round(k.fx * x / z + k.cx), round(k.fy * y / z + k.cy), z


def _hue(rgb) -> float:
    import colorsys

    return 360.0 * colorsys.rgb_to_hsv(*(np.asarray(rgb, float) / 255.0))[0]


def test_rendered_pictures_show_the_cubes_where_they_are_and_no_goal_markers(rendering_cell):
    from pickgraph.proto.cell import hue_gap_deg

    cubes = [
        EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.05, Z0)),
        EntityMsg(id="b", kind="object", type=2, position=(0.55, 0.05, Z0)),
    ]
    goal = EntityMsg(id="g", kind="goal", type=1, position=(0.5, 0.1, Z0))
    rendering_cell.reset(SceneGraph(entities=[*cubes, goal]))
    frame = rendering_cell.picture("fixed")
    palette = rendering_cell.cell.colours
    for cube in cubes:
        top = (cube.position[0], cube.position[1], cube.position[2] + CUBE_EDGE_M / 2)
        u, v, z = _pixel(frame, top)
        assert frame.depth_m()[v, u] == pytest.approx(z, abs=0.003)
        assert hue_gap_deg(_hue(frame.colour[v, u]), _hue(palette[cube.type])) < 8.0
    # The goal marker is in no picture of the scene, not even its depth: the table is seen there.
    u, v, z = _pixel(frame, (goal.position[0], goal.position[1], goal.position[2] + CUBE_EDGE_M / 2))
    table_u, table_v, table_z = _pixel(frame, (goal.position[0], goal.position[1], rendering_cell.table_z))
    assert frame.depth_m()[table_v, table_u] == pytest.approx(table_z, abs=0.003)
    assert frame.depth_m()[v, u] > z + 0.005
    # The picture of the goal configuration shows the goal, and not the cubes.
    shown = rendering_cell.picture("fixed", goal=True)
    assert shown.depth_m()[v, u] == pytest.approx(z, abs=0.003)
    assert hue_gap_deg(_hue(shown.colour[v, u]), _hue(palette[goal.type])) < 8.0
    u, v, z = _pixel(shown, (0.45, -0.05, Z0 + CUBE_EDGE_M / 2))
    assert shown.depth_m()[v, u] > z + 0.005


def test_the_wrist_camera_rides_on_the_hand(rendering_cell):
    rendering_cell.reset(
        SceneGraph(entities=[EntityMsg(id="a", kind="object", type=3, position=(0.31, 0.0, Z0))])
    )
    frame = rendering_cell.picture("wrist")
    hand = rendering_cell.link_pose("panda_hand")
    assert frame.camera == rendering_cell.cell.camera("wrist").camera_info(hand)
    u, v, z = _pixel(frame, (0.31, 0.0, Z0 + CUBE_EDGE_M / 2))  # under the hand in the ready pose
    assert 0 <= u < frame.width and 0 <= v < frame.height
    assert frame.depth_m()[v, u] == pytest.approx(z, abs=0.003)


def test_the_loop_re_perceives_after_a_knock_and_a_drop_and_completes():
    """Faults on request (seeded): a stack is knocked over before the third move and the fifth
    move's cube is dropped on the way; the loop looks again each step and still fills every goal.
    (The fourth move's, dropped halfway between grasp and release, falls onto its own goal: the
    cell counts it carried.)"""
    from pickgraph.policy.generator import TaskSpec, sample_unfiltered_task
    from pickgraph.policy.planner import Planner
    from pickgraph.proto.messages import Pose
    from pickgraph.proto.motion import MotionRequest
    from pickgraph.service.convert import graph_of, scene_of_goal

    policy = Planner.load(None)
    spec = TaskSpec(type_slots=policy.n_types, types=(3, 3), objects=(8, 8), region="anywhere")
    cell = registry.load("sim", "sapien", fault_seed=1)
    cell.reset(graph_of(sample_unfiltered_task(spec, np.random.default_rng(3))))
    motion = registry.load("motion", "panda")
    goal = cell.goal_configuration()
    reports, knocked = [], []
    for step in range(30):
        if step == 2:
            knocked = cell.knock()
        if step == 4:
            cell.drop_next()
        current = cell.observe()
        decision = policy.decide(scene_of_goal(goal, current))
        if decision.status != "ok":
            break
        position, orientation = decision.target
        picked = Pose(position=decision.object.position, orientation=decision.object.orientation)
        put = Pose(position=position, orientation=orientation)
        request = MotionRequest.among(picked, put, cell.joint_positions, current)
        reports.append(cell.execute(motion.plan(request)))
    assert decision.status == "done"
    assert knocked and any("dropped" in report.message for report in reports)
    final = cell.observe().entities
    for g in goal.entities:
        assert any(
            e.type == g.type and np.linalg.norm(np.subtract(e.position, g.position)) < 0.01 for e in final
        )


def test_the_wrist_camera_looks_from_a_pose_the_arm_is_not_at(rendering_cell):
    """Looking again: the wrist camera's picture from another link pose is taken with the arm put
    there and back (the cube is seen, not the arm); a fixed camera takes no link pose."""
    from pickgraph.looking import survey_pose

    rendering_cell.reset(
        SceneGraph(entities=[EntityMsg(id="a", kind="object", type=3, position=(0.5, 0.1, Z0))])
    )
    before = rendering_cell.link_pose("panda_hand")
    pose = survey_pose(rendering_cell.cell, "wrist")
    frame = rendering_cell.picture("wrist", link_pose=pose)
    assert np.allclose(frame.camera.pose.position, _camera_position(rendering_cell, pose), atol=1e-3)
    assert rendering_cell.link_pose("panda_hand") == before
    assert rendering_cell.observe().entities[0].position == pytest.approx((0.5, 0.1, Z0), abs=1e-4)
    u, v, z = _pixel(frame, (0.5, 0.1, Z0 + CUBE_EDGE_M / 2))
    assert 0 <= u < frame.width and 0 <= v < frame.height
    assert frame.depth_m()[v, u] == pytest.approx(z, abs=0.003)
    red, green, blue = frame.colour[v, u].astype(int)  # type 3 (yellow): red and green, little blue
    assert min(red, green) > blue + 40, frame.colour[v, u]
    with pytest.raises(ValueError, match="fixed"):
        rendering_cell.picture("fixed", link_pose=pose)


def _camera_position(cell, link_pose):  # type: ignore[no-untyped-def]
    return cell.cell.camera("wrist").camera_info(link_pose).pose.position


def test_the_fixed_camera_sees_past_the_arm(rendering_cell):
    """A fixed camera's picture is taken with the arm parked out of its view, and the arm put back:
    where the hand is, the picture shows what lies beyond it."""
    from pickgraph.plugins.motion.kinematics import Q_MAX, Q_MIN
    from pickgraph.plugins.sim.sapien_robot import PARK_Q

    assert np.all((Q_MIN <= PARK_Q) & (PARK_Q <= Q_MAX))
    rendering_cell.reset(SceneGraph(entities=[]))
    joints, hand = rendering_cell.joint_positions, rendering_cell.link_pose("panda_hand")
    frame = rendering_cell.picture("fixed")
    assert rendering_cell.joint_positions == joints and rendering_cell.link_pose("panda_hand") == hand
    u, v, z = _pixel(frame, hand.position)
    seen = frame.depth_m()[v, u]  # not the hand: the table far beyond it, or nothing (no depth)
    assert not seen < z + 0.1, (seen, z)


def test_the_fingers_move_at_the_franka_hands_speed():
    """The simulated fingers close at ``FRANKA_HAND``'s speed, from where they are, not at once:
    the planner's grasp and release waits are what the cell's gripper takes."""
    from pickgraph.plugins.motion.gripper import FRANKA_HAND
    from pickgraph.plugins.sim.sapien_robot import TIMESTEP_S, FingerRamp

    cell = cell_with("sapien", [])
    fingers = cell._rig.gripper
    names = [joint.name for joint in cell._robot.active_joints]
    index = [names.index(joint.name) for joint in fingers]

    def where() -> np.ndarray:
        return np.asarray(cell._robot.get_qpos())[index]

    ramp = FingerRamp(fingers, cell._rig.finger_speed)
    gaps = []
    for _ in range(round(0.1 / TIMESTEP_S)):  # 10 mm of a 32 mm opening: on air, no contact
        ramp.step(cell._rig.targets(0.0, False), where)
        cell._scene.step()
        gaps.append(float(where().sum()))
    speed = (gaps[0] - gaps[-1]) / ((len(gaps) - 1) * TIMESTEP_S)
    assert speed == pytest.approx(FRANKA_HAND.width_speed, rel=0.1)
