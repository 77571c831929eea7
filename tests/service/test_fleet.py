"""Fleet entry: `pickgraph router`, a fleet that survives the loss of any one member, `info --all`.

Real processes on loopback: routers and instances are `pickgraph router` / `pickgraph serve`
subprocesses, and every check is a new `pickgraph` CLI process, as a new user would start one.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from contextlib import ExitStack

import pytest

from pickgraph.proto import messages as m
from tests.helpers import EXAMPLES, REPO, RouterProcess, endpoint, free_port, unique_fleet

pytestmark = pytest.mark.slow


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pickgraph", *args], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


def fleet_listing(connection: tuple[str, ...]) -> dict[str, str]:
    """instance -> health, as a new `pickgraph info --all --json` process sees the fleet."""
    listed = cli("info", "--all", "--json", *connection)
    assert listed.returncode == 0, listed.stderr
    return {member["instance"]: member["health"] for member in json.loads(listed.stdout)["instances"]}


def wait_for_listing(connection: tuple[str, ...], expected: set[str], within: float = 15.0) -> None:
    """Until the fleet lists exactly ``expected``, all healthy (a restarted member takes a moment)."""
    give_up = time.monotonic() + within
    while True:
        listing = fleet_listing(connection)
        if listing == dict.fromkeys(expected, "ok"):
            return
        assert time.monotonic() < give_up, f"the fleet lists {listing}, not {sorted(expected)}"
        time.sleep(0.3)


def assert_new_client_decides(connection: tuple[str, ...], live: set[str]) -> None:
    decided = cli("decide", "--scene", str(EXAMPLES / "stacks_18.json"), "--json", *connection)
    assert decided.returncode == 0, decided.stderr
    reply = m.DecideReply.model_validate_json(decided.stdout)
    assert reply.status == "ok" and reply.instance in live


def test_router_help_ready_and_sigterm(router_process):
    port = free_port()
    router = router_process("--listen", endpoint(port)).wait_ready()
    assert endpoint(port) in router.lines[0]
    started = time.monotonic()
    router.process.send_signal(signal.SIGTERM)
    assert router.process.wait(5) == 0
    assert time.monotonic() - started < 2.0
    assert router.lines[-1] == "pickgraph router: stopped"
    # The port is taken: a one-line error, no traceback.
    holder = router_process("--listen", endpoint(port)).wait_ready()
    second = cli("router", "--listen", endpoint(port))
    assert second.returncode == 1 and "Traceback" not in second.stderr
    assert second.stderr.count("\n") == 1 and "Address already in use" in second.stderr
    holder.kill()


def test_killing_any_one_router_or_instance_leaves_the_fleet_reachable(router_process, serve_process):
    """A redundant pair of routers, two instances attached to both: each member in turn is killed
    (SIGKILL), a new client must still decide and list every live instance, then it comes back."""
    ports = free_port(), free_port()
    routers = [endpoint(p) for p in ports]
    fleet = unique_fleet()

    def start_router(k: int) -> RouterProcess:
        return router_process("--listen", routers[k], "--connect", routers[1 - k]).wait_ready()

    def start_instance(name: str):
        process = serve_process(
            "--mode", "client", "--connect", routers[0], "--connect", routers[1],
            "--fleet", fleet, "--instance", name,
        )  # fmt: skip
        process.wait_ready()
        return process

    members = {"router-a": start_router(0), "router-b": start_router(1)}
    members |= {name: start_instance(name) for name in ("alpha", "beta")}
    instances = {"alpha", "beta"}
    connection = ("--mode", "client", "--connect", routers[0], "--connect", routers[1], "--fleet", fleet)
    wait_for_listing(connection, instances)

    for victim in ("alpha", "router-a", "beta", "router-b"):
        members[victim].process.kill()
        members[victim].process.wait()
        live = instances - {victim}
        assert_new_client_decides(connection, live)
        wait_for_listing(connection, live)
        members[victim] = (
            start_router("ab".index(victim[-1])) if victim.startswith("router") else (start_instance(victim))
        )
        wait_for_listing(connection, instances)


def test_peer_fleet_without_routers_survives_either_instance(serve_process):
    """No router: the second instance listens on its own well-known port and links to the first;
    clients are given both endpoints, so either instance can die."""
    ports = free_port(), free_port()
    first, second = endpoint(ports[0]), endpoint(ports[1])
    fleet = unique_fleet()
    alpha = serve_process("--listen", first, "--fleet", fleet, "--instance", "alpha")
    beta = serve_process("--listen", second, "--connect", first, "--fleet", fleet, "--instance", "beta")
    alpha.wait_ready()
    beta.wait_ready()
    connection = ("--connect", first, "--connect", second, "--fleet", fleet)
    wait_for_listing(connection, {"alpha", "beta"})
    alpha.process.kill()
    alpha.process.wait()
    assert_new_client_decides(connection, {"beta"})
    wait_for_listing(connection, {"beta"})
    alpha = serve_process("--listen", first, "--connect", second, "--fleet", fleet, "--instance", "alpha")
    alpha.wait_ready()
    wait_for_listing(connection, {"alpha", "beta"})
    beta.process.kill()
    beta.process.wait()
    assert_new_client_decides(connection, {"alpha"})


def test_info_all_shows_model_load_and_health(router_process, serve_process):
    port, fleet = free_port(), unique_fleet()
    router = endpoint(port)
    router_process("--listen", router).wait_ready()
    processes = {
        name: serve_process("--mode", "client", "--connect", router, "--fleet", fleet, "--instance", name)
        for name in ("alpha", "beta")
    }
    for process in processes.values():
        process.wait_ready()
    connection = ("--mode", "client", "--connect", router, "--fleet", fleet, "--timeout", "1")
    wait_for_listing(connection, {"alpha", "beta"})
    assert_new_client_decides(connection, {"alpha", "beta"})

    readable = cli("info", "--all", *connection)
    assert readable.returncode == 0, readable.stderr
    title, header, *lines = readable.stdout.splitlines()
    assert title == f"fleet {fleet}: 2 live instances"
    assert header.split() == ["INSTANCE", "HEALTH", "MODEL", "TYPES", "LOAD"]
    info = m.InfoReply.model_validate_json(cli("info", "--instance", "alpha", "--json", *connection).stdout)
    rows = {line.split()[0]: line.split(maxsplit=4) for line in lines}
    assert set(rows) == {"alpha", "beta"}
    for _, health, model, types, load in rows.values():
        assert (health, model, types) == ("ok", info.model_id, str(info.n_types))
        assert re.fullmatch(r"\d+ req \([\d.]+/s\).*", load), load
    # The spelling: a bare --fleet lists the (default) fleet.
    bare = cli("info", "--fleet", "--mode", "client", "--connect", router)
    assert bare.returncode == 1 and "no live instance in fleet 'default'" in bare.stderr

    # A hung instance keeps its liveliness token until its lease ends: listed, but as not answering.
    processes["beta"].process.send_signal(signal.SIGSTOP)
    try:
        assert fleet_listing(connection) == {"alpha": "ok", "beta": "no reply"}
    finally:
        processes["beta"].process.send_signal(signal.SIGCONT)


def test_serve_in_client_mode_says_what_to_start():
    nowhere = endpoint(free_port())
    for args, hint in (
        ((), "name them with --connect"),
        (("--connect", nowhere), f"no router answers at {nowhere}: start one there with `pickgraph router"),
    ):
        result = cli("serve", "--mode", "client", "--fleet", unique_fleet(), *args)
        assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
        (line,) = result.stderr.splitlines()
        assert line.startswith("pickgraph serve: cannot open the zenoh session: ") and hint in line


# --- spreading the load ------------------------------------------------------------------------------


class DecisionLog:
    """Every request of a set of client threads: (client, started, ended, instance or error code)."""

    def __init__(self) -> None:
        self.entries: list[tuple[int, float, float, str]] = []
        self._lock = threading.Lock()

    def add(self, client: int, started: float, outcome: str) -> None:
        with self._lock:
            self.entries.append((client, started, time.monotonic(), outcome))

    def count(self) -> int:
        with self._lock:
            return len(self.entries)

    def between(self, start: float, end: float) -> list[tuple[int, float, float, str]]:
        """The requests that started at or after ``start`` and ended before ``end``."""
        with self._lock:
            return [e for e in self.entries if e[1] >= start and e[2] < end]


def shares(entries: list[tuple[int, float, float, str]]) -> dict[str, float]:
    answered = Counter(outcome for *_, outcome in entries)
    return {name: count / len(entries) for name, count in sorted(answered.items())}


def run_clients(clients: list, stop: threading.Event, log: DecisionLog) -> list[threading.Thread]:
    """One thread per client deciding in a loop until ``stop``; a failed request is logged by its code."""
    from pickgraph.clients.client import PickgraphError

    scene = m.SceneGraph.model_validate_json((EXAMPLES / "stacks_18.json").read_bytes())

    def loop(k: int, client) -> None:
        while not stop.is_set():
            started = time.monotonic()
            try:
                outcome = client.decide(scene, scores=False).instance
            except PickgraphError as exc:
                outcome = f"error {exc.code}"
            log.add(k, started, outcome)

    threads = [threading.Thread(target=loop, args=(k, c), daemon=True) for k, c in enumerate(clients)]
    for thread in threads:
        thread.start()
    return threads


def test_load_spreads_over_three_instances_and_leaves_a_killed_one_within_a_second(
    router_process, serve_process
):
    """12 clients (round robin, the default) on 3 instances: each instance answers 25-42 % of the
    decisions; one SIGKILLed, its share moves to the other two within 1 s and no request fails."""
    from pickgraph.clients.client import PickgraphClient

    router, fleet, names = endpoint(free_port()), unique_fleet(), ("alpha", "beta", "gamma")
    router_process("--listen", router).wait_ready()
    processes = {
        name: serve_process("--mode", "client", "--connect", router, "--fleet", fleet, "--instance", name)
        for name in names
    }
    for process in processes.values():
        process.wait_ready()
    with ExitStack() as stack:
        clients = [
            stack.enter_context(PickgraphClient(fleet=fleet, mode="client", connect=[router], wait=3.0))
            for _ in range(12)
        ]
        give_up = time.monotonic() + 10
        while any(c.instances() != list(names) for c in clients):
            assert time.monotonic() < give_up, [c.instances() for c in clients]
            time.sleep(0.05)
        stop, log = threading.Event(), DecisionLog()
        threads = run_clients(clients, stop, log)
        try:
            started = time.monotonic()
            while log.count() < 480:
                assert time.monotonic() - started < 60, f"only {log.count()} decisions in 60 s"
                time.sleep(0.05)
            processes["gamma"].process.kill()  # SIGKILL: no goodbye
            killed = time.monotonic()
            while log.count() < 960 or time.monotonic() < killed + 1.5:
                assert time.monotonic() - killed < 60, f"only {log.count()} decisions"
                time.sleep(0.05)
        finally:
            stop.set()
            for thread in threads:
                thread.join(timeout=10)
    before = shares(log.between(0.0, killed))
    assert set(before) == set(names) and all(0.25 <= s <= 0.42 for s in before.values()), before
    # From 1 s after the kill on, the two survivors answer everything, about evenly.
    after = shares(log.between(killed + 1.0, float("inf")))
    assert set(after) == {"alpha", "beta"} and all(0.35 <= s <= 0.65 for s in after.values()), after
    # Nothing failed, and no client waited over 1 s for its first decision after the kill.
    assert not [e for e in log.entries if e[3].startswith("error")]
    for k in range(len(clients)):
        first_after = min(e[2] for e in log.entries if e[0] == k and e[2] > killed)
        assert first_after - killed < 1.0, (k, first_after - killed)


@pytest.fixture
def pair(service_factory):
    """Two in-process instances of one fleet, the second linked to the first: the fleet, the first's
    endpoint, the two services."""
    fleet, first = unique_fleet(), endpoint(free_port())
    alpha = service_factory(fleet=fleet, instance="alpha", listen=(first,))
    beta = service_factory(fleet=fleet, instance="beta", listen=(endpoint(free_port()),), connect=(first,))
    return fleet, first, (alpha, beta)


def _open_on(fleet: str, where: str, **options):
    from pickgraph.clients.client import PickgraphClient

    client = PickgraphClient(fleet=fleet, connect=[where], **options).open()
    give_up = time.monotonic() + 10
    while client.instances() != ["alpha", "beta"]:
        assert time.monotonic() < give_up, client.instances()
        time.sleep(0.05)
    return client


def test_each_balance_policy_spreads_as_it_says(pair):
    """round_robin alternates; shared keeps to the one instance zenoh picks; least_loaded uses both."""
    fleet, where, _ = pair
    scene = m.SceneGraph.model_validate_json((EXAMPLES / "stacks_18.json").read_bytes())
    answered = {}
    for balance in ("round_robin", "shared", "least_loaded"):
        client = _open_on(fleet, where, balance=balance)
        try:
            answered[balance] = Counter(client.decide(scene, scores=False).instance for _ in range(40))
        finally:
            client.close()
    assert answered["round_robin"] == {"alpha": 20, "beta": 20}
    assert len(answered["shared"]) == 1
    assert set(answered["least_loaded"]) == {"alpha", "beta"}


def test_least_loaded_hears_the_reports_and_weighs_by_them(pair):
    """Each instance publishes a LoadReport twice a second; a least_loaded client hears it, and sends
    a busy instance (9 requests queued) about 1 % of its requests, an idle one the rest."""
    from pickgraph.clients.client import PickgraphClient
    from pickgraph.service.load import LOAD_INTERVAL_S, LoadReport

    fleet, where, (alpha, _) = pair
    client = _open_on(fleet, where, balance="least_loaded")
    try:
        give_up = time.monotonic() + 5 * LOAD_INTERVAL_S + 2
        while client.load_of("alpha") is None or client.load_of("beta") is None:
            assert time.monotonic() < give_up, "no load report heard"
            time.sleep(0.05)
        assert 0.0 <= client.load_of("alpha") <= 1.0  # idle: nothing queued, a little busy
        for name, load in {"alpha": 0.0, "beta": 9.0}.items():  # as if beta had reported 9 queued
            client.rotation.saw_load(name, load, interval_s=60.0)
        chosen = Counter(client.rotation.choose(set()) for _ in range(4000))
        assert chosen["beta"] < 0.03 * 4000, chosen
        for name in ("alpha", "beta"):
            client.rotation.saw_load(name, 0.5, interval_s=60.0)
        chosen = Counter(client.rotation.choose(set()) for _ in range(4000))
        assert 0.45 * 4000 < chosen["beta"] < 0.55 * 4000, chosen
    finally:
        client.close()
    report = alpha.load_report()
    assert isinstance(report, LoadReport) and report.instance == "alpha" and report.queued == 0
    assert 0.0 <= report.busy <= 1.0 and report.interval_ms == LOAD_INTERVAL_S * 1e3
    assert alpha.info().keys["load"] == f"pickgraph/{fleet}/alpha/load"
    # A round robin client never subscribes: at 10,000 robots every report would reach every client.
    with PickgraphClient(fleet=fleet, connect=[where]) as plain:
        assert plain._load_watcher is None and plain.load_of("alpha") is None
