"""The closed loop: service, motion plugin and the kinematic cell, end to end."""

import argparse

import numpy as np
import pytest

from pickgraph import demo
from pickgraph.plugins import registry
from pickgraph.proto.messages import EntityMsg
from pickgraph.proto.world import CUBE_EDGE_M
from tests.helpers import Z0, cell_with, pick_and_place


def test_a_planned_pick_and_place_carries_the_cube_to_the_goal():
    cell = cell_with(
        "kinematic",
        [
            EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0)),
            EntityMsg(id="b", kind="object", type=1, position=(0.45, -0.1, Z0 + CUBE_EDGE_M)),
            EntityMsg(id="g", kind="goal", type=1, position=(0.55, 0.1, Z0)),
        ],
    )
    motion = registry.load("motion", "panda")
    trajectory = motion.plan(pick_and_place(cell, (0.45, -0.1, Z0 + CUBE_EDGE_M), (0.55, 0.1, Z0)))
    report = cell.execute(trajectory)
    assert report.carried == "b"
    moved = {e.id: e.position for e in cell.observe().entities}
    assert np.allclose(moved["b"], (0.55, 0.1, Z0), atol=1e-3)
    assert np.allclose(moved["a"], (0.45, -0.1, Z0))
    assert np.allclose(
        cell.joint_positions,
        report and motion.plan(pick_and_place(cell, moved["a"], moved["a"])).positions[0],
    )


def test_the_cell_will_not_take_a_covered_cube_or_grasp_air():
    cell = cell_with(
        "kinematic",
        [
            EntityMsg(id="a", kind="object", type=0, position=(0.45, -0.1, Z0)),
            EntityMsg(id="b", kind="object", type=1, position=(0.45, -0.1, Z0 + CUBE_EDGE_M)),
        ],
    )
    motion = registry.load("motion", "panda")
    # The motion plugin refuses to pick a covered cube (the hand would hit the one on top) ...
    request = pick_and_place(cell, (0.45, -0.1, Z0), (0.55, 0.1, Z0))
    with pytest.raises(Exception, match="no_clearance") as refused:
        motion.plan(request)
    assert "0.230" in str(getattr(refused.value, "entity", ""))  # b, named by its place: no ids given
    # ... and the cell on its own, given a trajectory planned without obstacles, will not take it.
    blind = motion.plan(
        request.model_copy(update={"obstacles": [], "obstacle_orientations": [], "obstacle_ids": []})
    )
    covered = cell.execute(blind)
    assert covered.carried is None and "covered" in covered.message
    air = cell.execute(motion.plan(pick_and_place(cell, (0.60, 0.0, Z0), (0.55, 0.1, Z0))))
    assert air.carried is None and "nothing" in air.message
    assert {e.id: e.position for e in cell.observe().entities}["b"] == pytest.approx(
        (0.45, -0.1, Z0 + CUBE_EDGE_M)
    )


def _demo_args(*flags: str) -> argparse.Namespace:
    """The demo's arguments as its command line parses them (defaults included)."""
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    return parser.parse_args(list(flags))


@pytest.mark.slow
def test_the_demo_completes_a_task_through_the_service(capsys):
    args = _demo_args("--objects", "6", "--types", "3", "--seed", "4", "--cell", "kinematic", "--filtered")
    assert demo.run(args) == 0
    out = capsys.readouterr().out
    assert "service: done" in out
    assert "6/6 goals filled" in out


@pytest.mark.parametrize("cell", ["kinematic", "sapien"])
def test_the_demo_finishes_an_unfiltered_task_with_the_fewest_set_asides(capsys, cell):
    """Seed 6's 6 cubes cannot be finished by direct moves: the robot sets two aside, as planned."""
    args = _demo_args("--objects", "6", "--types", "3", "--seed", "6", "--cell", cell)
    assert demo.run(args) == 0
    out = capsys.readouterr().out
    assert "set-asides needed: 2" in out and out.count("-> the table (set aside)") == 2
    assert "6/6 goals filled" in out and "2 set-asides executed of 2 planned" in out


def test_the_demo_completes_a_task_seen_only_through_rgbd_frames(capsys):
    args = _demo_args(
        "--objects", "6", "--types", "3", "--seed", "5", "--cell", "kinematic", "--rgbd", "--filtered"
    )
    assert demo.run(args) == 0
    out = capsys.readouterr().out
    assert "service: done" in out and "6/6 goals filled" in out
