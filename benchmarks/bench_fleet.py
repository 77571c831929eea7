"""Fleet entry under loss: how soon after a router or an instance dies does a *new* client decide?

Starts a redundant pair of `pickgraph router` and two `pickgraph serve --mode client` instances
attached to both, on loopback. For each member in turn: SIGKILL it, then open new clients (each a
fresh zenoh session, as a new CLI process would) one after another until one decides; print the
time from the kill to that first decision, the failed attempts before it, and how long until the
fleet listing held every live instance again; then restart the member. Figures, no pass/fail.

    .venv/bin/python benchmarks/bench_fleet.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from tqdm import tqdm

from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto.messages import SceneGraph

REPO = Path(__file__).resolve().parents[1]
SCENE = SceneGraph.model_validate_json((REPO / "pickgraph" / "examples" / "stacks_18.json").read_bytes())


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def start(*args: str, ready: str) -> subprocess.Popen:
    process = subprocess.Popen(
        [sys.executable, "-m", "pickgraph", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith(ready):
            return process
    raise RuntimeError(f"pickgraph {args[0]} exited before it was ready")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3, help="kills of each member (default %(default)s)")
    args = parser.parse_args()
    routers = [free_endpoint(), free_endpoint()]
    fleet = f"bench{int(time.time())}"

    def start_router(k: int) -> subprocess.Popen:
        return start(
            "router", "--listen", routers[k], "--connect", routers[1 - k], ready="pickgraph router: ready"
        )

    def start_instance(name: str) -> subprocess.Popen:
        return start(
            "serve", "--mode", "client", "--connect", routers[0], "--connect", routers[1],
            "--fleet", fleet, "--instance", name, ready="pickgraph serve: ready",
        )  # fmt: skip

    def new_client() -> PickgraphClient:
        return PickgraphClient(fleet=fleet, mode="client", connect=routers, timeout=2.0, wait=2.0)

    def listing() -> list[str]:
        with new_client() as client:
            return client.discover()

    members = {"router-a": start_router(0), "router-b": start_router(1)}
    members |= {name: start_instance(name) for name in ("alpha", "beta")}
    instances = {"alpha", "beta"}
    results: dict[str, dict[str, list[float]]] = {}
    try:
        for _ in tqdm(range(args.rounds), desc="rounds"):
            for victim in ("alpha", "router-a", "beta", "router-b"):
                members[victim].kill()
                members[victim].wait()
                killed = time.monotonic()
                failures = 0
                while True:
                    try:
                        with new_client() as client:
                            client.decide(SCENE)
                        break
                    except PickgraphError:
                        failures += 1
                first_decision = time.monotonic() - killed
                live = instances - {victim}
                while set(listing()) != live:
                    time.sleep(0.02)
                settled = time.monotonic() - killed
                row = results.setdefault(victim, {"first": [], "failures": [], "settled": []})
                row["first"].append(first_decision * 1e3)
                row["failures"].append(failures)
                row["settled"].append(settled * 1e3)
                members[victim] = (
                    start_router("ab".index(victim[-1]))
                    if victim.startswith("router")
                    else (start_instance(victim))
                )
                while set(listing()) != instances:
                    time.sleep(0.05)
    finally:
        for process in members.values():
            process.kill()
            process.wait()
    print(f"\n{args.rounds} kills of each member; a new client session per attempt (times from the SIGKILL)")
    header = ("killed", "first decision ms (median, max)", "failed attempts", "listing settled ms")
    print(f"{header[0]:10} {header[1]:32} {header[2]:16} {header[3]}")
    for victim, row in results.items():
        first = f"{statistics.median(row['first']):.0f}, {max(row['first']):.0f}"
        settled = f"{statistics.median(row['settled']):.0f}, {max(row['settled']):.0f}"
        print(f"{victim:10} {first:32} {max(row['failures']):<16.0f} {settled}")


if __name__ == "__main__":
    main()
