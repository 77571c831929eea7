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
from tests.helpers import DOWNWARD_CAMERA, EXAMPLES, REPO, endpoint, free_port, render_markers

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
    from tests.helpers import flat_scene

    paths = {}
    for name, graph in zip(("goal", "current"), flat_scene(), strict=True):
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
    # A peer with nothing at the endpoint says that nothing is there, not that no instance answers.
    as_peer = ("--connect", router, "--timeout", "0.5")
    for args in (("decide", "--scene", SCENE), ("info",), ("info", "--all")):
        assert_one_line_error(cli(*args, *as_peer), 1, "unavailable", f"nothing listens at {router}")


def test_slow_no_instance_and_nothing_listening_are_three_outcomes(service_factory, frames):
    """A perception plugin slower than --timeout is ``timeout`` (it was ``unavailable``, as a dead
    instance); a network where no instance of the fleet answers is ``no instance answers``."""
    import time

    class Slow:
        def perceive(self, frame):
            time.sleep(2.5)
            raise AssertionError("too late to matter")

    slow = service_factory(perception=Slow(), instance="slow")
    where = ("--connect", slow.settings.listen[0])
    frame = ("--colour", frames["goal_colour"], "--depth", frames["goal_depth"], "--camera", frames["camera"])
    late = cli("perceive", *frame, *where, "--fleet", slow.settings.fleet, "--timeout", "1")
    assert_one_line_error(late, 1, "error timeout", "did not answer within 1.0 s", "raise --timeout")
    elsewhere = cli("decide", "--scene", SCENE, *where, "--fleet", "nosuchfleet", "--timeout", "0.5")
    assert_one_line_error(
        elsewhere, 1, "error unavailable", "no instance answers pickgraph/nosuchfleet/decide"
    )


def test_a_no_goals_reply_is_one_line_and_exit_code_2(capsys):
    """What the service answers (r5) for a scene without goals that the CLI could not count itself
    (frames): one line on stderr and the exit code of an input to fix."""
    import argparse

    from pickgraph.clients.commands import decide
    from pickgraph.clients.commands.common import run_request

    reply = m.DecideReply(status="no_goals", model_id="pg-x", instance="a")
    args = argparse.Namespace(command="decide", json=False)
    assert run_request(args, lambda: reply, decide._describe, refused=decide._refused) == 2
    printed = capsys.readouterr()
    assert printed.out == "" and printed.err.count("\n") == 1 and "no_goals" in printed.err
    args.json = True
    assert run_request(args, lambda: reply, decide._describe, refused=decide._refused) == 2
    assert json.loads(capsys.readouterr().out)["status"] == "no_goals"


def test_a_scene_without_goals_is_refused_before_it_is_sent():
    """A goal configuration given as --scene used to answer ``done: every goal is filled``, exit 0."""
    goal_configuration = str(EXAMPLES / "goal_configuration_4.json")
    nowhere = ("--connect", endpoint(free_port()))
    assert_one_line_error(
        cli("decide", "--scene", goal_configuration, *nowhere),
        2,
        "no_goals",
        "4 objects and no goals",
        "--goal",
    )


@pytest.mark.parametrize(
    ("text", "listen", "problem"),
    [
        ("127.0.0.1:7447", False, "write tcp/127.0.0.1:7447"),
        ("tcp/127.0.0.1:74470", False, "port 74470"),
        ("tcp/127.0.0.1:0", False, "port 0"),
        ("tcp/127.0.0.1", False, "no port"),
        ("tcp/:7447", False, "no host"),
        ("tcp/::1:7447", False, "brackets"),
        ("tcp/[zz]:7447", False, "no IPv6 address"),
        ("serial//dev/ttyS0", False, "unknown protocol"),
        ("unixsock-stream/", True, "no socket path"),
    ],
)
def test_bad_endpoints_say_what_is_wrong(text, listen, problem):
    from pickgraph.cmdline.flags import parse_endpoint

    with pytest.raises(ValueError, match=problem):
        parse_endpoint(text, listen=listen)


def test_good_endpoints_and_which_are_loopback():
    from pickgraph.cmdline.flags import parse_endpoint

    loopback = {
        "tcp/127.0.0.1:7447": True, "tcp/127.3.4.5:1": True, "tls/[::1]:7447": True,
        "tcp/localhost:7447#iface=lo": True, "unixsock-stream//tmp/pg.sock": True,
        "tcp/0.0.0.0:7447": False, "tcp/[::]:7447": False, "tls/hostA:7447": False,
        "udp/192.168.1.5:7447?prio=1": False, "quic/10.0.0.1:65535": False, "ws/[fe80::1]:80": False,
    }  # fmt: skip
    for text, expected in loopback.items():
        assert parse_endpoint(text).loopback is expected, text
    assert parse_endpoint("tcp/127.0.0.1:0", listen=True).port == 0


def test_accepting_models_on_the_network_needs_access_control(tmp_path):
    from pickgraph.service.security import open_to_model_pushes, write_security
    from pickgraph.service.settings import ServiceSettings

    def refusal(**settings: object) -> str | None:
        return open_to_model_pushes(ServiceSettings(accept_models=True, **settings))  # type: ignore[arg-type]

    assert refusal() is None  # the embedded default: loopback
    assert refusal(listen=("tcp/127.0.0.1:7447", "tcp/[::1]:7448")) is None
    assert refusal(mode="client", connect=("tcp/10.0.0.1:7447",)) is None  # listens on nothing
    said = refusal(listen=("tcp/0.0.0.0:7447",))
    assert said is not None and "--init-security" in said and "--insecure-accept-models" in said
    no_listen = tmp_path / "peer.json5"
    no_listen.write_text('{ mode: "peer" }')  # zenoh's own default: every interface
    assert "tcp/[::]:0" in (refusal(zenoh_config=no_listen) or "")
    guarded = tmp_path / "guarded.json5"
    guarded.write_text(
        '{ mode: "peer", listen: { endpoints: ["tcp/0.0.0.0:7447"] }, '
        'access_control: { enabled: true, default_permission: "deny" } }'
    )
    assert refusal(zenoh_config=guarded) is None
    files = write_security(tmp_path / "sec")  # the instance's config: client mode, through routers
    assert refusal(zenoh_config=files.instance_config) is None


def test_serve_takes_models_on_the_network_only_when_told_it_is_insecure(serve_process):
    port = free_port()
    open_listener = ("--listen", f"tcp/0.0.0.0:{port}", "--fleet", "insecure", "--instance", "x")
    assert_one_line_error(cli("serve", *open_listener, "--accept-models"), 2, "--init-security")
    process = serve_process(*open_listener, "--insecure-accept-models")
    process.wait_ready()


def test_router_mistakes_are_one_line(tmp_path):
    assert_one_line_error(cli("router", "--listen", "nosuch/127.0.0.1:1"), 2, "--listen", "unknown protocol")
    assert_one_line_error(cli("router", "--lease-ms", "0"), 2, "--lease-ms")
    bad_config = tmp_path / "router.json5"
    bad_config.write_text('{ mode: "nosuch" }')
    assert_one_line_error(cli("router", "--zenoh-config", str(bad_config)), 2, "bad configuration")
