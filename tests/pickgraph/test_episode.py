"""The closed loop drives any backend: faults by kind, capabilities through the Protocols, and no
shipped plugin imported by module path."""

from __future__ import annotations

import ast
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

import pytest

from pickgraph import demo, episode
from pickgraph.plugins import registry
from pickgraph.plugins.motion.panda import PandaPickAndPlace
from pickgraph.plugins.sim.kinematic import KinematicCell
from pickgraph.proto.errors import CodedError
from pickgraph.proto.messages import SceneGraph
from pickgraph.proto.motion import JointTrajectory, MotionRefusal, MotionRequest

REPO = Path(__file__).resolve().parents[2]


class DividingMotion:
    """A motion plugin with a bug."""

    calls = 0

    def plan(self, request: MotionRequest) -> JointTrajectory:
        DividingMotion.calls += 1
        return 1 / 0  # type: ignore[return-value]


class RefusingMotion:
    """A motion plugin that refuses everything, as the contract says."""

    calls = 0

    def plan(self, request: MotionRequest) -> JointTrajectory:
        RefusingMotion.calls += 1
        raise MotionRefusal("unreachable", "this arm reaches nothing")


class ShapelessMotion:
    def plan(self, request: MotionRequest) -> JointTrajectory:
        return {"times": []}  # type: ignore[return-value]


class BrokenCell(KinematicCell):
    """A kinematic cell whose execute fails; it says whether it was closed."""

    closed = False

    def execute(self, trajectory: JointTrajectory) -> Any:
        raise RuntimeError("the controller is not answering")

    def close(self) -> None:
        BrokenCell.closed = True
        super().close()


class SkyPerception:
    """Sees one cube 1.2 m above the table."""

    def perceive(self, frame: Any) -> SceneGraph:
        from pickgraph.proto.messages import EntityMsg

        return SceneGraph(entities=[EntityMsg(id="c0", kind="object", type=0, position=(0.5, 0.0, 1.41))])


PLUGINS = {
    "pickgraph.motion": {
        "dividing": DividingMotion,
        "refusing": RefusingMotion,
        "shapeless": ShapelessMotion,
    },
    "pickgraph.sim": {"broken": BrokenCell},
    "pickgraph.perception": {"sky": SkyPerception},
}


@pytest.fixture
def installed(monkeypatch: pytest.MonkeyPatch) -> None:
    def with_ours(group: str) -> list[EntryPoint]:
        ours = [EntryPoint(n, f"{__name__}:{f.__name__}", group) for n, f in PLUGINS.get(group, {}).items()]
        return [*entry_points(group=group), *ours]

    monkeypatch.setattr(registry, "entry_points", with_ours)


def _play(planner: Any, **settings: Any) -> tuple[episode.EpisodeReport, list[str]]:
    from pickgraph.proto.cell import CellDescription

    lines: list[str] = []
    options = demo.DemoSettings(**{"objects": 4, "types": 2, "cell": "kinematic", **settings})
    return demo.play(options, CellDescription.default(), planner, say=lines.append), lines


def test_a_motion_plugin_bug_stops_the_episode_at_once_naming_it(installed, planner):
    DividingMotion.calls = 0
    report, lines = _play(planner, motion="dividing")
    assert report.ended == "plugin_failed" and report.exit_code == episode.EXIT_PLUGIN_FAILED
    assert report.stopped == "motion 'dividing': plan() raised ZeroDivisionError: division by zero"
    assert DividingMotion.calls == 1, lines  # never retried as if it were a refusal
    assert not any("refused" in line for line in lines)


def test_a_refusal_is_asked_around_and_then_ends_the_step(installed, planner):
    RefusingMotion.calls = 0
    report, lines = _play(planner, motion="refusing")
    assert report.ended in ("motion_refused", "deadlock"), lines  # every move avoided in turn
    assert 1 < RefusingMotion.calls <= episode.MAX_REFUSALS_PER_STEP + 1
    assert sum("motion refused" in line for line in lines) == RefusingMotion.calls


def test_a_wrong_return_type_is_a_plugin_failure(installed, planner):
    report, _ = _play(planner, motion="shapeless")
    assert report.ended == "plugin_failed"
    assert report.stopped is not None and report.stopped.startswith(
        "motion 'shapeless': plan() returned dict"
    )


def test_a_cell_that_raises_is_closed_and_named(installed, planner):
    BrokenCell.closed = False
    report, _ = _play(planner, cell="broken")
    assert report.ended == "plugin_failed" and BrokenCell.closed
    assert report.stopped == "sim 'broken': execute() raised RuntimeError: the controller is not answering"


def test_a_perception_plugin_that_sees_cubes_in_the_air_is_refused_naming_it(installed, planner):
    report, lines = _play(planner, rgbd=True, perception="sky")
    assert report.ended in ("service_error", "plugin_failed"), lines
    assert report.stopped is not None and "floating" in report.stopped and "'sky'" in report.stopped


def test_a_plugin_over_its_time_budget_fails(monkeypatch):
    monkeypatch.setitem(episode.BUDGET_S, "plan", 0.0)
    with pytest.raises(episode.PluginFailure, match=r"motion 'slow': plan\(\) took .* over its budget"):
        episode.guarded("motion", "slow", "plan", lambda: None)
    refusal = MotionRefusal("no_clearance", "a cube is in the way")
    with pytest.raises(MotionRefusal):
        episode.guarded("motion", "x", "render", _raise, refusal)


def _raise(exc: BaseException) -> None:
    raise exc


def test_a_refusal_is_a_coded_error_with_a_motion_failure_code():
    class CodedAttribute(RuntimeError):
        code = "no_clearance"

    assert episode.is_refusal(MotionRefusal("no_clearance", "a cube is in the way"))
    assert episode.is_refusal(CodedError("unreachable", "too far"))  # the earlier releases' contract
    assert not episode.is_refusal(CodedError("malformed_json", "not a failure code"))
    assert not episode.is_refusal(CodedAttribute())  # a code attribute alone is duck typing
    with pytest.raises(episode.PluginFailure, match="raised CodedAttribute"):
        episode.guarded("motion", "x", "plan", _raise, CodedAttribute())


def test_options_reach_every_plugin_and_bad_ones_are_set_up_errors(installed, planner):
    report, _ = _play(planner, motion_option=("keep_clear=0.012",))
    assert report.completed
    with pytest.raises(demo.SetUpError, match="--motion-option wants KEY=VALUE"):
        _play(planner, motion_option=("keep_clear",))
    with pytest.raises(demo.SetUpError, match="could not be built"):
        _play(planner, cell_option=("no_such_option=1",))


def test_the_panda_states_its_capabilities_through_the_protocols():
    from pickgraph.proto.plugins import InjectsFaults, ReachCheck, StatesHandRoom

    panda = PandaPickAndPlace()
    assert isinstance(panda, StatesHandRoom) and isinstance(panda, ReachCheck)
    assert not isinstance(KinematicCell(), InjectsFaults)


def test_nothing_under_pickgraph_imports_a_shipped_plugin_by_module_path():
    """The closed loop loads plugins through their entry points only."""
    shipped = {ep.value.split(":")[0] for group in registry.GROUPS for ep in entry_points(group=group)}
    shipped = {module for module in shipped if module.startswith("pickgraph.")}
    assert {"pickgraph.plugins.perception.hsv", "pickgraph.plugins.motion.panda"} <= shipped
    for path in (REPO / "pickgraph").rglob("*.py"):
        tree = ast.parse(path.read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not imported & shipped, (str(path.relative_to(REPO)), imported & shipped)
