"""Each setting defined once: CLI flags built from typed settings; zenoh's errors told one way."""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys

import pytest
import torch
from pydantic import BaseModel, Field

from pickgraph import demo
from pickgraph.cmdline.flags import add_flag
from pickgraph.demo import DemoSettings
from pickgraph.policy.commands import evaluate
from pickgraph.policy.commands.evaluate import EvalSettings
from pickgraph.proto.transport import zenoh_reason
from tests.helpers import endpoint, free_port


def _eval_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    evaluate.add_arguments(parser)
    return parser


def test_eval_flags_take_their_defaults_from_the_settings():
    args = _eval_parser().parse_args(["--scenario", "table1"])
    assert evaluate.settings_of(args) == EvalSettings(scenario=("table1",))
    assert EvalSettings(scenario=("table1",)).runs == 300 and EvalSettings(scenario=("fig4",)).seed == 12345


def test_eval_flags_read_back_every_given_value(tmp_path):
    given = [
        "--scenario", "table2", "--scenario", "fig4", "--runs", "7", "--filtered", "--cube-edge", "0.03",
        "--seed", "9", "--json", str(tmp_path / "r.json"), "--plot", str(tmp_path / "p.png"),
        "--threads", "2", "--record", "--model", str(tmp_path / "m"),
    ]  # fmt: skip
    settings = evaluate.settings_of(_eval_parser().parse_args(given))
    assert settings == EvalSettings(
        scenario=("table2", "fig4"), runs=7, filtered=True, cube_edge=0.03, seed=9,
        json_out=tmp_path / "r.json", plot=tmp_path / "p.png", threads=2, record=True, model=tmp_path / "m",
    )  # fmt: skip


def test_eval_help_shows_each_fields_help():
    text = " ".join(_eval_parser().format_help().split())
    for flag, field in evaluate._FLAGS.items():
        assert flag in text
        description = EvalSettings.model_fields[field].description
        assert description and " ".join(description.split()) in text, field


def test_an_unknown_scenario_is_refused_by_the_settings_too():
    with pytest.raises(ValueError, match="unknown scenario 'nope'; scenarios are table1"):
        EvalSettings(scenario=("nope",))


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--runs", "0"], ["--runs", "greater than or equal to 1"]),
        (["--cube-edge", "1"], ["--cube-edge", "0.1"]),
        (["--plot", "out.png"], ["--plot draws a sweep"]),
    ],
)
@pytest.mark.subprocess
def test_eval_mistakes_are_one_line_errors(flags, words, tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pickgraph", "eval", "--scenario", "table1", *flags],
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2, done
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1, done.stderr
    assert all(word in done.stderr for word in words), done.stderr
    assert not (tmp_path / "out.png").exists()


class _Needs(BaseModel):
    name: str = Field(description="what it is called")


def test_a_field_without_a_default_is_a_required_flag(capsys):
    parser = argparse.ArgumentParser()
    add_flag(parser, "--name", _Needs, "name")
    with pytest.raises(SystemExit):
        parser.parse_args([])
    assert "--name" in capsys.readouterr().err
    assert parser.parse_args(["--name", "x"]).name == "x"


@pytest.mark.zenoh
def test_zenoh_reason_drops_the_rust_location_and_folds_the_caret_diagram():
    import zenoh

    config = zenoh.Config()
    config.insert_json5("listen/endpoints", '["nosuch/127.0.0.1:1"]')
    with pytest.raises(Exception) as opened:
        zenoh.open(config)
    assert " at /" in str(opened.value)
    assert zenoh_reason(opened.value) == "Unicast not supported for nosuch protocol"
    with pytest.raises(Exception) as parsed:
        zenoh.Config.from_json5("{ mode: }")
    assert "\n" in str(parsed.value)
    assert zenoh_reason(parsed.value) == (
        "--> 1:9 1 | { mode: } = expected array, boolean, null, number, object, or string"
    )


@pytest.mark.zenoh
@pytest.mark.subprocess
def test_the_client_and_the_router_report_zenohs_failure_in_one_line_without_its_source_location():
    from pickgraph.clients.client import PickgraphClient, PickgraphError

    with socket.socket() as taken:  # a port something listens on: the router cannot take it
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        router = subprocess.run(
            [sys.executable, "-m", "pickgraph", "router", "--listen", endpoint(taken.getsockname()[1])],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert router.returncode == 1 and router.stderr.count("\n") == 1, router.stderr
    assert "cannot open the router: " in router.stderr and " at /" not in router.stderr, router.stderr

    nobody = endpoint(free_port())
    with pytest.raises(PickgraphError) as refused:
        PickgraphClient(mode="client", connect=[nobody]).open()
    message = str(refused.value)
    assert refused.value.code == "unavailable"
    assert f"Unable to connect to any of [Single({nobody})]" in message
    assert " at /" not in message and "\n" not in message, message


def test_training_leaves_the_process_thread_settings_alone():
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.training import TrainConfig, train
    from pickgraph.policy.training_data import DataConfig

    before = torch.get_num_threads()
    configured = before + 1
    torch.set_num_threads(configured)
    try:
        config = TrainConfig(
            policy=PolicyConfig(n_types=2, layers=1, hidden=8),
            data=DataConfig(demos=4, max_types=2, max_objects=3, max_stacks=2),
            epochs=1,
            min_epochs=0,
            threads=1,
        )
        train(config)
        assert torch.get_num_threads() == configured
    finally:
        torch.set_num_threads(before)


def _demo_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    return parser


def test_demo_flags_take_their_defaults_from_the_settings():
    assert demo.settings_of(_demo_parser().parse_args([])) == DemoSettings()
    given = ["--objects", "6", "--types", "3", "--seed", "4", "--cell", "kinematic", "--no-guard", "--rgbd"]
    settings = demo.settings_of(_demo_parser().parse_args(given))
    assert (settings.objects, settings.types, settings.seed, settings.cell) == (6, 3, 4, "kinematic")
    assert settings.guard is False and settings.rgbd is True and settings.filtered is False


def test_demo_help_shows_each_fields_help():
    text = " ".join(_demo_parser().format_help().split())
    for field, info in DemoSettings.model_fields.items():
        assert info.description and " ".join(info.description.split()) in text, field


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--objects", "0"], ["--objects", "greater than or equal to 1"]),
        (["--objects", "300"], ["--objects", f"less than or equal to {demo.MAX_DEMO_OBJECTS}"]),
        (["--objects", "3", "--types", "4"], ["--types", "1..3 (the cubes), got 4"]),
        (["--cell", "nosuch", "--objects", "3", "--types", "2"], ["nosuch"]),
        (["--render"], ["--render", "needs --rgbd"]),
        (["--rgbd", "--render", "--cell", "kinematic"], ["'kinematic'", "<CellDescription>", "'render'"]),
    ],
)
@pytest.mark.subprocess
def test_demo_mistakes_are_one_line_errors(flags, words):
    done = subprocess.run(
        [sys.executable, "-m", "pickgraph", "demo", *flags], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2, done
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1, done.stderr
    assert all(word in done.stderr for word in words), done.stderr
