"""``pickgraph plugin check``: the shipped plugins keep the contract, broken ones are named."""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any

import pytest

from pickgraph import cli
from pickgraph.plugin_check import CheckReport, SetUpError, check_plugin, runner
from pickgraph.plugins import registry
from pickgraph.plugins.motion.panda import PandaPickAndPlace
from pickgraph.plugins.perception.hsv import HsvDepthPerception
from pickgraph.plugins.sim.kinematic import KinematicCell
from pickgraph.proto.cell import CellDescription
from pickgraph.proto.frames import RgbdFrame
from pickgraph.proto.messages import EntityMsg, SceneGraph
from pickgraph.proto.motion import JointTrajectory, MotionRequest

# --- broken plugins, registered by hand (``broken`` fixture) ------------------------------------


class ZeroVelocities:
    """The panda's trajectories with every velocity zeroed: the positions move, the velocities
    say they do not."""

    def __init__(self, cell: CellDescription | None = None) -> None:
        self.panda = PandaPickAndPlace(cell=cell)

    def plan(self, request: MotionRequest) -> JointTrajectory:
        trajectory = self.panda.plan(request)
        return trajectory.model_copy(update={"velocities": [[0.0] * len(r) for r in trajectory.velocities]})


class LateStart:
    """The panda's trajectories without their first half second: they start where the arm is not."""

    def __init__(self, cell: CellDescription | None = None) -> None:
        self.panda = PandaPickAndPlace(cell=cell)

    def plan(self, request: MotionRequest) -> JointTrajectory:
        t = self.panda.plan(request)
        k = 125  # 0.5 s at 250 Hz
        return t.model_copy(
            update={
                "times": [s - t.times[k] for s in t.times[k:]],
                **{
                    name: getattr(t, name)[k:]
                    for name in ("positions", "velocities", "accelerations", "jerks")
                },
                **{name: getattr(t, name)[k:] for name in ("tcp_positions", "tcp_quaternions")},
            }
        )


class Crashing:
    """A motion plugin with a bug."""

    def plan(self, request: MotionRequest) -> JointTrajectory:
        samples = 0  # the bug: a count never set
        step = 1 / samples
        raise AssertionError(f"not reached ({step})")


class Floating(KinematicCell):
    """The kinematic cell, but a released cube stays 7 mm above where it should rest."""

    def _rest_height(self, xy: Any, ignore: Any) -> float:
        return super()._rest_height(xy, ignore) + 0.007


class Phantom:
    """hsv, and a cube in the air that is not there."""

    def __init__(self, cell: CellDescription | None = None) -> None:
        self.hsv = HsvDepthPerception(cell=cell)

    def perceive(self, frame: RgbdFrame) -> SceneGraph:
        ghost = EntityMsg(id="ghost", kind="object", type=0, position=(0.5, 0.0, 0.3))
        return SceneGraph(entities=[*self.hsv.perceive(frame).entities, ghost])


class WrongType:
    def perceive(self, frame: RgbdFrame) -> dict[str, Any]:
        return {"entities": []}


BROKEN = {
    "pickgraph.motion": {"zero_velocities": ZeroVelocities, "late_start": LateStart, "crashing": Crashing},
    "pickgraph.sim": {"floating": Floating},
    "pickgraph.perception": {"phantom": Phantom, "wrong_type": WrongType},
}


@pytest.fixture
def broken(monkeypatch: pytest.MonkeyPatch) -> None:
    """The broken plugins above as if installed, beside the real ones."""

    def with_broken(group: str) -> list[EntryPoint]:
        extra = [EntryPoint(n, f"{__name__}:{f.__name__}", group) for n, f in BROKEN.get(group, {}).items()]
        return [*entry_points(group=group), *extra]

    monkeypatch.setattr(registry, "entry_points", with_broken)
    monkeypatch.setattr(runner, "entry_points", with_broken)


def status(report: CheckReport, name: str) -> list[str]:
    """The results of the rows whose name starts with ``name`` (indent stripped)."""
    return [c.status for c in report.checks if c.name.strip().startswith(name)]


# --- the shipped plugins ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "name"),
    [
        ("perception", "hsv"),
        ("motion", "panda"),
        ("sim", "kinematic"),
        ("sim", "sapien"),
    ],
)
def test_the_shipped_plugins_keep_the_contract(kind: str, name: str) -> None:
    report = check_plugin(kind, name)
    report.assert_ok()
    assert len(report.checks) >= 13


def test_the_command_prints_the_table_and_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["plugin", "check", "sim", "kinematic", "--motion", "panda"]) == 0
    out = capsys.readouterr().out
    assert "sim plugin 'kinematic'" in out
    assert "settles onto a cube" in out and "0 failed" in out


def test_help_is_written_for_a_plugin_author(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["plugin", "check", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for words in ("perception", "motion", "sim", "--option", "Exit status", "check_plugin", "MotionRefusal"):
        assert words in out


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["motion", "no_such_arm"], "no motion plugin named 'no_such_arm' is installed"),
        (["motion", "panda", "--option", "clearance"], "--option wants KEY=VALUE"),
        (["perception", "hsv", "--motion", "panda"], "--motion names the motion plugin of a sim check"),
        (["perception", "hsv", "--types", "99"], "--types must be 1..8"),
    ],
)
def test_a_mistake_in_the_command_exits_2(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["plugin", "check", *argv]) == 2
    assert says in capsys.readouterr().err


def test_an_unknown_kind_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["plugin", "check", "gripper", "x"])
    assert exit_.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_the_api_raises_set_up_error_for_a_mistake() -> None:
    with pytest.raises(SetUpError, match="unknown plugin kind"):
        check_plugin("gripper", "x")


# --- broken plugins are named -------------------------------------------------------------------


@pytest.mark.usefixtures("broken")
def test_velocities_that_are_not_those_of_the_positions_fail() -> None:
    report = check_plugin("motion", "zero_velocities")
    assert status(report, "plan (") == ["PASS"] * 3
    assert status(report, "continuous;") == ["FAIL"] * 3
    with pytest.raises(
        AssertionError, match=r"the velocities of panda_joint\d are not those of its positions"
    ):
        report.assert_ok()


@pytest.mark.usefixtures("broken")
def test_a_trajectory_that_starts_elsewhere_fails() -> None:
    failed = {c.name.strip(): c.detail for c in check_plugin("motion", "late_start").failed}
    assert "the first sample is not the request's joints" in failed["samples"]


@pytest.mark.usefixtures("broken")
def test_a_plugin_bug_is_a_failed_row_naming_it_not_a_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["plugin", "check", "motion", "crashing"]) == 1
    out = capsys.readouterr().out
    assert "raised ZeroDivisionError: division by zero (at test_plugin_check.py:" in out
    assert "every pick-and-place in the workspace was refused or failed" in out
    assert "Traceback" not in out


@pytest.mark.usefixtures("broken")
def test_a_cell_that_leaves_cubes_in_the_air_fails() -> None:
    report = check_plugin("sim", "floating")
    assert status(report, "settles") == ["FAIL", "FAIL"]
    assert status(report, "observe: a physical scene") == ["FAIL"]
    assert "floating" in next(c.detail for c in report.checks if c.name == "observe: a physical scene")


@pytest.mark.usefixtures("broken")
def test_a_phantom_cube_fails_perception() -> None:
    report = check_plugin("perception", "phantom")
    assert set(status(report, "every cube seen once")) == {"FAIL"}
    assert set(status(report, "a physical scene")) == {"FAIL"}
    assert "ghost" in report.table()


@pytest.mark.usefixtures("broken")
def test_a_wrong_return_type_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["plugin", "check", "perception", "wrong_type"]) == 1
    out = capsys.readouterr().out
    assert "perceive() returned dict, not SceneGraph" in out
    assert "Traceback" not in out
