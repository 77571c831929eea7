"""Operating the service: deadlines, limits, metrics, logs, plugin validation and one-line errors."""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import threading
import time
import urllib.request

import pytest
import zenoh

from pickgraph.clients.client import PickgraphError
from pickgraph.plugins import registry
from pickgraph.proto import messages as m
from pickgraph.proto.transport import METRICS_ENCODING, deadline_attachment
from tests.helpers import REPO, client_for, example_scene, render_markers


@pytest.fixture
def raw(service_factory):
    """A service and a plain zenoh session to it: ``(service, get)``; ``get(key, payload, attachment)``."""
    sessions = []

    def connect(service):
        config = zenoh.Config()
        config.insert_json5("connect/endpoints", json.dumps(list(service.settings.listen)))
        config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        config.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(config)
        sessions.append(session)
        give_up = time.monotonic() + 5
        key = service.settings.keys.instance(service.settings.instance, "info")
        while not list(session.get(key, timeout=1.0)) and time.monotonic() < give_up:
            time.sleep(0.02)

        def get(key: str, payload: bytes = b"", attachment: bytes | None = None, timeout: float = 5.0):
            replies = list(session.get(key, payload=payload, attachment=attachment, timeout=timeout))
            assert len(replies) == 1, replies
            reply = replies[0]
            if reply.ok is not None:
                return "ok", reply.ok
            return "error", m.ErrorReply.model_validate_json(reply.err.payload.to_bytes())

        return get

    yield connect
    for session in sessions:
        session.close()


def _request() -> bytes:
    return m.DecideRequest(scene=example_scene()).model_dump_json().encode()


class CountingSlowPlanner:
    """The real planner, 0.3 s slower per batch, counting the scenes it was given."""

    def __init__(self, planner):
        self._planner = planner
        self.scenes = 0
        self.started = threading.Event()
        """Set when a batch reaches the planner: a test waits on it rather than guessing a delay."""

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def decide_batch(self, scenes, *args, **kwargs):
        self.scenes += len(scenes)
        self.started.set()
        time.sleep(0.3)
        return self._planner.decide_batch(scenes, *args, **kwargs)


def test_expired_work_is_dropped_unplanned(service_factory, planner, raw):
    slow = CountingSlowPlanner(planner)
    service = service_factory(planner_override=slow, max_batch=1, instance="slow")
    get = raw(service)
    key = service.settings.keys.shared("decide")
    first: list[object] = []
    worker = threading.Thread(target=lambda: first.append(get(key, _request())))
    worker.start()
    assert slow.started.wait(5)  # the first request is in the planner now
    # This client waits 0.15 s: by the time the planner is free (~0.2 s later) nobody waits any more.
    # (It listens for 2 s here, to see what the service did with its request.)
    kind, error = get(key, _request(), deadline_attachment(0.15), timeout=2.0)
    worker.join(5)
    assert first and first[0][0] == "ok"
    assert (kind, error.code) == ("error", "expired"), error
    assert slow.scenes == 1  # the expired request never reached the planner
    # With time to spare, the same request is planned.
    assert get(key, _request(), deadline_attachment(2.0))[0] == "ok" and slow.scenes == 2


@pytest.mark.parametrize("attachment", [b"{", b'{"timeout_ms": -5}', b'{"timeout_ms": "soon"}', b"[1]"])
def test_a_malformed_deadline_is_refused(service, raw, attachment):
    kind, error = raw(service)(service.settings.keys.shared("decide"), _request(), attachment)
    assert (kind, error.code, error.field) == ("error", "invalid_request", "attachment"), error


def test_the_client_sends_its_deadline(service_factory, planner):
    """A client that gave up (its timeout passed while the planner was busy) costs no forward pass."""
    slow = CountingSlowPlanner(planner)
    service = service_factory(planner_override=slow, max_batch=1, instance="slow")
    with client_for(service, timeout=3.0) as patient, client_for(service, timeout=0.15, retries=0) as hasty:
        patient.decide(example_scene())  # connected, and the planner warm
        slow.started.clear()
        busy = threading.Thread(target=patient.decide, args=(example_scene(),))
        busy.start()
        assert slow.started.wait(5)  # the planner is busy for the next 0.3 s
        with pytest.raises(PickgraphError) as gave_up:
            hasty.decide(example_scene())
        busy.join(5)
        for _ in range(100):  # the expired job is dropped when the worker reaches it
            if service.stats.errors.get("expired"):
                break
            time.sleep(0.02)
    assert gave_up.value.code == "timeout"
    assert service.stats.errors.get("expired") == 1 and slow.scenes == 2


def test_metrics_over_http_and_zenoh(service_factory, raw):
    service = service_factory(instance="watched", metrics_port=0)
    get = raw(service)
    keys = service.settings.keys
    assert get(keys.shared("decide"), _request())[0] == "ok"
    assert get(keys.shared("decide"), b"{")[1].code == "malformed_json"
    with urllib.request.urlopen(f"http://127.0.0.1:{service.metrics_port}/metrics", timeout=5) as page:
        assert page.headers["Content-Type"] == METRICS_ENCODING
        text = page.read().decode()
    lines = set(text.splitlines())
    assert 'pickgraph_requests_total{endpoint="decide"} 2' in lines, text
    assert 'pickgraph_errors_total{code="malformed_json"} 1' in lines
    assert 'pickgraph_request_duration_seconds_count{endpoint="decide"} 2' in lines
    assert 'pickgraph_request_duration_seconds_bucket{endpoint="decide",le="+Inf"} 2' in lines
    assert "pickgraph_batch_size_count 1" in lines and 'pickgraph_batch_size_bucket{le="1"} 1' in lines
    model = service.planner.model_id
    assert (
        f'pickgraph_model_info{{model_id="{model}",instance="watched",fleet="{service.settings.fleet}"}} 1'
        in lines
    )
    kind, sample = get(keys.instance("watched", "metrics"))
    assert kind == "ok" and str(sample.encoding).startswith("text/plain")
    assert 'pickgraph_errors_total{code="malformed_json"} 1' in sample.payload.to_bytes().decode()


def test_a_log_line_per_request_and_per_error_and_plugin_tracebacks(service_factory, raw, caplog):
    class Broken:
        def perceive(self, frame):
            raise RuntimeError("lens cap on")

    service = service_factory(perception=Broken(), instance="logged")
    get = raw(service)
    keys = service.settings.keys
    with caplog.at_level(logging.DEBUG, logger="pickgraph.service"):
        get(keys.shared("decide"), _request())
        get(keys.shared("decide"), b"{")
        with client_for(service) as client, pytest.raises(Exception, match="lens cap on"):
            client.perceive(render_markers(example_scene("small_4")))
    records = [r for r in caplog.records if r.name == "pickgraph.service"]
    answered = [r for r in records if r.levelno == logging.DEBUG and "decide" in r.getMessage()]
    refused = [r for r in records if r.levelno == logging.INFO and "malformed_json" in r.getMessage()]
    plugin = [r for r in records if r.levelno == logging.WARNING and r.exc_info is not None]
    assert len(answered) == 1 and "answered" in answered[0].getMessage()
    assert len(refused) == 1
    assert len(plugin) == 1 and "lens cap on" in str(plugin[0].exc_info[1])


# --- plugins are checked against their Protocols -------------------------------------------------

_PLUGINS = """\
from pickgraph.proto.motion import JointTrajectory


class Garbage:
    def plan(self, request):
        return "a trajectory, honestly"


class NoPlan:
    pass


class Picky:
    def __init__(self, speed: float = 1.0):
        if speed <= 0:
            raise ValueError("speed must be positive")

    def plan(self, request):
        raise NotImplementedError
"""


@pytest.fixture
def fake_motion_plugins(tmp_path, monkeypatch):
    """Three ``pickgraph.motion`` entry points of an installed-looking distribution."""
    info = tmp_path / "fakemotion-0.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakemotion\nVersion: 0.0\n")
    (info / "entry_points.txt").write_text(
        "[pickgraph.motion]\ngarbage = fakemotion:Garbage\nnoplan = fakemotion:NoPlan\n"
        "picky = fakemotion:Picky\n"
    )
    (tmp_path / "fakemotion.py").write_text(_PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))


def test_a_plugin_returning_garbage_is_named(fake_motion_plugins):
    plugin = registry.load("motion", "garbage")
    with pytest.raises(
        registry.PluginError, match=r"motion plugin 'garbage': plan\(\) returned str, not JointTrajectory"
    ):
        plugin.plan(None)


def test_a_plugin_without_its_protocol_methods_is_refused_at_load(fake_motion_plugins):
    with pytest.raises(registry.PluginError, match=r"motion plugin 'noplan' .*lacks plan of MotionPlugin"):
        registry.load("motion", "noplan")


def test_a_plugin_construction_error_names_the_plugin(fake_motion_plugins):
    with pytest.raises(registry.PluginError, match="motion plugin 'picky' could not be built with speed=0"):
        registry.load("motion", "picky", speed=0)
    with pytest.raises(registry.PluginError, match=r"picky.*unexpected keyword"):
        registry.load("motion", "picky", sped=2)


# --- one-line errors ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (
            ["--perception", "hsv", "--perception-option", "types=abc"],
            "perception plugin 'hsv' could not be built",
        ),
        (["--log-level", "verbose"], "argument --log-level: invalid choice: 'VERBOSE'"),
        (["--lease-ms", "0"], "--lease-ms: Input should be greater than 0"),
        (["--fleet", "a/b"], "fleet 'a/b' must be letters"),
        (["--perception-option", "types"], "--perception-option wants KEY=VALUE"),
    ],
)
def test_serve_mistakes_are_one_line_errors(args, expected):
    result = subprocess.run(
        [sys.executable, "-m", "pickgraph", "serve", "--listen", "tcp/127.0.0.1:0", *args],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr and expected in result.stderr, result.stderr
    said = [line for line in result.stderr.splitlines() if not line.startswith(("usage", " "))]
    assert len(said) == 1, result.stderr  # argparse's usage for its own mistakes, then one line


# --- each setting defined once ----------------------------------------------------------------------


def test_serve_flags_default_to_the_settings_model():
    from pickgraph.cli import build_parser
    from pickgraph.cmdline.flags import values
    from pickgraph.service.commands import serve
    from pickgraph.service.settings import ServiceSettings

    args = build_parser("serve").parse_args(["serve", "--instance", "x"])
    assert ServiceSettings(**values(args, ServiceSettings)) == ServiceSettings(instance="x")
    args = build_parser("serve").parse_args(
        ["serve", "--max-batch", "7", "--listen", "tcp/a:1", "--listen", "tcp/b:2"]
    )
    settings = ServiceSettings(**values(args, ServiceSettings))
    assert settings.max_batch == 7 and settings.listen == ("tcp/a:1", "tcp/b:2")
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    help_text = parser.format_help()
    assert "(default 32)" in help_text and "decide requests per forward pass" in help_text


def test_train_flags_default_to_the_training_configs():
    from pickgraph.cli import build_parser
    from pickgraph.policy.network import PolicyConfig
    from pickgraph.policy.training import TrainConfig
    from pickgraph.policy.training_data import DataConfig

    args = build_parser("train").parse_args(["train", "--out", "x"])
    assert (args.types, args.conv, args.layers, args.hidden) == (
        PolicyConfig().n_types, PolicyConfig().conv, PolicyConfig().layers, PolicyConfig().hidden,
    )  # fmt: skip
    assert (args.demos, args.max_objects, args.max_stacks, args.random_yaw) == (
        DataConfig().demos, DataConfig().max_objects, DataConfig().max_stacks, True,
    )  # fmt: skip
    train = TrainConfig()
    given = (args.epochs, args.min_epochs, args.patience, args.batch_size, args.lr, args.seed, args.threads)
    assert given == (
        train.epochs, train.min_epochs, train.patience, train.batch_size, train.learning_rate, train.seed,
        train.threads,
    )  # fmt: skip
    assert build_parser("train").parse_args(["train", "--out", "x", "--no-yaw"]).random_yaw is False
