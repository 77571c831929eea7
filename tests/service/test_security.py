"""The generated secure default (`pickgraph serve --init-security`): TLS, passwords, access control.

A real router and instance on loopback run the generated configs; nobody without a password can
decide or push a model, a robot can decide but not push, an operator can push.
"""

from __future__ import annotations

import stat
import subprocess
import sys
import time

import pytest

from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto import messages as m
from pickgraph.service.security import write_security
from tests.helpers import REPO, example_scene, free_port, unique_fleet

pytestmark = pytest.mark.slow
SHIPPED_MODEL = REPO / "pickgraph" / "models" / "default"


def _edited(source, tmp_path, name: str, **entries: str):
    """A copy of a generated config with zenoh entries replaced (key -> JSON5 value)."""
    import zenoh

    config = zenoh.Config.from_file(str(source))
    for key, value in entries.items():
        config.insert_json5(key, value)
    path = tmp_path / f"{name}.json5"
    path.write_text(str(config))
    return path


def _replies(config, key: str) -> int:
    """Replies (answers or errors) to a plain zenoh get on ``key`` from a session opened with ``config``."""
    import zenoh

    with zenoh.open(zenoh.Config.from_file(str(config))) as session:
        return len(list(session.get(key, timeout=2.0)))


def test_init_security_writes_private_secrets_and_says_how_to_use_them(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "pickgraph", "serve", "--init-security", str(tmp_path / "sec")],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "pickgraph router --zenoh-config" in result.stdout
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "sec").iterdir()}
    secret = {"ca.key", "router.key", "users.txt", "router.json5", "instance.json5", "robot.json5"}
    assert all(modes[name] == 0o600 for name in secret | {"operator.json5"}), modes
    assert modes["ca.pem"] & 0o044 and modes["router.pem"] & 0o044  # certificates are public
    users = (tmp_path / "sec" / "users.txt").read_text().split()
    assert [u.split(":")[0] for u in users] == ["router", "service", "robot", "operator"]
    assert len({u.split(":")[1] for u in users}) == 4  # a password each
    for mistake in (("--router-endpoint", "tcp/hostA:7447"), ("--namespace", "a/*")):
        wrong = subprocess.run(
            [sys.executable, "-m", "pickgraph", "serve", "--init-security", str(tmp_path / "x"), *mistake],
            capture_output=True, text=True, timeout=60, cwd=REPO,
        )  # fmt: skip
        assert wrong.returncode == 2 and wrong.stderr.count("\n") == 1 and "Traceback" not in wrong.stderr
        assert mistake[1] in wrong.stderr or "'*'" in wrong.stderr


@pytest.fixture
def secure_fleet(tmp_path, router_process, serve_process):
    """A router and one instance ``secure`` (taking models) on the generated configs:
    (files, router port, fleet)."""
    port, fleet = free_port(), unique_fleet()
    files = write_security(tmp_path / "sec", [f"tls/localhost:{port}"])
    router_process(
        "--zenoh-config", str(files.router_config), "--listen", f"tls/127.0.0.1:{port}"
    ).wait_ready()
    instance = serve_process(
        "--zenoh-config", str(files.instance_config),
        "--fleet", fleet, "--instance", "secure", "--accept-models",
    )  # fmt: skip
    instance.wait_ready()
    return files, port, fleet


def test_a_least_loaded_client_hears_the_load_reports(secure_fleet):
    files, _, fleet = secure_fleet
    for config in (files.robot_config, files.operator_config):
        with PickgraphClient(fleet=fleet, zenoh_config=config, wait=5.0, balance="least_loaded") as robot:
            assert robot.decide(example_scene()).instance == "secure"
            give_up = time.monotonic() + 5.0  # reports come every LOAD_INTERVAL_S
            while robot.load_of("secure") is None and time.monotonic() < give_up:
                time.sleep(0.05)
            assert robot.load_of("secure") is not None, config.name


def test_without_the_password_nobody_decides_or_pushes(tmp_path, secure_fleet):
    files, port, fleet = secure_fleet

    def client(config, **options) -> PickgraphClient:
        return PickgraphClient(fleet=fleet, zenoh_config=config, **options)

    # The robot's own password: it decides, and its info shows the fleet.
    with client(files.robot_config, wait=5.0) as robot:
        assert robot.decide(example_scene()).instance == "secure"
        model_before = robot.info("secure").model_id
        # Its push is denied by the router: zenoh answers a denied query with nothing at all.
        with pytest.raises(PickgraphError) as denied:
            client_push = robot.push_model(SHIPPED_MODEL, "secure")
            raise AssertionError(f"the robot pushed a model: {client_push}")
        assert denied.value.code == "unavailable"
        info = robot.info("secure")
        assert info.requests.get("model", 0) == 0 and info.model_id == model_before  # it never arrived

    # The operator's password opens the model endpoint: the instance answers (a model, or its reason).
    with client(files.operator_config, wait=5.0) as operator:
        try:
            assert isinstance(operator.push_model(SHIPPED_MODEL, "secure"), m.ModelReply)
        except PickgraphError as refusal:
            assert refusal.code not in ("unavailable", "timeout"), refusal
        assert operator.info("secure").requests["model"] == 1

    # Metrics over zenoh: the operator reads them, the robot gets nothing.
    metrics_key = f"pickgraph/{fleet}/secure/metrics"
    assert _replies(files.operator_config, metrics_key) == 1
    assert _replies(files.robot_config, metrics_key) == 0

    # Without a password, with a wrong one, or without TLS: refused at the handshake.
    strangers = {
        "no password": _edited(files.robot_config, tmp_path, "anonymous", **{"transport/auth/usrpwd": "{}"}),
        "wrong password": _edited(
            files.robot_config, tmp_path, "guess", **{"transport/auth/usrpwd/password": '"guess"'}
        ),
        "plain tcp": _edited(
            files.robot_config, tmp_path, "tcp",
            **{"connect/endpoints": f'["tcp/127.0.0.1:{port}"]', "transport/link/protocols": '["tcp"]'},
        ),
    }  # fmt: skip
    for name, config in strangers.items():
        started = time.monotonic()
        for attempt in ("decide", "push"):
            with pytest.raises(PickgraphError) as refused, client(config, wait=0.5) as stranger:
                if attempt == "decide":
                    stranger.decide(example_scene())
                else:
                    stranger.push_model(SHIPPED_MODEL, "secure")
            assert refused.value.code == "unavailable", (name, refused.value)
            assert "cannot join" in refused.value.message, (name, refused.value.message)
        assert time.monotonic() - started < 5.0, name
    with client(files.operator_config, wait=5.0) as operator:
        assert operator.info("secure").requests["model"] == 1  # no stranger's push arrived
