"""A/B of two source trees of the service: raw-zenoh round trips to ``pickgraph serve`` run from the
tree named (or from the working tree with ``now``), and the part outside the service.

Prepare an older tree (read-only on the repository) and alternate:

    mkdir -p /tmp/before && git archive bcdaf5c | tar -x -C /tmp/before
    (cd /tmp/before/pickgraph && for d in policy proto service clients plugins; do ln -s ../$d $d; done)
    for r in 1 2 3; do
        .venv/bin/python benchmarks/ab_service_trees.py /tmp/before
        .venv/bin/python benchmarks/ab_service_trees.py now [--attachment]
    done

Each run: 1500 sequential gets of ``small_4`` without scores, the first 200 not timed; p50 of the
round trip, of the service's own ``timings_ms.total``, and of their difference (zenoh, the
client's side, building and sending the reply).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("tree", help="a prepared source tree, or 'now' for the working tree")
    parser.add_argument("--attachment", action="store_true", help="send a deadline attachment")
    parser.add_argument("--requests", type=int, default=1500, help="gets (default %(default)s)")
    args = parser.parse_args()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        where = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    env = dict(os.environ) if args.tree == "now" else {**os.environ, "PYTHONPATH": args.tree}
    command = [sys.executable, "-m", "pickgraph", "serve", "--listen", where, "--fleet", "ab"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=env, cwd="/")
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("pickgraph serve: ready"):
            break
    scene = json.loads((REPO / "pickgraph" / "examples" / "small_4.json").read_text())
    payload = json.dumps({"protocol": "pickgraph/1", "scene": scene, "options": {"scores": False}}).encode()
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([where]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    extra = {"attachment": b'{"timeout_ms": 2000}'} if args.attachment else {}
    round_trips, inside = [], []
    try:
        with zenoh.open(config) as session:
            time.sleep(0.5)
            for i in range(args.requests):
                start = time.perf_counter()
                replies = list(
                    session.get(
                        "pickgraph/ab/decide",
                        payload=payload,
                        encoding=zenoh.Encoding("application/json"),
                        timeout=5.0,
                        consolidation=zenoh.ConsolidationMode.NONE,
                        **extra,
                    )
                )
                took = (time.perf_counter() - start) * 1e3
                body = json.loads(replies[0].ok.payload.to_bytes())
                if i >= 200:
                    round_trips.append(took)
                    inside.append(body["timings_ms"]["total"])
    finally:
        process.terminate()
        process.wait(10)
    rtt, total = float(np.median(round_trips)), float(np.median(inside))
    print(
        f"{args.tree} (attachment {args.attachment}): round trip p50 {rtt:.3f} ms, inside the service "
        f"{total:.3f} ms, outside {rtt - total:.3f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
