"""A loopback fleet for the fleet benchmarks (bench_fleet.py, load_test.py): free endpoints, and
`pickgraph router` / `pickgraph serve --mode client` subprocesses, each returned once it says it is
ready, with its output drained from then on (a full pipe would stall it)."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from collections.abc import Iterable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENE_FILE = REPO / "pickgraph" / "examples" / "stacks_18.json"
"""The scene every fleet benchmark decides on."""


def free_endpoint() -> str:
    """A loopback TCP endpoint whose port was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def start(*args: str, ready: str) -> subprocess.Popen:
    """``pickgraph ARGS``, once a line of its output starts with ``ready`` (RuntimeError if it exits)."""
    process = subprocess.Popen(
        [sys.executable, "-m", "pickgraph", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith(ready):
            threading.Thread(target=process.stdout.read, daemon=True).start()
            return process
    raise RuntimeError(f"pickgraph {args[0]} exited before it was ready")


def start_router(listen: str, peers: Iterable[str] = ()) -> subprocess.Popen:
    """A router listening on ``listen`` and linked to the routers at ``peers`` (a redundant pair)."""
    links = [arg for peer in peers for arg in ("--connect", peer)]
    return start("router", "--listen", listen, *links, ready="pickgraph router: ready")


def start_instance(fleet: str, name: str, routers: Iterable[str]) -> subprocess.Popen:
    """An instance of ``fleet`` in client mode, attached to every router of ``routers``."""
    links = [arg for router in routers for arg in ("--connect", router)]
    serve = ("serve", "--mode", "client", *links, "--fleet", fleet, "--instance", name)
    return start(*serve, ready="pickgraph serve: ready")


def kill_all(processes: Iterable[subprocess.Popen]) -> None:
    """SIGKILL each process and reap it."""
    for process in processes:
        process.kill()
        process.wait()
