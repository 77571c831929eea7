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


def test_the_hardware_protocol_runs_and_reports_beside_the_paper(tmp_path, capsys):
    """Two episodes of the paper's hardware protocol (2.5 cm cubes, the wrist camera only), in the
    kinematic cell: the network's pairs are judged, each episode completes, the table is written."""
    import json

    from pickgraph import hardware

    parser = argparse.ArgumentParser()
    hardware.add_arguments(parser)
    args = parser.parse_args(["--episodes", "2", "--cell", "kinematic", "--out", str(tmp_path), "--quiet"])
    assert hardware.run(args) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    summary, episodes = results["summary"], results["episodes"]
    assert summary["episodes"] == 2 and summary["cube_edge_m"] == 0.025
    assert all(e["completed"] and e["judged"] > 0 for e in episodes)
    assert summary["completed_nothing_knocked"] == 2 and 0.0 <= summary["accuracy_replay"] <= 1.0
    assert "| accuracy with replay |" in (tmp_path / "hardware.md").read_text()
    assert len(list((tmp_path / "logs").iterdir())) == 2
    bad = parser.parse_args(["--min-objects", "9", "--max-objects", "4", "--out", str(tmp_path)])
    assert hardware.run(bad) == 2 and "above --max-objects" in capsys.readouterr().err


def test_a_wrist_only_cell_sees_the_whole_workspace_from_its_survey_pose():
    from collections import Counter

    from pickgraph.hardware import wrist_cell
    from pickgraph.looking import CellCameras
    from pickgraph.plugins.perception.hsv import HsvDepthPerception
    from pickgraph.policy.generator import TaskSpec, sample_task
    from pickgraph.service.convert import graph_of

    cell = wrist_cell(0.025)
    assert not cell.fixed_cameras() and cell.wrist_cameras()
    eyes = CellCameras(cell, HsvDepthPerception(cell=cell, n_types=5))
    spec = TaskSpec(types=(1, 5), objects=(3, 12), region="anywhere", edge=0.025, max_stack=7)
    for seed in range(4):
        graph = graph_of(sample_task(spec, np.random.default_rng(seed)))
        cubes = graph.model_copy(update={"entities": [e for e in graph.entities if e.kind == "object"]})
        expected = Counter(e.type for e in cubes.entities)
        sight = eyes.see(cubes, expected)
        assert sight.result.complete, sight.result.doubts
        assert Counter(c.type for c in sight.result.graph.entities) == expected


def test_the_kinematic_cell_stacks_cubes_of_the_cells_edge():
    from pickgraph.plugins.sim.kinematic import KinematicCell
    from pickgraph.proto.cell import CellDescription

    cell = KinematicCell(cell=CellDescription(cube_edge_m=0.03, table_z_m=0.1))
    assert (cell.edge, cell.table_z) == (0.03, 0.1)
    assert cell._rest_height(np.array([0.5, 0.0]), ignore=None) == pytest.approx(0.115)  # type: ignore[arg-type]


def test_a_cube_seen_resting_on_nothing_makes_the_loop_look_again():
    """A stack behind a shorter one shows little more than its top: a cube that rests on nothing seen
    is a doubt, and the wrist looks again from the sides until the cubes under it are seen."""
    from pickgraph.hardware import wrist_cell
    from pickgraph.looking import CellCameras
    from pickgraph.plugins.perception.hsv import HsvDepthPerception
    from pickgraph.proto.messages import SceneGraph

    cell = wrist_cell(0.025)
    edge = cell.cube_edge_m
    cubes = [
        EntityMsg(
            id=f"c{x}{k}", kind="object", type=k % 4, position=(x, 0.0, cell.table_z_m + edge * (k + 0.5))
        )
        for x, height in ((0.40, 5), (0.465, 7))
        for k in range(height)
    ]
    sight = CellCameras(cell, HsvDepthPerception(cell=cell, n_types=5)).see(SceneGraph(entities=cubes))
    assert sight.looked_again and sight.result.complete, sight.result.doubts
    assert len(sight.result.graph.entities) == len(cubes)


@pytest.mark.parametrize(
    "seed, ways",
    [(30, ("to uncover", "to clear the way")), (33, ("to clear the way", "to be picked anew"))],
)
def test_the_demo_clears_the_way_when_every_move_left_is_refused(capsys, seed, ways):
    """Every move left is refused until the hand has room. Seed 30: the loop uncovers the cube in
    the way and sets it aside; seed 33: with nothing named it can take, it sets aside a cube still
    to be moved and picks it anew from the table. Both finish."""
    args = _demo_args("--objects", "12", "--types", "4", "--seed", str(seed), "--cell", "kinematic")
    assert demo.run(args) == 0
    out = capsys.readouterr().out
    assert all(way in out for way in ways)
    assert "12/12 goals filled" in out


def test_demo_tasks_keep_the_hands_room_between_stacks():
    """The demo draws its stacks ``stack_room_m`` apart (the generator's 5 cm where a motion
    plugin says nothing), and no taller than the cell's reach."""
    from collections import Counter

    from pickgraph.plugins.motion import PandaPickAndPlace
    from pickgraph.proto.cell import CellDescription

    cell = CellDescription.default()
    room = PandaPickAndPlace(cell=cell).stack_room_m
    for seed in range(20):
        options = demo.DemoSettings(objects=18, types=5, seed=seed)
        for stack_room, spacing in ((room, room), (None, 0.05)):
            task = demo.draw_task(options, cell, 5, stack_room)
            stacks = Counter((*np.round(e.position[:2], 6), e.kind) for e in task.entities)
            sites = {(x, y) for x, y, _ in stacks}
            gaps = [np.hypot(a[0] - b[0], a[1] - b[1]) for a in sites for b in sites if a < b]
            assert min(gaps) >= spacing - 1e-9
            assert max(stacks.values()) <= cell.max_stack_cubes


class Short:
    """A made-up arm's ``ReachCheck``: it reaches no farther than ``x_max`` nor higher than ``z_max``."""

    def __init__(self, x_max: float, z_max: float) -> None:
        self.x_max, self.z_max = x_max, z_max

    def can_reach(self, position, orientation=(1.0, 0.0, 0.0, 0.0)):  # type: ignore[no-untyped-def]
        from pickgraph.proto.plugins import Reach

        ok = position[0] <= self.x_max and position[2] <= self.z_max
        return Reach(ok=ok, code=None if ok else "unreachable", reason="" if ok else "too far")


def test_demo_tasks_lie_within_the_arms_reach():
    """With a motion plugin's ``ReachCheck``, every cube and goal of the drawn task is where the
    arm reaches (here a made-up arm that reaches no farther than x = 0.6 m, nor above z = 0.33 m);
    an arm that reaches everywhere gets the task drawn without it; one that reaches nothing is a
    set-up error."""
    from pickgraph.proto.cell import CellDescription

    cell = CellDescription.default()
    for seed in range(5):
        options = demo.DemoSettings(seed=seed)
        task = demo.draw_task(options, cell, 5, None, Short(0.6, 0.33))
        assert all(e.position[0] <= 0.6 and e.position[2] <= 0.33 for e in task.entities)
        anywhere = demo.draw_task(options, cell, 5, None, Short(1.0, 1.0))
        assert anywhere.entities == demo.draw_task(options, cell, 5, None).entities
    with pytest.raises(demo.SetUpError, match="reach"):
        demo.draw_task(demo.DemoSettings(), cell, 5, None, Short(0.0, 0.0))


def test_a_set_aside_spot_the_arm_could_not_pick_from_again_is_refused():
    """A set-aside spot is refused (at the place) where the arm could not come down onto it from
    above the task's tallest stack, and taken where it could."""
    from pickgraph.episode import Episode
    from pickgraph.pickable import Pickable
    from pickgraph.proto.cell import CellDescription
    from pickgraph.proto.motion import MotionRefusal

    cell = CellDescription.default()
    episode = Episode(demo.DemoSettings(), cell, planner=None)  # type: ignore[arg-type]
    episode.pickable, episode.top_z = Pickable(cell, Short(0.6, 0.35)), 0.33
    episode._set_aside_reachable((0.55, 0.1, Z0))
    with pytest.raises(MotionRefusal, match="tallest stack") as refused:
        episode._set_aside_reachable((0.65, 0.1, Z0))
    assert refused.value.code == "unreachable" and refused.value.stage == "place"
    episode.top_z = 0.37  # taller stacks: the spot the arm reached before is out of reach now
    with pytest.raises(MotionRefusal):
        episode._set_aside_reachable((0.55, 0.1, Z0))


def test_a_robot_preset_names_its_motion_plugin_and_cell_option():
    """``--robot xarm6`` is ``--motion urdf`` with ``robot="xarm6"`` for the plugin and the sapien
    cell (options given besides come after); another motion plugin with it is refused."""
    import pydantic

    settings = demo.DemoSettings(robot="xarm6", motion_option=("blend=0.02",))
    assert settings.motion == "urdf"
    assert settings.motion_option == ('robot="xarm6"', "blend=0.02")
    assert settings.cell_option == ('robot="xarm6"',)
    assert demo.DemoSettings(robot="xarm6", cell="kinematic").cell_option == ()
    with pytest.raises(pydantic.ValidationError, match="urdf"):
        demo.DemoSettings(robot="xarm6", motion="gantry")


Cube = (
    tuple[str, int, tuple[float, float, float]]
    | tuple[str, int, tuple[float, float, float], tuple[float, ...]]
)


def _play_task(objects: list[Cube], goals: list[tuple[int, float]]) -> tuple[demo.EpisodeReport, list[str]]:
    """One demo episode in the kinematic cell of a hand-made task: ``objects`` (id, type, centre and
    optionally orientation) and goals (type, x) in a row on the table at y = 0.1; the report and
    the printed lines."""
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.scene import Entity, Scene
    from pickgraph.policy.table import table_of
    from pickgraph.proto.cell import CellDescription

    cell = CellDescription.default()
    task = Scene(
        [Entity(c[0], "object", c[1], c[2], *c[3:]) for c in objects],  # type: ignore[arg-type]
        [Entity(f"g{k}", "goal", t, (x, 0.1, Z0)) for k, (t, x) in enumerate(goals)],
    )
    lines: list[str] = []
    options = demo.DemoSettings(cell="kinematic")
    report = demo.play(options, cell, Planner.load(None, table=table_of(cell)), say=lines.append, task=task)
    return report, lines


def test_a_cube_beside_the_workspace_is_still_picked():
    """A cube on the table but outside the workspace (where a knocked one may land) stays in the task."""
    report, lines = _play_task([("o0", 0, (0.4, -0.1, Z0)), ("o1", 1, (0.5, -0.3, Z0))], [(0, 0.4), (1, 0.5)])
    assert report.completed and report.ended == "done" and report.exit_code == 0, lines
    assert any("o1 (type 1) -> goal/g1" in line for line in lines)
    assert not report.left_out


def test_an_unreachable_cube_the_goals_need_ends_the_episode_with_needs_help():
    report, lines = _play_task([("o0", 0, (0.4, -0.1, Z0)), ("o1", 1, (0.98, 0.0, Z0))], [(0, 0.4), (1, 0.5)])
    assert report.ended == "needs_help" and report.exit_code == demo.EXIT_NEEDS_HELP, lines
    assert report.stopped is not None and "cube o1 (type 1) at x=0.980, y=0.000 m" in report.stopped
    assert "the arm cannot reach it (unreachable" in report.stopped and "the goals need it" in report.stopped
    assert (
        [(c.id, c.code) for c in report.left_out]
        == [(c.id, c.code) for c in report.help]
        == [("o1", "unreachable")]
    )
    assert not any("->" in line for line in lines)  # it ends before the first move


def test_unpickable_spare_cubes_are_left_out_and_the_task_goes_on():
    """Spares the arm cannot reach, resting on an edge or fallen off the table are left out of the
    scene sent to the service, each with its reason printed; the goals still get their cubes."""
    on_edge = (0.9239, 0.3827, 0.0, 0.0)  # 45° about x
    report, lines = _play_task(
        [
            ("o0", 0, (0.4, -0.1, Z0)), ("o1", 1, (0.5, -0.1, Z0)), ("o2", 0, (0.98, 0.3, Z0)),
            ("o3", 1, (0.6, -0.1, Z0 + 0.004), on_edge), ("o4", 1, (0.5, 0.7, 0.0)),
        ],
        [(0, 0.4), (1, 0.5)],
    )  # fmt: skip
    assert report.completed and report.ended == "done", lines
    assert {(c.id, c.code) for c in report.left_out} == {
        ("o2", "unreachable"),
        ("o3", "tilted"),
        ("o4", "off_table"),
    }
    said = [line for line in lines if "left out:" in line]
    assert len(said) == 3 and all("a spare" in line for line in said)  # each said once
    moves = [line for line in lines if " -> " in line]
    assert len(moves) == 2 and not any(f" {cube} " in line for line in moves for cube in ("o2", "o3", "o4"))


def test_two_cubes_too_close_to_pick_either_end_the_episode_with_needs_help():
    """Two cubes a drop left 3.4 cm apart on the table (demo --seed 1 --fault drop): the fingers
    cannot reach down beside either, every move is refused, and the episode names both."""
    report, lines = _play_task(
        [
            ("o0", 0, (0.679, 0.006, Z0), (-0.7845, 0.0, 0.0, 0.62)),
            ("o1", 1, (0.663, -0.024, Z0), (0.0, 0.959, -0.282, 0.0)),
        ],
        [(0, 0.4), (1, 0.5)],
    )
    assert report.ended == "needs_help" and report.exit_code == demo.EXIT_NEEDS_HELP, lines
    assert sorted((c.id, c.code) for c in report.help) == [("o0", "blocked"), ("o1", "blocked")]
    assert report.stopped is not None and "no move can finish the task without them" in report.stopped
    assert not report.left_out
