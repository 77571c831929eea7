"""The client: typed results and errors, failover between instances, the CLI, and plain zenoh."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto import messages as m
from tests.helpers import (
    DOWNWARD_CAMERA,
    EXAMPLES,
    REPO,
    client_for,
    endpoint,
    example_scene,
    free_port,
    render_markers,
    unique_fleet,
)


def test_refusal_is_a_typed_error(service):
    graph = example_scene("small_4")
    unbalanced = m.SceneGraph(entities=[e for e in graph.entities if e.id != "o0"])
    with client_for(service) as client, pytest.raises(PickgraphError) as caught:
        client.decide(unbalanced)
    assert caught.value.code == "goals_exceed_objects" and caught.value.entity is not None


def test_no_service_is_unavailable_quickly():
    started = time.monotonic()
    with (
        PickgraphClient(fleet=unique_fleet(), connect=[endpoint(free_port())], wait=0.3) as client,
        pytest.raises(PickgraphError) as caught,
    ):
        client.decide(example_scene())
    assert caught.value.code == "unavailable"
    assert time.monotonic() - started < 3.0


def test_info_and_instances(service):
    with client_for(service) as client:
        client.decide(example_scene())
        info = client.info()
        assert client.instances() == ["inproc-a"]
    assert info.instance == "inproc-a" and info.requests["decide"] == 1


def test_failover_when_the_serving_instance_is_killed(router, serve_process):
    fleet = unique_fleet()
    common = ("--mode", "client", "--connect", router, "--fleet", fleet)
    instances = {name: serve_process(*common, "--instance", name) for name in ("alpha", "beta")}
    for process in instances.values():
        process.wait_ready()
    with PickgraphClient(fleet=fleet, mode="client", connect=[router], timeout=3.0, wait=5.0) as client:
        first = client.decide(example_scene())
        deadline = time.monotonic() + 5
        while len(client.instances()) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert client.instances() == ["alpha", "beta"]
        instances[first.instance].process.kill()  # SIGKILL: no goodbye
        instances[first.instance].process.wait()
        survivor = client.decide(example_scene())
        assert survivor.status == "ok" and survivor.instance != first.instance
        assert client.decide(example_scene()).instance == survivor.instance


def test_serve_stops_on_sigterm_within_two_seconds(serve_process):
    port, fleet = free_port(), unique_fleet()
    process = serve_process("--listen", endpoint(port), "--fleet", fleet, "--instance", "solo")
    process.wait_ready()
    # A client still connected at shutdown must not keep the service alive.
    with PickgraphClient(fleet=fleet, connect=[endpoint(port)]) as client:
        assert client.decide(example_scene()).instance == "solo"
        elapsed = process.stop(signal.SIGTERM)
    assert process.process.returncode == 0, process.lines
    assert elapsed < 2.0, f"took {elapsed:.2f} s"
    assert process.lines[-1] == "pickgraph serve: stopped"


def test_second_default_instance_gets_a_clear_message(serve_process):
    port = free_port()
    first = serve_process("--listen", endpoint(port), "--fleet", unique_fleet())
    first.wait_ready()
    second = serve_process("--listen", endpoint(port), "--fleet", unique_fleet())
    assert second.process.wait(30) == 1
    assert any("cannot open the zenoh session" in line for line in second.lines)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pickgraph", *args], capture_output=True, text=True, timeout=60, cwd=REPO
    )


def test_cli_decide_readable_and_json(service):
    connection = ("--connect", service.settings.listen[0], "--fleet", service.settings.fleet)
    readable = _cli("decide", "--scene", str(EXAMPLES / "stacks_18.json"), *connection)
    assert readable.returncode == 0, readable.stderr
    assert readable.stdout.startswith("pick  ") and "place " in readable.stdout
    as_json = _cli(
        "decide",
        "--goal",
        str(EXAMPLES / "goal_configuration_4.json"),
        "--current",
        str(EXAMPLES / "current_4.json"),
        "--json",
        *connection,
    )
    assert as_json.returncode == 0, as_json.stderr
    reply = m.DecideReply.model_validate_json(as_json.stdout)
    assert reply.status == "ok" and reply.goal is not None and reply.goal.id.startswith("goal/")
    info = _cli("info", "--json", *connection)
    assert info.returncode == 0 and m.InfoReply.model_validate_json(info.stdout).requests["decide"] == 2


def test_cli_reports_refusals(service, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"entities": [{"id": "a", "kind": "goal", "type": 0, "position": [0.4, 0, 0.21]}]})
    )
    result = _cli(
        "decide",
        "--scene",
        str(bad),
        "--json",
        "--connect",
        service.settings.listen[0],
        "--fleet",
        service.settings.fleet,
    )
    assert result.returncode == 1
    assert json.loads(result.stdout)["error"]["code"] == "goals_exceed_objects"


def test_plain_zenoh_example(service):
    script = REPO / "clients" / "examples" / "plain_zenoh.py"
    code = (
        "import json, runpy;"
        f"example = runpy.run_path({str(script)!r});"
        f"print(json.dumps(example['decide'](open({str(EXAMPLES / 'stacks_18.json')!r}).read(), "
        f"{service.settings.listen[0]!r}, {service.settings.fleet!r})))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    reply = json.loads(result.stdout)
    assert reply["status"] == "ok" and reply["protocol"] == "pickgraph/1"
    source = script.read_text()
    assert "import pickgraph" not in source and "from pickgraph" not in source


def test_cli_rgbd_inputs(service, tmp_path):
    import cv2

    from tests.helpers import flat_scene

    goal, current = flat_scene()
    paths = {}
    for name, graph in (("goal", goal), ("current", current)):
        frame = render_markers(graph)
        paths[name] = (tmp_path / f"{name}.png", tmp_path / f"{name}_depth.png")
        cv2.imwrite(str(paths[name][0]), cv2.cvtColor(frame.colour, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(paths[name][1]), frame.depth)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({**DOWNWARD_CAMERA.model_dump(), "depth_unit_m": 1e-4}))
    connection = ("--connect", service.settings.listen[0], "--fleet", service.settings.fleet)
    goal_colour, goal_depth = (str(p) for p in paths["goal"])
    perceived = _cli(
        "perceive", "--colour", goal_colour, "--depth", goal_depth, "--camera", str(camera),
        "--json", "--scene-only", *connection,
    )  # fmt: skip
    assert perceived.returncode == 0, perceived.stderr
    goal_file = tmp_path / "goal.json"
    goal_file.write_text(perceived.stdout)
    assert len(m.SceneGraph.model_validate_json(perceived.stdout).entities) == 3
    colour, depth = (str(p) for p in paths["current"])
    decided = _cli(
        "decide", "--goal", str(goal_file), "--colour", colour, "--depth", depth, "--camera", str(camera),
        "--json", *connection,
    )  # fmt: skip
    assert decided.returncode == 0, decided.stderr
    reply = m.DecideReply.model_validate_json(decided.stdout)
    assert reply.status == "ok" and reply.timings_ms.perceive > 0
