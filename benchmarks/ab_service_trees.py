"""A/B of source trees of the service, interleaved: each tree's ``pickgraph serve`` and its client
run side by side, and requests go to the trees in turn, a block at a time, so that the load of a
shared machine falls on every tree alike.

Prepare an older tree (read-only on the repository), then compare it with the working tree:

    git worktree add /tmp/old bcdaf5c
    mkdir -p /tmp/oldpkg/pickgraph && cp -r /tmp/old/pickgraph/* /tmp/oldpkg/pickgraph/
    for d in policy proto service clients plugins; do ln -s /tmp/old/$d /tmp/oldpkg/pickgraph/$d; done
    .venv/bin/python benchmarks/ab_service_trees.py /tmp/oldpkg now                 # raw zenoh gets
    .venv/bin/python benchmarks/ab_service_trees.py /tmp/oldpkg now --client --scores   # PickgraphClient

A tree can also be the working tree with some files as they were (``/tmp/refpkg``, built as in
``benchmarks/check_decisions.py``), to see what one change bought.

Each tree runs in a worker process of its own (``PYTHONPATH`` on the tree, started outside the
repository so that the working tree does not shadow it, and a fleet name of its own so that one
tree's client never reaches the other's service), which starts the tree's service and, with
``--client``, uses the tree's own ``PickgraphClient`` (request building, reply parsing and all).
Printed per tree and per round: p50 of the round trip, of the service's own ``timings_ms.total``
(arrival to the reply being built), and of their difference (zenoh, the client's side, building and
sending the reply); the CPU per request of the service (from /proc) and of the clients' process;
the requests per second. ``--load 16``: 16 clients at once per tree, each with its own session.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def service_cpu_s(pid: int) -> float:
    """CPU seconds the process has used so far (user + system)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def caller(args: argparse.Namespace, where: str) -> tuple[Callable[[], float], Callable[[], None]]:
    """One client with its own session: a function making one request (the service's
    ``timings_ms.total`` back), and one closing the session."""
    import zenoh

    scene = json.loads((REPO / "pickgraph" / "examples" / f"{args.scene}.json").read_text())
    if args.client:
        from pickgraph.clients.client import PickgraphClient
        from pickgraph.proto.messages import SceneGraph

        graph = SceneGraph.model_validate(scene)
        client = PickgraphClient(fleet=args.fleet, connect=[where], timeout=5.0).open()
        return lambda: client.decide(graph, scores=args.scores).timings_ms.total, client.close
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([where]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    body = {"protocol": "pickgraph/1", "scene": scene, "options": {"scores": args.scores}}
    payload = json.dumps(body).encode()
    attachment = b'{"timeout_ms": 5000}' if args.attachment else None
    encoding = zenoh.Encoding("application/json")

    def one() -> float:
        replies = list(
            session.get(
                f"pickgraph/{args.fleet}/decide",
                payload=payload,
                encoding=encoding,
                timeout=5.0,
                consolidation=zenoh.ConsolidationMode.NONE,
                attachment=attachment,
            )
        )
        answer = replies[0].ok
        assert answer is not None, "the service refused a benchmark request"
        return json.loads(answer.payload.to_bytes())["timings_ms"]["total"]

    return one, session.close


def worker(args: argparse.Namespace) -> int:
    """One tree: its service, its clients; answers ``go N`` on stdin with a JSON line of timings."""
    where = free_endpoint()
    # A fleet of its own: peers learn of each other (gossip), and a shared name would let one tree's
    # client reach the other tree's service.
    command = [sys.executable, "-m", "pickgraph", "serve", "--listen", where, "--fleet", args.fleet]
    service = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert service.stdout is not None
    for line in service.stdout:
        if line.startswith("pickgraph serve: ready"):
            break
    callers = [caller(args, where) for _ in range(args.load)]
    try:
        time.sleep(0.5)
        print("ready", flush=True)
        for line in sys.stdin:
            count = int(line.split()[1]) // args.load
            round_trips: list[float] = []
            inside: list[float] = []

            def run(
                one: Callable[[], float], count: int, round_trips: list[float], inside: list[float]
            ) -> None:
                for _ in range(count):
                    start = time.perf_counter()
                    total = one()
                    round_trips.append((time.perf_counter() - start) * 1e3)
                    inside.append(total)

            cpu_before, client_before = service_cpu_s(service.pid), time.process_time()
            wall = time.perf_counter()
            threads = [
                threading.Thread(target=run, args=(one, count, round_trips, inside)) for one, _ in callers
            ]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
            timings = {
                "rtt": round_trips,
                "inside": inside,
                "cpu_ms": (service_cpu_s(service.pid) - cpu_before) * 1e3,
                "client_cpu_ms": (time.process_time() - client_before) * 1e3,
                "wall_s": time.perf_counter() - wall,
            }
            print(json.dumps(timings), flush=True)
    finally:
        for _, close in callers:
            close()
        service.terminate()
        service.wait(10)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("trees", nargs="+", help="prepared source trees, or 'now' for the working tree")
    parser.add_argument("--client", action="store_true", help="use each tree's PickgraphClient")
    parser.add_argument("--scores", action="store_true", help="ask for scores (PickgraphClient's default)")
    parser.add_argument("--attachment", action="store_true", help="raw gets: send a deadline attachment")
    parser.add_argument("--scene", default="stacks_18", help="an example scene (default %(default)s)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (default %(default)s)")
    parser.add_argument(
        "--blocks", type=int, default=10, help="blocks per tree and round (default %(default)s)"
    )
    parser.add_argument("--block", type=int, default=40, help="requests per block (default %(default)s)")
    parser.add_argument(
        "--load", type=int, default=1, help="concurrent clients per tree (default %(default)s)"
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--fleet", default="ab", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args)
    workers = []
    for index, tree in enumerate(args.trees):
        env = dict(os.environ) if tree == "now" else {**os.environ, "PYTHONPATH": tree}
        command = [sys.executable, str(Path(__file__).resolve()), "--worker", tree, tree]
        command += [f"--scene={args.scene}", f"--load={args.load}", f"--fleet=ab{index}"] + [
            f"--{f}" for f in ("client", "scores", "attachment") if getattr(args, f)
        ]
        process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd="/"
        )
        assert process.stdout is not None
        if process.stdout.readline().strip() != "ready":
            raise SystemExit(f"the worker for {tree} did not start")
        workers.append(process)

    def block(process: subprocess.Popen[str], count: int) -> dict[str, Any]:
        assert process.stdin is not None and process.stdout is not None
        process.stdin.write(f"go {count}\n")
        process.stdin.flush()
        return json.loads(process.stdout.readline())

    try:
        for process in workers:
            block(process, 100)  # warm-up
        mode = "PickgraphClient" if args.client else "raw zenoh gets"
        print(
            f"{args.scene}, {mode}, {args.load} client(s), scores {args.scores}, attachment {args.attachment}"
        )
        for r in range(args.rounds):
            got: list[dict[str, list[float]]] = [
                {"rtt": [], "inside": [], "cpu_ms": [], "client_cpu_ms": [], "wall_s": []} for _ in workers
            ]
            for _ in range(args.blocks):
                for k, process in enumerate(workers):
                    out = block(process, args.block)
                    got[k]["rtt"] += out["rtt"]
                    got[k]["inside"] += out["inside"]
                    got[k]["cpu_ms"].append(out["cpu_ms"])
                    got[k]["client_cpu_ms"].append(out["client_cpu_ms"])
                    got[k]["wall_s"].append(out["wall_s"])
            for tree, g in zip(args.trees, got, strict=True):
                rtt, inside = float(np.median(g["rtt"])), float(np.median(g["inside"]))
                cpu, client_cpu = (sum(g[k]) / len(g["rtt"]) for k in ("cpu_ms", "client_cpu_ms"))
                print(
                    f"round {r + 1} {tree:14s} round trip p50 {rtt:.3f} ms, inside the service {inside:.3f}, "
                    f"outside {rtt - inside:.3f}; CPU per request: service {cpu:.3f}, "
                    f"client {client_cpu:.3f} ms; {len(g['rtt']) / sum(g['wall_s']):.0f} req/s"
                )
    finally:
        for process in workers:
            assert process.stdin is not None
            process.stdin.close()
            process.wait(20)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
