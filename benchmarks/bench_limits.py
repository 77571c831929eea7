"""The service's bounds, measured (printed, never asserted): how soon ``pickgraph serve`` is gone
after SIGTERM/SIGINT under 16 busy clients (target: 2 s), and its memory (RSS) before and after
oversized messages (target: back near the baseline).

    .venv/bin/python benchmarks/bench_limits.py [--rounds 3] [--huge]

--huge also sends a 2 GiB model push (zenoh drops it at its message-size bound; the client
allocates the 2 GiB, and sending it takes ~20 s).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto import messages as m
from pickgraph.proto.transport import FRAMES_ENCODING
from pickgraph.service.settings import TRANSPORT_MAX_MESSAGE_BYTES

REPO = Path(__file__).resolve().parents[1]
SCENE = m.SceneGraph.model_validate_json((REPO / "pickgraph" / "examples" / "stacks_18.json").read_bytes())


def _serve(*extra: str) -> tuple[subprocess.Popen[str], str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        where = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    command = [sys.executable, "-m", "pickgraph", "serve", "--listen", where, "--fleet", "limits", *extra]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("pickgraph serve: ready"):
            threading.Thread(target=process.stdout.read, daemon=True).start()  # keep the pipe drained
            return process, where
    raise SystemExit("pickgraph serve did not start")


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def shutdown_s(sig: signal.Signals, clients: int) -> tuple[float, int]:
    """Seconds from the signal until the process is gone, with ``clients`` deciding all along."""
    process, where = _serve()
    stop, answered = threading.Event(), [0] * clients

    def keep_asking(k: int) -> None:
        with PickgraphClient(fleet="limits", connect=[where], timeout=2.0, retries=0, wait=0.2) as client:
            while not stop.is_set():
                try:
                    client.decide(SCENE, scores=False)
                    answered[k] += 1
                except PickgraphError:
                    pass

    threads = [threading.Thread(target=keep_asking, args=(k,)) for k in range(clients)]
    for thread in threads:
        thread.start()
    while min(answered) == 0:
        time.sleep(0.05)
    time.sleep(1.0)
    start = time.monotonic()
    process.send_signal(sig)
    process.wait(30)
    took = time.monotonic() - start
    stop.set()
    for thread in threads:
        thread.join(10)
    return took, sum(answered)


def memory(huge: bool) -> None:
    process, where = _serve("--accept-models", "--instance", "x")
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([where]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    frames = zenoh.Encoding(FRAMES_ENCODING)
    sizes = [("a model push of 64 MiB + 1 B (over the model limit)", m.MAX_MODEL_BYTES + 1)] * 2
    sizes.append(("a message 8 MiB over zenoh's bound", TRANSPORT_MAX_MESSAGE_BYTES + (8 << 20)))
    sizes += [("a 2 GiB model push", 2 << 30)] if huge else []
    try:
        with (
            zenoh.open(config) as session,
            PickgraphClient(fleet="limits", connect=[where], wait=5) as client,
        ):
            for _ in range(50):
                client.decide(SCENE)
            print(f"  RSS after 50 decisions (baseline): {rss_mib(process.pid):7.1f} MiB")
            for label, size in sizes:
                start = time.monotonic()
                replies = list(
                    session.get(
                        "pickgraph/limits/x/model", payload=bytes(size), encoding=frames, timeout=10.0
                    )
                )
                answer = (
                    "no reply"
                    if not replies
                    else replies[0].err.payload.to_bytes()[:60].decode(errors="replace")
                )
                for _ in range(20):
                    client.decide(SCENE)
                time.sleep(6.0)  # the idle worker trims at least every 5 s
                print(
                    f"  {label}: answered {answer!r} in {time.monotonic() - start - 6.0:.2f} s; "
                    f"RSS {rss_mib(process.pid):7.1f} MiB"
                )
    finally:
        process.terminate()
        process.wait(10)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3, help="shutdowns per signal (default %(default)s)")
    parser.add_argument("--clients", type=int, default=16, help="busy clients (default %(default)s)")
    parser.add_argument("--huge", action="store_true", help="also push 2 GiB")
    args = parser.parse_args()
    print(f"1. exit after a signal under {args.clients} clients (target <= 2 s)")
    for sig in (signal.SIGTERM, signal.SIGINT):
        runs = [shutdown_s(sig, args.clients) for _ in range(args.rounds)]
        times = ", ".join(f"{took:.2f}" for took, _ in runs)
        print(
            f"  {sig.name}: {times} s (ratio of the worst to the target {max(t for t, _ in runs) / 2.0:.2f})"
        )
    print("2. memory around oversized messages")
    memory(args.huge)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
