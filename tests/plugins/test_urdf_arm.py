"""A second arm from its URDF: the ``urdf`` motion plugin (xArm 6) and the sapien cell loading the same URDF.

Needs the ``urdf`` extra (pinocchio, pybullet's URDFs); skipped without it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("pybullet_data")

from pickgraph.plugins import registry
from pickgraph.plugins.motion.kinematics import MotionError
from pickgraph.plugins.motion.trajectory import check_trajectory
from pickgraph.plugins.motion.urdf import ROBOTS, UrdfPickAndPlace, load_arm
from pickgraph.proto.geometry import yaw_quaternion
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.motion import MotionRequest
from pickgraph.proto.plugins import MotionPlugin, ReachCheck, StatesHandRoom
from pickgraph.proto.world import CUBE_EDGE_M, TABLE_Z_M

Z0 = TABLE_Z_M + CUBE_EDGE_M / 2


@pytest.fixture(scope="module")
def planner() -> UrdfPickAndPlace:
    return UrdfPickAndPlace(robot="xarm6", sample_rate_hz=1000.0)


def test_the_arm_is_the_urdfs() -> None:
    """Joint limits from the URDF itself (read here with ElementTree), the acceleration and jerk
    limits from the description; the TCP where SAPIEN's own URDF parser puts the TCP link."""
    arm = load_arm("xarm6")
    description = ROBOTS["xarm6"]
    joints = {j.get("name"): j for j in ET.parse(description.urdf_path()).getroot().findall("joint")}
    for k, name in enumerate(arm.joint_names):
        limit = joints[name].find("limit")
        assert limit is not None
        assert arm.q_min[k] == pytest.approx(float(limit.get("lower", "nan")))
        assert arm.q_max[k] == pytest.approx(float(limit.get("upper", "nan")))
        assert arm.limits.velocity[k] == pytest.approx(float(limit.get("velocity", "nan")))
    np.testing.assert_allclose(arm.limits.acceleration, description.acceleration)

    from pickgraph.plugins.sim.sapien_cell import SapienCell

    cell = SapienCell(robot="xarm6")
    cell.reset(SceneGraph(entities=[]))
    robot = cell._robot
    index = {joint.name: k for k, joint in enumerate(robot.active_joints)}
    rng = np.random.default_rng(0)
    for q in [arm.ready, *rng.uniform(np.maximum(arm.q_min, -3.0), np.minimum(arm.q_max, 3.0), (8, 6))]:
        qpos = np.zeros(robot.dof)
        for name, value in zip(arm.joint_names, q, strict=True):
            qpos[index[name]] = value
        robot.set_qpos(qpos)
        np.testing.assert_allclose(cell._tcp()[:3], arm.forward_kinematics(q)[:3, 3], atol=1e-5)
    cell.close()


def test_the_sphere_cover_holds_the_collision_meshes() -> None:
    """Every vertex of every collision mesh of the URDF lies inside a sphere of its body's cover,
    so a clearance measured on the spheres is never more than the meshes'."""
    import pinocchio as pin

    arm = load_arm("xarm6")
    description = ROBOTS["xarm6"]
    model, collision, _ = pin.buildModelsFromUrdf(
        str(description.urdf_path()), package_dirs=description.package_dirs()
    )
    for geometry in collision.geometryObjects:
        vertices = np.array(geometry.geometry.vertices(), dtype=float).reshape(-1, 3)
        placement = geometry.placement
        points = vertices @ np.asarray(placement.rotation).T + np.asarray(placement.translation)
        body = arm.link_names.index(model.names[geometry.parentJoint])
        mine = arm.cover.link == body
        gaps = (
            np.linalg.norm(points[:, None, :] - arm.cover.centres[mine][None], axis=-1)
            - arm.cover.radii[mine]
        )
        assert np.all(gaps.min(axis=1) <= 1e-9), geometry.name


def test_the_plugin_states_its_room_and_reach(planner: UrdfPickAndPlace) -> None:
    """``StatesHandRoom`` and ``ReachCheck`` are the arm's own: the xArm's open gripper needs more
    room than the Panda's hand, a cube in front of it is reachable, one 1 m away is not."""
    from pickgraph.plugins.motion import PandaPickAndPlace

    assert isinstance(planner, MotionPlugin) and isinstance(planner, StatesHandRoom)
    assert isinstance(planner, ReachCheck)
    assert planner.stack_room_m > PandaPickAndPlace().stack_room_m
    assert planner.footprint_radius_m >= planner.stack_room_m
    assert planner.can_reach((0.45, 0.0, Z0)).ok
    far = planner.can_reach((1.0, 0.0, Z0))
    assert not far.ok and far.code == "unreachable"


def _request(rng: np.random.Generator, start: np.ndarray) -> MotionRequest:
    pick = (rng.uniform(0.35, 0.55), rng.uniform(-0.15, 0.15), Z0 + CUBE_EDGE_M * int(rng.integers(0, 3)))
    place = (rng.uniform(0.35, 0.55), rng.uniform(-0.15, 0.15), Z0)
    return MotionRequest(
        pick={"position": pick, "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi))},
        place={"position": place, "orientation": yaw_quaternion(rng.uniform(-math.pi, math.pi))},
        joint_positions=start.tolist(),
        gripper_width=0.08,
        obstacles=[(pick[0], pick[1], z) for z in np.arange(Z0, pick[2] + 1e-9, CUBE_EDGE_M)],
    )


def test_plans_keep_the_arms_limits_and_grasp_at_the_cube(planner: UrdfPickAndPlace) -> None:
    """TOPP-RA timing with the xArm's limits (1 kHz samples: velocity, acceleration, jerk, joint
    range), the grasp at the cube and the release at the goal, top-down, consecutive plans from
    where the last one ended."""
    rng = np.random.default_rng(1)
    q = planner.arm.ready
    planned = 0
    for _ in range(6):
        request = _request(rng, q)
        try:
            samples = planner.plan_samples(request)
        except MotionError as refusal:
            assert refusal.code == "no_clearance", refusal
            continue
        planned += 1
        report = check_trajectory(samples.to_message(), TABLE_Z_M, planner.arm)
        assert report.ok, report
        lift = np.array([0.0, 0.0, planner.grasp_lift])
        grasp = samples.tcp_poses[samples.during("close")]
        np.testing.assert_allclose(
            grasp[:, :3, 3], np.broadcast_to(request.pick.position + lift, (len(grasp), 3)), atol=1e-3
        )
        np.testing.assert_allclose(
            grasp[:, :3, 2], np.broadcast_to([0.0, 0.0, -1.0], (len(grasp), 3)), atol=1e-3
        )
        release = samples.tcp_poses[samples.during("open")][0, :3, 3]
        assert release[:2] == pytest.approx(request.place.position[:2], abs=1e-3)
        np.testing.assert_allclose(samples.positions[0], q, atol=1e-9)
        q = samples.positions[-1]
    assert planned >= 5


def test_the_sapien_cell_runs_the_urdf_arm_without_knocking_anything() -> None:
    """The cell loads the same URDF (``robot=xarm6``) and the plugin's plans pick and place for
    real, by friction: a stack of two unstacked and built elsewhere, then a cube moved off the
    table's middle, with nothing else moved."""
    motion = registry.load("motion", "urdf", robot="xarm6")
    cell = registry.load("sim", "sapien", robot="xarm6")
    cell.reset(
        SceneGraph(
            entities=[
                EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0)),
                EntityMsg(id="b", kind="object", type=1, position=(0.45, -0.1, Z0 + CUBE_EDGE_M)),
                EntityMsg(
                    id="c", kind="object", type=2, position=(0.5, 0.1, Z0), orientation=yaw_quaternion(0.4)
                ),
            ]
        )
    )
    moves = [
        ("b", (0.5, 0.1, Z0 + CUBE_EDGE_M)),
        ("a", (0.38, 0.0, Z0)),
        ("b", (0.38, 0.0, Z0 + CUBE_EDGE_M)),
    ]
    for cube, place in moves:
        scene = cell.observe()
        picked = next(e for e in scene.entities if e.id == cube)
        request = MotionRequest(
            pick={"position": picked.position, "orientation": picked.orientation},
            place={"position": place},
            joint_positions=cell.joint_positions,
            gripper_width=0.08,
            obstacles=[e.position for e in scene.entities],
            obstacle_orientations=[e.orientation for e in scene.entities],
            obstacle_ids=[e.id for e in scene.entities],
        )
        report = cell.execute(motion.plan(request))
        assert report.carried == cube and report.knocked == [] and report.message == "", report
        landed = next(e for e in cell.observe().entities if e.id == cube).position
        assert landed == pytest.approx(place, abs=3e-3)
    cell.close()


def test_the_cells_hand_on_the_xarm_is_its_tcp_raised_as_on_the_panda() -> None:
    """The cell description's wrist camera rides on the hand (``HAND_LINK``): on the xArm, the
    frame ``HAND_TCP_D`` up its TCP's axis (as the Panda's hand is above its TCP), and the cell
    puts the hand where it is asked (a look from another pose) with the xArm's own IK."""
    from pickgraph.plugins.motion.kinematics import HAND_TCP_D
    from pickgraph.proto.cell import HAND_LINK, matrix_pose, pose_matrix

    arm = load_arm("xarm6")
    cell = registry.load("sim", "sapien", robot="xarm6")
    cell.reset(SceneGraph(entities=[]))
    raised = np.eye(4)
    raised[2, 3] = -HAND_TCP_D
    hand = pose_matrix(cell.link_pose(HAND_LINK))
    tcp = arm.forward_kinematics(np.asarray(cell.joint_positions))
    np.testing.assert_allclose(hand, tcp @ raised, atol=2e-3)
    wanted = hand.copy()
    wanted[:3, 3] += (0.05, -0.08, 0.06)
    q = cell._arm_reaching(HAND_LINK, matrix_pose(wanted))
    np.testing.assert_allclose(arm.forward_kinematics(q) @ raised, wanted, atol=1e-3)
    cell.close()


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("path", ["scene graphs", "rgbd"])
def test_the_xarm_closes_the_loop_through_the_service(capsys, path: str) -> None:
    """``pickgraph demo --robot xarm6``: the urdf motion plugin and the sapien cell with the xArm,
    deciding through the service from scene graphs or from the cell's (ray-cast) camera frames; every
    goal filled, nothing knocked."""
    import argparse

    from pickgraph import demo

    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    flags = ["--robot", "xarm6", "--cell", "sapien", "--objects", "6", "--types", "3", "--seed", "1"]
    assert demo.run(parser.parse_args([*flags, *(["--rgbd"] if path == "rgbd" else [])])) == 0
    out = capsys.readouterr().out
    assert "6/6 goals filled" in out and "knocked" not in out, out[-2000:]


def test_the_urdf_plugin_passes_plugin_check_from_its_own_ready_joints(planner: UrdfPickAndPlace) -> None:
    """No installed cell has the xArm's six joints: the check plans from the joints the plugin
    states (``StatesReadyJoints``), the robot description's ready pose."""
    from pickgraph.plugin_check import check_plugin
    from pickgraph.proto.plugins import StatesReadyJoints

    assert isinstance(planner, StatesReadyJoints) and planner.ready_joints == ROBOTS["xarm6"].ready
    report = check_plugin("motion", "urdf")
    report.assert_ok()
    assert "the plugin's ready joints (6 values)" in str(report)
