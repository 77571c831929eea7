"""Fleet scale from measurements: CPU per decision, what one instance sustains, instances per fleet.

``measure`` starts a `pickgraph router` and one `pickgraph serve --mode client` on loopback (the
fleet's layout, one member of each) and measures, on the example scene stacks_18:

1. CPU per decision: the instance's and the router's process CPU time (user + system, from
   /proc/PID/stat) over N decisions asked by closed-loop clients, at 1 and at 8 requests in flight;
   and the idle CPU of each over the same wall time (zenoh's keep-alives, the load reports).
2. What one instance sustains: open-loop Poisson arrivals at rising rates (gets with callbacks, so
   the generator itself is cheap), each for --step-s seconds; latency from each get's send to its
   reply (printed too: from its planned time, which adds the generator's own delays on a busy
   machine, and inside the instance); the highest rate whose p99 stays within --p99-ms with no
   error is the sustained rate.
3. The table: instances and router capacity for 100, 1,000 and 10,000 robots at one decision per
   pick of --pick-s seconds, from those figures.

``clients`` is a load of closed-loop clients (threads, each its own PickgraphClient) that logs every
request as one JSON line (``client``, ``start``, ``end`` in wall-clock seconds, ``outcome``: the
instance that answered or ``error CODE``) until SIGTERM/SIGINT or --seconds; the last line is a
summary ``{"started": N, "finished": N, "lost": N}`` (lost: never ended, even with an error).
tests/service/test_fleet_hosts.py runs it inside network namespaces.

    .venv/bin/python benchmarks/load_test.py measure [--decisions 2000] [--p99-ms 50]
    .venv/bin/python benchmarks/load_test.py clients --fleet F --mode client --connect E --out FILE
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import statistics
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks.fleet_setup

from benchmarks.fleet_setup import SCENE_FILE, free_endpoint, kill_all, start_instance, start_router

ROBOTS = (100, 1_000, 10_000)


# --- clients: a logged load --------------------------------------------------------------------------


def client_config(connect: list[str], lease_ms: int) -> Path:
    """A client-mode zenoh config with a short lease (the client's flags cannot set one)."""
    config = {
        "mode": "client",
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}},
    }
    handle, path = tempfile.mkstemp(prefix="pickgraph-client-", suffix=".json5")
    with os.fdopen(handle, "w") as out:
        json.dump(config, out)
    return Path(path)


def run_clients(args: argparse.Namespace) -> int:
    """Closed-loop clients until told to stop; every request one JSON line in --out."""
    from pickgraph.clients.client import PickgraphClient, PickgraphError
    from pickgraph.proto.messages import SceneGraph

    scene = SceneGraph.model_validate_json(SCENE_FILE.read_bytes())
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    lock = threading.Lock()
    counts = {"started": 0, "finished": 0}
    config = client_config(args.connect, args.lease_ms) if args.lease_ms else None
    options: dict[str, Any] = {
        "fleet": args.fleet,
        "timeout": args.timeout,
        "balance": args.balance,
        "wait": args.wait,
    }
    if config is not None:
        options["zenoh_config"] = config
    else:
        options |= {"mode": args.mode, "connect": args.connect}
    out = open(args.out, "w", buffering=1)  # noqa: SIM115 (closed below, after the threads)

    def loop(k: int, client: PickgraphClient) -> None:
        while not stop.is_set():
            with lock:
                counts["started"] += 1
            start = time.time()
            try:
                outcome = client.decide(scene, scores=False).instance
            except PickgraphError as exc:
                outcome = f"error {exc.code}"
            line = json.dumps({"client": k, "start": start, "end": time.time(), "outcome": outcome})
            with lock:
                counts["finished"] += 1
                out.write(line + "\n")
            if args.pause_s:
                stop.wait(args.pause_s)

    try:
        with ExitStack() as stack:
            clients = [stack.enter_context(PickgraphClient(**options)) for _ in range(args.clients)]
            print(f"load_test clients: ready; {args.clients} clients", flush=True)
            threads = [threading.Thread(target=loop, args=kc, daemon=True) for kc in enumerate(clients)]
            for thread in threads:
                thread.start()
            stop.wait(args.seconds)
            stop.set()
            bound = args.timeout * 3 + args.wait + 5  # longer than any one request may take
            for thread in threads:
                thread.join(timeout=bound)
    finally:
        if config is not None:
            config.unlink()
    with lock:
        summary = {**counts, "lost": counts["started"] - counts["finished"]}
        out.write(json.dumps(summary) + "\n")
        out.close()
    print(f"load_test clients: stopped; {json.dumps(summary)}", flush=True)
    return 0


# --- measure: CPU per decision, sustained rate, the table ---------------------------------------------


def cpu_s(pid: int) -> float:
    """A process's user + system CPU time so far (all its threads), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def machine_load() -> str:
    """The 1-minute load average and the CPU share other processes took over the last second."""

    def busy() -> tuple[int, int]:
        values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return sum(values) - values[3] - values[4], sum(values)

    b0, t0 = busy()
    time.sleep(1.0)
    b1, t1 = busy()
    return f"load average {os.getloadavg()[0]:.2f}, CPUs {100 * (b1 - b0) / max(t1 - t0, 1):.0f} % busy"


def closed_loop(clients: list, decisions: int, scene) -> float:
    """Ask ``decisions`` decisions over the clients (one thread each, one request in flight each);
    the wall time it took."""
    remaining = iter(range(decisions))
    lock = threading.Lock()

    def loop(client) -> None:
        while True:
            with lock:
                if next(remaining, None) is None:
                    return
            client.decide(scene, scores=False)

    threads = [threading.Thread(target=loop, args=(c,)) for c in clients]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return time.perf_counter() - started


@dataclass
class OpenLoop:
    """One open-loop run's latencies (ms): from the planned send time (the generator's own delay
    included), from the get's actual send, and inside the instance (the reply's ``timings_ms.total``)."""

    planned: list[float] = field(default_factory=list)
    sent: list[float] = field(default_factory=list)
    service: list[float] = field(default_factory=list)
    failed: int = 0


def open_loop(session, key: str, payload: bytes, rate: float, seconds: float) -> OpenLoop:
    """Poisson arrivals at ``rate`` per second for ``seconds``; a request fails on an error reply or
    none within 2 s."""
    import zenoh

    from pickgraph.proto.transport import JSON_ENCODING, deadline_attachment

    run = OpenLoop()
    lock = threading.Lock()
    pending = threading.Semaphore(0)
    attachment = deadline_attachment(2.0)
    rng = random.Random(1)
    planned = time.perf_counter()
    end = planned + seconds
    sent = 0
    while True:
        planned += rng.expovariate(rate)
        if planned >= end:
            break
        delay = planned - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        answered, left = [False], time.perf_counter()

        def on_reply(reply, planned=planned, left=left, answered=answered) -> None:  # type: ignore[no-untyped-def]
            now = time.perf_counter()
            with lock:
                answered[0] = True
                if reply.ok is None:
                    run.failed += 1
                    return
                run.planned.append((now - planned) * 1e3)
                run.sent.append((now - left) * 1e3)
                run.service.append(json.loads(reply.ok.payload.to_bytes())["timings_ms"]["total"])

        def on_done(answered=answered) -> None:  # type: ignore[no-untyped-def]
            with lock:
                if not answered[0]:
                    run.failed += 1
            pending.release()

        session.get(
            key,
            zenoh.handlers.Callback(on_reply, on_done),
            payload=payload,
            encoding=zenoh.Encoding(JSON_ENCODING),
            attachment=attachment,
            timeout=2.0,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        sent += 1
    for _ in range(sent):
        pending.acquire(timeout=5.0)
    return run


def p99(values: list[float]) -> float:
    return statistics.quantiles(values, n=100)[98] if len(values) >= 100 else max(values, default=math.inf)


def measure(args: argparse.Namespace) -> int:
    import zenoh

    from pickgraph.clients.client import PickgraphClient
    from pickgraph.proto.messages import DecideOptions, DecideRequest, SceneGraph

    scene = SceneGraph.model_validate_json(SCENE_FILE.read_bytes())
    router = free_endpoint()
    fleet = f"load{os.getpid()}"
    print(f"machine before: {machine_load()}", flush=True)
    processes = [start_router(router), start_instance(fleet, "solo", [router])]
    router_pid, instance_pid = processes[0].pid, processes[1].pid
    results: dict[str, Any] = {}
    try:
        with ExitStack() as stack:
            clients = [
                stack.enter_context(PickgraphClient(fleet=fleet, mode="client", connect=[router]))
                for _ in range(8)
            ]
            closed_loop(clients[:1], 50, scene)  # warm-up: the first forward passes are slower
            idle_wall = 2.0
            before = cpu_s(instance_pid), cpu_s(router_pid)
            time.sleep(idle_wall)
            idle = [
                (cpu_s(p) - b) / idle_wall for p, b in zip((instance_pid, router_pid), before, strict=True)
            ]
            results["idle_cpu_per_s"] = {"instance": idle[0], "router": idle[1]}
            print(f"idle: instance {1e3 * idle[0]:.1f} ms CPU/s, router {1e3 * idle[1]:.1f} ms CPU/s")
            for in_flight in (1, 8):
                before = cpu_s(instance_pid), cpu_s(router_pid)
                wall = closed_loop(clients[:in_flight], args.decisions, scene)
                spent = [cpu_s(p) - b for p, b in zip((instance_pid, router_pid), before, strict=True)]
                per = [1e3 * s / args.decisions for s in spent]
                results[f"cpu_ms_per_decision_{in_flight}"] = {"instance": per[0], "router": per[1]}
                print(
                    f"{args.decisions} decisions, {in_flight} in flight: {args.decisions / wall:.0f}/s; "
                    f"CPU per decision: instance {per[0]:.2f} ms, router {per[1]:.2f} ms ({machine_load()})",
                    flush=True,
                )
        request = DecideRequest(scene=scene, options=DecideOptions(scores=False)).model_dump_json().encode()
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([router]))
        config.insert_json5("scouting/multicast/enabled", "false")
        key = f"pickgraph/{fleet}/solo/decide"
        sustained = 0.0
        steps = []
        with zenoh.open(config) as session:
            for rate in args.rates:
                generator_before = time.process_time()
                run = open_loop(session, key, request, rate, args.step_s)
                generator = (time.process_time() - generator_before) / max(len(run.sent), 1) * 1e3
                step = {
                    "rate": rate,
                    "p50_ms": statistics.median(run.sent),
                    "p99_ms": p99(run.sent),
                    "p99_planned_ms": p99(run.planned),
                    "p99_service_ms": p99(run.service),
                    "failed": run.failed,
                }
                steps.append(step)
                print(
                    f"open loop {rate:>5.0f}/s: p50 {step['p50_ms']:6.1f} ms, p99 {step['p99_ms']:7.1f} ms "
                    f"(from the planned time {step['p99_planned_ms']:.1f} ms, inside the instance "
                    f"{step['p99_service_ms']:.1f} ms), failed {run.failed}, generator {generator:.2f} ms "
                    f"CPU/request ({machine_load()})",
                    flush=True,
                )
                if step["p99_ms"] > args.p99_ms or run.failed:
                    break
                sustained = rate
        results["open_loop"] = steps
        results["sustained_per_s"] = sustained
    finally:
        kill_all(processes)
    print(f"machine after: {machine_load()}")
    print(json.dumps(results))
    table(results, args)
    return 0


def table(results: dict[str, Any], args: argparse.Namespace) -> None:
    """Instances (N + 1: one spare, so that losing any one keeps the p99 bound) and router CPU."""
    sustained = results["sustained_per_s"]
    cpu = results["cpu_ms_per_decision_8"]
    print(
        f"\none decision per pick of {args.pick_s:g} s; an instance sustains {sustained:.0f}/s at "
        f"p99 <= {args.p99_ms:g} ms; CPU per decision: instance {cpu['instance']:.2f} ms, "
        f"router {cpu['router']:.2f} ms"
    )
    print(
        "| robots | decisions/s | instances (N+1) | instance CPU (cores) | router CPU (cores, whole fleet) |"
    )
    print("|---|---|---|---|---|")
    for robots in ROBOTS:
        demand = robots / args.pick_s
        instances = math.ceil(demand / sustained) + 1 if sustained else math.inf
        print(
            f"| {robots:,} | {demand:,.0f} | {instances} | {demand * cpu['instance'] / 1e3:.2f} | "
            f"{demand * cpu['router'] / 1e3:.2f} |"
        )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    commands = parser.add_subparsers(dest="command", required=True)
    m = commands.add_parser("measure", help="CPU per decision, sustained rate, the scale table")
    m.add_argument("--decisions", type=int, default=2000, help="decisions per CPU measurement")
    m.add_argument("--p99-ms", type=float, default=50.0, help="the latency bound (default 50 ms)")
    m.add_argument(
        "--rates", type=float, nargs="+", default=[50, 100, 150, 200, 250, 300, 400, 500, 600, 800],
        help="open-loop rates to try, in order (requests/s)",
    )  # fmt: skip
    m.add_argument("--step-s", type=float, default=5.0, help="seconds at each rate")
    m.add_argument("--pick-s", type=float, default=3.0, help="seconds per pick: one decision each")
    c = commands.add_parser("clients", help="closed-loop clients logging every request")
    c.add_argument("--fleet", default="default")
    c.add_argument("--mode", choices=("peer", "client"))
    c.add_argument("--connect", action="append", default=[])
    c.add_argument("--lease-ms", type=int, help="the clients' zenoh lease (a config file is written)")
    c.add_argument("--timeout", type=float, default=2.0)
    c.add_argument("--wait", type=float, default=2.0)
    c.add_argument("--balance", default="round_robin")
    c.add_argument("--clients", type=int, default=4)
    c.add_argument("--pause-s", type=float, default=0.0, help="pause after each request (a robot's pick)")
    c.add_argument("--seconds", type=float, default=None, help="stop after this long (default: on SIGTERM)")
    c.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    return measure(args) if args.command == "measure" else run_clients(args)


if __name__ == "__main__":
    sys.exit(main())
