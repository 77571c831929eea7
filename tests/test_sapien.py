"""The SAPIEN physics cell: the simulated Panda is the planner's Panda, and cubes move by contact."""

import argparse

import numpy as np
import pytest

from pickgraph import demo
from pickgraph.plugins import registry
from pickgraph.plugins.motion.kinematics import HAND_TCP_D, Q_MAX, Q_MIN, READY, forward_kinematics
from pickgraph.proto.geometry import quaternion_to_matrix
from pickgraph.proto.messages import EntityMsg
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
    args = argparse.Namespace(
        objects=8, types=3, seed=2, cell="sapien", motion="panda", model=None, no_guard=False, rgbd=False
    )
    assert demo.run(args) == 0
    assert "8/8 goals filled" in capsys.readouterr().out
