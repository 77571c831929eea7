"""Client CLI mistakes: each is one line on stderr with the right exit code, never a traceback.

Exit codes: 2 for an input the user must fix (a file, a flag), 1 for a fleet that refuses or cannot
be reached. Each case runs a new ``pickgraph`` process, as a user would.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from pickgraph.proto import messages as m
from tests.conftest import DOWNWARD_CAMERA, EXAMPLES, REPO, endpoint, free_port, render_markers

SCENE = str(EXAMPLES / "stacks_18.json")


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pickgraph", *args], capture_output=True, text=True, timeout=60, cwd=REPO
    )


def assert_one_line_error(result: subprocess.CompletedProcess, code: int, *words: str) -> None:
    assert result.returncode == code, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert result.stderr.count("\n") == 1, result.stderr
    for word in words:
        assert word in result.stderr, result.stderr


@pytest.fixture
def frames(tmp_path: Path) -> dict[str, str]:
    """A goal and a current frame the tests' marker perception plugin reads back, and their camera."""
    from tests.test_service import _flat_scene

    paths = {}
    for name, graph in zip(("goal", "current"), _flat_scene(), strict=True):
        frame = render_markers(graph)
        paths[f"{name}_colour"] = str(tmp_path / f"{name}.png")
        paths[f"{name}_depth"] = str(tmp_path / f"{name}_depth.png")
        cv2.imwrite(paths[f"{name}_colour"], cv2.cvtColor(frame.colour, cv2.COLOR_RGB2BGR))
        cv2.imwrite(paths[f"{name}_depth"], frame.depth)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({**DOWNWARD_CAMERA.model_dump(), "depth_unit_m": 1e-4}))
    paths["camera"] = str(camera)
    return paths


def test_decide_takes_the_goal_as_perceive_json_printed_it(service, frames, tmp_path):
    connection = ("--connect", service.settings.listen[0], "--fleet", service.settings.fleet)
    perceived = cli(
        "perceive", "--colour", frames["goal_colour"], "--depth", frames["goal_depth"],
        "--camera", frames["camera"], "--json", *connection,
    )  # fmt: skip
    assert perceived.returncode == 0, perceived.stderr
    assert "plugin" in json.loads(perceived.stdout)  # the whole reply, not --scene-only
    goal = tmp_path / "goal.json"
    goal.write_text(perceived.stdout)
    decided = cli(
        "decide", "--goal", str(goal), "--colour", frames["current_colour"],
        "--depth", frames["current_depth"], "--camera", frames["camera"], "--json", *connection,
    )  # fmt: skip
    assert decided.returncode == 0, decided.stderr
    assert m.DecideReply.model_validate_json(decided.stdout).status == "ok"


def test_bad_input_files_are_one_line_errors(tmp_path, frames):
    not_json = tmp_path / "notes.txt"
    not_json.write_text("pick the red one")
    wrong_shape = tmp_path / "wrong.json"
    wrong_shape.write_text(json.dumps({"entities": [{"id": "a", "kind": "object", "type": 0}]}))
    bad_npy = tmp_path / "depth.npy"
    bad_npy.write_bytes(b"not an array")
    bad_camera = tmp_path / "camera.json"
    bad_camera.write_text(json.dumps({"intrinsics": {"fx": 1}}))
    nowhere = ("--connect", endpoint(free_port()))
    current = ("--current", SCENE)
    assert_one_line_error(
        cli("decide", "--scene", str(tmp_path / "missing.json"), *nowhere), 2, "missing.json"
    )
    assert_one_line_error(cli("decide", "--scene", str(not_json), *nowhere), 2, "is not JSON")
    assert_one_line_error(
        cli("decide", "--goal", str(wrong_shape), *current, *nowhere),
        2,
        "entities.0.position",
        "perceive --json",
    )
    frame = ("--colour", frames["goal_colour"], "--depth", frames["goal_depth"])
    camera = ("--camera", frames["camera"])
    assert_one_line_error(
        cli("perceive", "--colour", frames["goal_colour"], "--depth", str(bad_npy), *camera, *nowhere),
        2, "depth.npy",
    )  # fmt: skip
    assert_one_line_error(
        cli("perceive", *frame, "--camera", str(bad_camera), *nowhere), 2, "not a camera file", "intrinsics"
    )
    assert_one_line_error(
        cli("perceive", "--colour", str(not_json), "--depth", frames["goal_depth"], *camera, *nowhere),
        2, "not a readable image",
    )  # fmt: skip
    mixed_forms = (
        ("--scene", SCENE, "--goal", SCENE),
        ("--scene", SCENE, "--goal", SCENE, "--current", SCENE),
        ("--current", SCENE),
    )
    for inputs in mixed_forms:
        assert_one_line_error(cli("decide", *inputs, *nowhere), 2, "give --scene")
    bad_config = tmp_path / "zenoh.json5"
    bad_config.write_text("{ mode: ")
    assert_one_line_error(cli("info", "--zenoh-config", str(bad_config)), 2, "zenoh.json5")
    model = str(REPO / "pickgraph" / "models" / "default")
    assert_one_line_error(
        cli("rollout", "--model", model, "--zenoh-config", str(bad_config)), 2, "zenoh.json5"
    )


def test_a_router_down_or_no_instance_is_one_line(tmp_path):
    router = endpoint(free_port())  # nothing listens there
    through_router = ("--mode", "client", "--connect", router)
    for args in (("decide", "--scene", SCENE), ("info",), ("info", "--all")):
        assert_one_line_error(cli(*args, *through_router), 1, "unavailable", router)
    model = str(REPO / "pickgraph" / "models" / "default")
    assert_one_line_error(cli("rollout", "--model", model, *through_router), 1, "unavailable", router)
    # A peer finds nobody at the endpoint: it says where it looked.
    as_peer = ("--connect", router, "--timeout", "0.5")
    assert_one_line_error(cli("decide", "--scene", SCENE, *as_peer), 1, "no instance answers", router)
    assert_one_line_error(cli("info", "--all", *as_peer), 1, "no live instance", router)


def test_router_mistakes_are_one_line(tmp_path):
    assert_one_line_error(cli("router", "--listen", "nosuch/127.0.0.1:1"), 1, "cannot open the router")
    assert_one_line_error(cli("router", "--lease-ms", "0"), 2, "--lease-ms")
    bad_config = tmp_path / "router.json5"
    bad_config.write_text('{ mode: "nosuch" }')
    assert_one_line_error(cli("router", "--zenoh-config", str(bad_config)), 2, "bad configuration")
