"""Fleet entry under loss: how soon after a router or an instance dies does a *new* client decide?

Starts a redundant pair of `pickgraph router` and two `pickgraph serve --mode client` instances
attached to both, on loopback. For each member in turn: SIGKILL it, then open new clients (each a
fresh zenoh session, as a new CLI process would) one after another until one decides; print the
time from the kill to that first decision, the failed attempts before it, and how long until the
fleet listing held every live instance again; then restart the member. Figures, no pass/fail.

With --spread: one router, three instances and --clients clients (threads, each its own session)
deciding in a loop with each --balance policy: the share of the decisions each instance answered,
then one instance SIGKILLed: how long each client waited for its first decision after the kill, how
many requests failed, and the survivors' shares. Before the kill the clients pause once, with nothing
under way, to count the decide requests the instances received beyond those asked for (hedged
copies, retries elsewhere).

    .venv/bin/python benchmarks/bench_fleet.py [--rounds 3]
    .venv/bin/python benchmarks/bench_fleet.py --spread [--clients 12] [--balance round_robin least_loaded]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from contextlib import ExitStack
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks.fleet_setup

from benchmarks.fleet_setup import SCENE_FILE, free_endpoint, kill_all, start_instance, start_router
from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto.messages import SceneGraph

SCENE = SceneGraph.model_validate_json(SCENE_FILE.read_bytes())


def spread(n_clients: int, balance: str, decisions: int) -> None:
    """Shares per instance, then one instance killed: the clients' wait for their next decision."""
    router, fleet, names = free_endpoint(), f"spread{int(time.time())}", ("alpha", "beta", "gamma")
    members = [start_router(router)]
    instances = {name: start_instance(fleet, name, [router]) for name in names}
    members += instances.values()
    log: list[tuple[int, float, float, str]] = []  # client, started, ended, instance or error code
    stop = threading.Event()
    asked, asking = [0], threading.Lock()  # decisions the clients asked for (a hedge asks twice)
    going = threading.Event()  # cleared: the clients pause between two decisions
    going.set()

    def loop(k: int, client: PickgraphClient) -> None:
        while not stop.is_set():
            going.wait()
            started = time.monotonic()
            with asking:
                asked[0] += 1
            try:
                outcome = client.decide(SCENE, scores=False).instance
            except PickgraphError as exc:
                outcome = f"error {exc.code}"
            log.append((k, started, time.monotonic(), outcome))  # list.append is atomic

    try:
        with ExitStack() as stack:
            clients = [
                stack.enter_context(
                    PickgraphClient(fleet=fleet, mode="client", connect=[router], balance=balance)  # type: ignore[arg-type]
                )
                for _ in range(n_clients)
            ]
            while any(c.instances() != list(names) for c in clients):
                time.sleep(0.05)
            threads = [threading.Thread(target=loop, args=kc, daemon=True) for kc in enumerate(clients)]
            began = time.monotonic()
            for thread in threads:
                thread.start()
            while len(log) < decisions:
                time.sleep(0.02)
            watcher = stack.enter_context(PickgraphClient(fleet=fleet, mode="client", connect=[router]))
            going.clear()
            paused = time.monotonic()
            while asked[0] > len(log):  # until no decision is under way
                time.sleep(0.01)
            received = sum(watcher.info(name).requests.get("decide", 0) for name in names)
            extra, asked_before = received - asked[0], asked[0]
            going.set()
            paused = time.monotonic() - paused
            time.sleep(0.5)  # the kill comes under load again
            instances["gamma"].kill()
            killed = time.monotonic()
            while len(log) < 2 * decisions or time.monotonic() < killed + 1.5:
                time.sleep(0.02)
            stop.set()
            going.set()
            for thread in threads:
                thread.join()
    finally:
        kill_all(members)

    def shares(entries: list[tuple[int, float, float, str]]) -> str:
        counts = Counter(outcome for *_, outcome in entries)
        return ", ".join(f"{name} {100 * n / len(entries):.1f} %" for name, n in sorted(counts.items()))

    before = [e for e in log if e[2] < killed]
    after = [e for e in log if e[1] >= killed + 1.0]
    waits = [min(e[2] for e in log if e[0] == k and e[2] > killed) - killed for k in range(n_clients)]
    errors = Counter(e[3] for e in log if e[3].startswith("error"))
    rate = len(before) / (killed - began - paused)
    print(f"\n{balance}: {n_clients} clients, 3 instances, {len(before)} decisions ({rate:.0f}/s)")
    print(f"  shares: {shares(before)}")
    print(
        f"  before the kill, decide requests the instances got beyond the {asked_before} asked for "
        f"(hedged copies, retries elsewhere): {extra}"
    )
    print(
        f"  gamma SIGKILLed: first decision after it per client: median "
        f"{1e3 * statistics.median(waits):.1f} ms, max {1e3 * max(waits):.1f} ms; "
        f"failed requests: {dict(errors) or 0}"
    )
    print(f"  shares from 1 s after the kill ({len(after)} decisions): {shares(after)}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3, help="kills of each member (default %(default)s)")
    parser.add_argument("--spread", action="store_true", help="shares per instance and a kill under load")
    parser.add_argument("--clients", type=int, default=12, help="--spread: client sessions (default 12)")
    parser.add_argument(
        "--balance", nargs="+", default=["round_robin", "least_loaded"], help="--spread: policies to run"
    )
    parser.add_argument("--decisions", type=int, default=600, help="--spread: decisions before the kill")
    args = parser.parse_args()
    if args.spread:
        for balance in args.balance:
            spread(args.clients, balance, args.decisions)
        return
    routers = [free_endpoint(), free_endpoint()]
    fleet = f"bench{int(time.time())}"

    def start_member(name: str) -> subprocess.Popen:
        if name.startswith("router"):
            k = "ab".index(name[-1])
            return start_router(routers[k], [routers[1 - k]])
        return start_instance(fleet, name, routers)

    def new_client() -> PickgraphClient:
        return PickgraphClient(fleet=fleet, mode="client", connect=routers, timeout=2.0, wait=2.0)

    def listing() -> list[str]:
        with new_client() as client:
            return client.discover()

    members = {name: start_member(name) for name in ("router-a", "router-b", "alpha", "beta")}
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
                members[victim] = start_member(victim)
                while set(listing()) != instances:
                    time.sleep(0.05)
    finally:
        kill_all(members.values())
    print(f"\n{args.rounds} kills of each member; a new client session per attempt (times from the SIGKILL)")
    header = ("killed", "first decision ms (median, max)", "failed attempts", "listing settled ms")
    print(f"{header[0]:10} {header[1]:32} {header[2]:16} {header[3]}")
    for victim, row in results.items():
        first_text = f"{statistics.median(row['first']):.0f}, {max(row['first']):.0f}"
        settled_text = f"{statistics.median(row['settled']):.0f}, {max(row['settled']):.0f}"
        print(f"{victim:10} {first_text:32} {max(row['failures']):<16.0f} {settled_text}")


if __name__ == "__main__":
    main()
