"""``pickgraph serve`` as deployed: zenoh config files, authentication, entry-point perception plugins
and a hung instance. Each test runs real ``pickgraph serve`` subprocesses on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto import messages as m
from tests.helpers import REPO, endpoint, example_scene, free_port, render_markers, unique_fleet


def _json5(path: Path, body: str) -> Path:
    path.write_text(textwrap.dedent(body))
    return path


def _service_config(path: Path, port: int, extra: str = "") -> Path:
    """A peer on one loopback port, scouting off; comments and trailing commas: JSON5, not JSON."""
    return _json5(
        path,
        f"""\
        {{
          // written by hand, as an operator would
          mode: "peer",
          listen: {{ endpoints: ["{endpoint(port)}"] }},
          scouting: {{ multicast: {{ enabled: false }} }},
          {extra}
        }}
        """,
    )


def _client_config(path: Path, port: int, extra: str = "") -> Path:
    return _json5(
        path,
        f"""\
        {{
          mode: "peer",
          connect: {{ endpoints: ["{endpoint(port)}"] }},
          listen: {{ endpoints: ["tcp/127.0.0.1:0"] }},
          scouting: {{ multicast: {{ enabled: false }} }},
          {extra}
        }}
        """,
    )


def test_zenoh_config_file_is_passed_through(serve_process, tmp_path):
    port, fleet = free_port(), unique_fleet()
    config = _service_config(tmp_path / "service.json5", port)
    process = serve_process("--zenoh-config", str(config), "--fleet", fleet, "--instance", "from-file")
    process.wait_ready()
    # The only way in is the port the file names: the client's own file connects there.
    client_config = _client_config(tmp_path / "client.json5", port)
    with PickgraphClient(fleet=fleet, zenoh_config=client_config, wait=5.0) as client:
        reply = client.decide(example_scene())
    assert reply.status == "ok" and reply.instance == "from-file"


def _usrpwd(user: str, password: str, dictionary: Path | None = None) -> str:
    entry = {"user": user, "password": password}
    if dictionary is not None:
        entry["dictionary_file"] = str(dictionary)
    return f"transport: {{ auth: {{ usrpwd: {json.dumps(entry)} }} }},"


def test_user_password_authentication(serve_process, tmp_path):
    port, fleet = free_port(), unique_fleet()
    dictionary = tmp_path / "credentials.txt"
    dictionary.write_text("service:service-secret\nrobot:robot-secret\n")
    config = _service_config(
        tmp_path / "service.json5", port, _usrpwd("service", "service-secret", dictionary)
    )
    process = serve_process("--zenoh-config", str(config), "--fleet", fleet, "--instance", "guarded")
    process.wait_ready()

    good = _client_config(tmp_path / "good.json5", port, _usrpwd("robot", "robot-secret"))
    with PickgraphClient(fleet=fleet, zenoh_config=good, wait=5.0) as client:
        assert client.decide(example_scene()).instance == "guarded"

    # A peer with the wrong password is refused at the handshake: no instance ever answers it.
    bad = _client_config(tmp_path / "bad.json5", port, _usrpwd("robot", "guess"))
    started = time.monotonic()
    with (
        PickgraphClient(fleet=fleet, zenoh_config=bad, wait=0.5) as client,
        pytest.raises(PickgraphError) as caught,
    ):
        client.decide(example_scene())
    assert caught.value.code == "unavailable"
    assert time.monotonic() - started < 3.0


_FAKECAM = '''\
"""A perception plugin that sees the same two cubes in every frame."""

from pickgraph.proto.messages import EntityMsg, SceneGraph


class FixedCam:
    def __init__(self, prefix: str = "cube") -> None:
        self.prefix = prefix

    def perceive(self, frame) -> SceneGraph:
        return SceneGraph(entities=[
            EntityMsg(id=f"{self.prefix}-a", kind="object", type=0, position=(0.4, 0.0, 0.21)),
            EntityMsg(id=f"{self.prefix}-b", kind="object", type=1, position=(0.5, 0.1, 0.21)),
        ])
'''


@pytest.fixture
def fakecam_path(tmp_path) -> str:
    """PYTHONPATH of a distribution ``fakecam`` that registers ``testcam`` in pickgraph.perception,
    installed only for the subprocesses that get it (the tests' own interpreter never sees it)."""
    root = tmp_path / "site"
    info = root / "fakecam-0.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakecam\nVersion: 0.0\n")
    (info / "entry_points.txt").write_text("[pickgraph.perception]\ntestcam = fakecam_plugin:FixedCam\n")
    (root / "fakecam_plugin.py").write_text(_FAKECAM)
    return os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))


def test_perception_plugin_found_by_entry_point(serve_process, fakecam_path):
    port, fleet = free_port(), unique_fleet()
    process = serve_process(
        "--listen", endpoint(port), "--fleet", fleet, "--instance", "cam",
        "--perception", "testcam", "--perception-option", "prefix=seen",
        env={"PYTHONPATH": fakecam_path},
    )  # fmt: skip
    process.wait_ready()
    with PickgraphClient(fleet=fleet, connect=[endpoint(port)], wait=5.0) as client:
        perceived = client.perceive(render_markers(example_scene("small_4")), request_id="p-1")
        info = client.info()
    assert perceived.plugin == "testcam" and perceived.instance == "cam" and perceived.request_id == "p-1"
    assert [(e.id, e.type) for e in perceived.scene.entities] == [("seen-a", 0), ("seen-b", 1)]
    assert info.perception == "testcam" and "testcam" in info.perception_available


def test_unknown_perception_plugin_fails_at_start(serve_process, fakecam_path):
    process = serve_process(
        "--listen", endpoint(free_port()), "--fleet", unique_fleet(), "--perception", "nosuch",
        env={"PYTHONPATH": fakecam_path},
    )  # fmt: skip
    assert process.process.wait(30) == 2
    output = "\n".join(process.lines)
    assert "no perception plugin named 'nosuch'" in output and "installed: hsv, testcam" in output, output
    assert "Traceback" not in output


def test_hung_instance_costs_one_timeout_then_its_lease(router, serve_process):
    """SIGSTOP: the process keeps its sockets, so zenoh still routes to it until its lease expires.

    Meanwhile the client times out once per request and retries on the other instance's own key;
    once the lease (``--lease-ms``, the hung side's) has expired, the shared key reaches the survivor.
    """
    fleet, lease_ms, timeout_s = unique_fleet(), 1000, 1.0
    common = ("--mode", "client", "--connect", router, "--fleet", fleet, "--lease-ms", str(lease_ms))
    instances = {name: serve_process(*common, "--instance", name) for name in ("alpha", "beta")}
    for process in instances.values():
        process.wait_ready()
    # The shared key (active/standby): the hung instance is the one it keeps reaching. Not hedged:
    # the timeout's own failover is what this test is about (hedging: the test below).
    shared = PickgraphClient(
        fleet=fleet,
        mode="client",
        connect=[router],
        timeout=timeout_s,
        wait=5.0,
        balance="shared",
        hedge=False,
    )
    with shared as client:
        hung = client.decide(example_scene()).instance
        deadline = time.monotonic() + 5
        while len(client.instances()) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert client.instances() == ["alpha", "beta"]
        instances[hung].process.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()

        failover = client.decide(example_scene())
        took = time.monotonic() - stopped
        assert failover.instance != hung
        # one timed-out attempt first, then the other instance (zenoh's query timer was seen to fire
        # up to 75 ms early on a loaded machine)
        assert 0.8 * timeout_s <= took < timeout_s + 1.0, f"{took:.3f} s"

        while hung in client.instances() and time.monotonic() - stopped < lease_ms / 1e3 + 3:
            time.sleep(0.02)
        assert client.instances() == [failover.instance], "the hung instance's token outlived its lease"
        asked = time.monotonic()
        assert client.decide(example_scene()).instance == failover.instance
        assert time.monotonic() - asked < 0.5 * timeout_s  # the shared key: no timeout any more


@pytest.mark.parametrize("balance", ["round_robin", "shared"])
def test_a_hung_instance_costs_a_hedge_delay_once_then_is_shunned(router, serve_process, balance):
    """SIGSTOP one of two instances (its token stays listed for its 30 s lease): the next request
    that reaches it is sent to the other instance too after the hedge delay and answered there, well
    inside the 3 s timeout; the hung instance is then left out, so the requests after it are not
    hedged at all; SIGCONT and its token's renewal are not needed for any of this."""
    fleet, timeout_s = unique_fleet(), 3.0
    common = ("--mode", "client", "--connect", router, "--fleet", fleet, "--lease-ms", "30000")
    instances = {name: serve_process(*common, "--instance", name) for name in ("alpha", "beta")}
    for process in instances.values():
        process.wait_ready()
    options = {"mode": "client", "connect": [router], "timeout": timeout_s, "wait": 5.0}
    with PickgraphClient(fleet=fleet, balance=balance, **options) as client:
        deadline = time.monotonic() + 5
        while len(client.instances()) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        answered = {client.decide(example_scene()).instance for _ in range(6)}
        assert answered == ({"alpha", "beta"} if balance == "round_robin" else answered) and answered
        hung = client.decide(example_scene()).instance if balance == "shared" else "alpha"
        instances[hung].process.send_signal(signal.SIGSTOP)
        try:
            took, by = [], set()
            for _ in range(6):
                asked = time.monotonic()
                by.add(client.decide(example_scene()).instance)
                took.append(time.monotonic() - asked)
            assert by == {"alpha", "beta"} - {hung}
            assert hung in client.instances()  # still listed: its lease has not run out
            # At most one request waited for the hedge (at most timeout / 2), none for a timeout.
            assert sum(t > client.hedge_delay() for t in took) <= 1 and max(took) < timeout_s / 2 + 0.5, took
        finally:
            instances[hung].process.send_signal(signal.SIGCONT)


def test_hsv_plugin_serves_the_cli_with_the_shipped_frames(serve_process):
    """``pickgraph serve --perception hsv`` and ``pickgraph decide`` on the example RGB-D frames."""
    port, fleet = free_port(), unique_fleet()
    process = serve_process(
        "--listen", endpoint(port), "--fleet", fleet, "--perception", "hsv", "--perception-option", "types=5"
    )
    process.wait_ready()
    rgbd = REPO / "pickgraph" / "examples" / "rgbd"
    frames = []
    for flag, name in (("--goal-", "goal"), ("--", "current")):
        frames += [f"{flag}colour", str(rgbd / f"{name}_colour.png")]
        frames += [f"{flag}depth", str(rgbd / f"{name}_depth.png")]
        frames += [f"{flag}camera", str(rgbd / "camera.json")]
    command = [sys.executable, "-m", "pickgraph", "decide", *frames, "--json"]
    command += ["--connect", endpoint(port), "--fleet", fleet]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr
    reply = m.DecideReply.model_validate_json(result.stdout)
    # current_4: two stacks of two; goal_configuration_4: a lone type-2 goal and a 0-2-0 stack.
    assert reply.status == "ok" and reply.object is not None and reply.goal is not None
    assert reply.object.type == reply.goal.type and reply.object.position[2] > 0.22  # a stack's top
    assert reply.timings_ms.perceive > 0


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_under_16_client_load_ends_the_process_within_2_s(serve_process, sig):
    port, fleet = free_port(), unique_fleet()
    process = serve_process("--listen", endpoint(port), "--fleet", fleet, "--instance", "loaded")
    process.wait_ready()
    stop, answered = threading.Event(), [0] * 16

    def keep_asking(k: int) -> None:
        with PickgraphClient(
            fleet=fleet, connect=[endpoint(port)], timeout=2.0, retries=0, wait=0.2
        ) as client:
            while not stop.is_set():
                try:
                    client.decide(example_scene(), scores=False)
                    answered[k] += 1
                except PickgraphError:
                    pass

    clients = [threading.Thread(target=keep_asking, args=(k,)) for k in range(16)]
    for thread in clients:
        thread.start()
    give_up = time.monotonic() + 20
    while min(answered) == 0 and time.monotonic() < give_up:
        time.sleep(0.05)
    try:
        assert min(answered) > 0, answered  # every client is being served: the service is under load
        took = process.stop(sig)
    finally:
        stop.set()
        for thread in clients:
            thread.join(10)
    assert process.process.returncode == 0 and "pickgraph serve: stopped" in process.lines, process.lines
    print(f"{sig.name} under 16 clients ({sum(answered)} answered): the process was gone {took:.2f} s later")
    assert took < 2.0, f"{took:.2f} s"


def test_an_oversized_message_is_cut_off_by_the_transport_and_memory_returns(serve_process):
    """Above zenoh's message-size bound the message is dropped as it arrives (no reply); below it but
    over the endpoint's limit it is refused ``payload_too_large`` uncopied. Either way the service
    goes on, and its memory comes back near where it was."""
    import zenoh

    from pickgraph.service.settings import TRANSPORT_MAX_MESSAGE_BYTES

    port, fleet = free_port(), unique_fleet()
    process = serve_process(
        "--listen", endpoint(port), "--fleet", fleet, "--instance", "bounded", "--accept-models"
    )
    process.wait_ready()
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    model_key = f"pickgraph/{fleet}/bounded/model"
    frames = zenoh.Encoding("application/x-pickgraph-frames")
    with (
        zenoh.open(config) as session,
        PickgraphClient(fleet=fleet, connect=[endpoint(port)], wait=5.0) as client,
    ):
        client.decide(example_scene())
        baseline = _rss_mib(process.process.pid)
        too_big = bytes(TRANSPORT_MAX_MESSAGE_BYTES + (8 << 20))
        replies = list(session.get(model_key, payload=too_big, encoding=frames, timeout=3.0))
        assert all(r.ok is None for r in replies)  # nothing accepted: at most zenoh's own Timeout
        over_limit = bytes(m.MAX_MODEL_BYTES + 1)
        (reply,) = list(session.get(model_key, payload=over_limit, encoding=frames, timeout=10.0))
        del too_big, over_limit
        assert m.ErrorReply.model_validate_json(reply.err.payload.to_bytes()).code == "payload_too_large"
        assert client.decide(example_scene()).status == "ok"
        time.sleep(0.5)
        after = _rss_mib(process.process.pid)
    print(f"service RSS {baseline:.0f} MiB before, {after:.0f} MiB after")
    assert after - baseline < 32, (baseline, after)
