"""A soak of ``pickgraph serve``: 16 clients deciding while bad requests are interleaved; printed,
never asserted. Targets (issue 11): zero failed good requests, RSS flat.

    nice -n 10 .venv/bin/python benchmarks/soak_service.py --minutes 10

Each good client asks ``decide`` on the 18-object example in a loop (timeout 5 s); one more thread
sends, in turn, malformed JSON, an unbalanced scene, a NaN pose, a 2 MiB JSON payload, a malformed
deadline attachment, a wildcard model push and an oversized frames payload, each with raw zenoh,
and checks that each is refused with its code. Every ``--report-s`` the service's RSS and the
counts so far are printed.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.proto import messages as m

REPO = Path(__file__).resolve().parents[1]
SCENE = m.SceneGraph.model_validate_json((REPO / "pickgraph" / "examples" / "stacks_18.json").read_bytes())
GOOD = m.DecideRequest(scene=SCENE).model_dump_json().encode()


def _bad_requests(fleet: str) -> list[tuple[str, str, bytes, str, bytes | None]]:
    """(expected code, key, payload, encoding, attachment)."""
    graph = json.loads(GOOD)
    unbalanced = json.loads(GOOD)
    unbalanced["scene"]["entities"] = [e for e in unbalanced["scene"]["entities"] if e["kind"] == "object"][
        :3
    ]
    unbalanced["scene"]["entities"].append({**graph["scene"]["entities"][-1], "type": 4})
    with_nan = json.loads(GOOD)
    with_nan["scene"]["entities"][0]["position"][0] = float("nan")
    nan = json.dumps(with_nan).encode()  # json writes NaN, which the service must refuse
    decide, model = f"pickgraph/{fleet}/decide", f"pickgraph/{fleet}/*/model"
    return [
        ("malformed_json", decide, b'{"scene": [', "application/json", None),
        ("non_finite", decide, nan, "application/json", None),
        ("payload_too_large", decide, b" " * (2 << 20), "application/json", None),
        ("invalid_request", decide, GOOD, "application/json", b'{"timeout_ms": -1}'),
        ("wildcard_key", model, b"PGF1", "application/x-pickgraph-frames", None),
        ("payload_too_large", decide, bytes(m.MAX_FRAMES_BYTES + 1), "application/x-pickgraph-frames", None),
        ("", decide, json.dumps(unbalanced).encode(), "application/json", None),  # whichever scene code
    ]


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=10.0, help="duration (default %(default)s)")
    parser.add_argument("--clients", type=int, default=16, help="good clients (default %(default)s)")
    parser.add_argument("--report-s", type=float, default=60.0, help="seconds between reports")
    args = parser.parse_args()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        where = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    command = [
        sys.executable,
        "-m",
        "pickgraph",
        "serve",
        "--listen",
        where,
        "--fleet",
        "soak",
        "--accept-models",
    ]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("pickgraph serve: ready"):
            break
    threading.Thread(target=process.stdout.read, daemon=True).start()
    stop = threading.Event()
    good, failed, bad, wrong = Counter[int](), Counter[str](), Counter[str](), Counter[str]()

    def good_client(k: int) -> None:
        with PickgraphClient(fleet="soak", connect=[where], timeout=5.0, retries=0, wait=5.0) as client:
            while not stop.is_set():
                try:
                    client.decide(SCENE, scores=False)
                    good[k] += 1
                except PickgraphError as exc:
                    failed[exc.code] += 1

    def bad_client() -> None:
        config = zenoh.Config()
        config.insert_json5("connect/endpoints", json.dumps([where]))
        config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        config.insert_json5("scouting/multicast/enabled", "false")
        requests = _bad_requests("soak")
        with zenoh.open(config) as session:
            time.sleep(0.5)
            turn = 0
            while not stop.is_set():
                code, key, payload, encoding, attachment = requests[turn % len(requests)]
                turn += 1
                replies = list(
                    session.get(
                        key,
                        payload=payload,
                        encoding=zenoh.Encoding(encoding),
                        attachment=attachment,
                        timeout=5.0,
                    )
                )
                got = (
                    m.ErrorReply.model_validate_json(replies[0].err.payload.to_bytes()).code
                    if replies and replies[0].err
                    else "?"
                )
                bad[got] += 1
                if code and got != code:
                    wrong[f"{code}->{got}"] += 1
                time.sleep(0.05)

    threads = [threading.Thread(target=good_client, args=(k,)) for k in range(args.clients)]
    threads.append(threading.Thread(target=bad_client))
    for thread in threads:
        thread.start()
    start = time.monotonic()
    print(f"{'min':>5} {'RSS MiB':>8} {'good ok':>9} {'good failed':>12} {'bad refused':>12}", flush=True)
    try:
        while (elapsed := time.monotonic() - start) < args.minutes * 60:
            time.sleep(min(args.report_s, args.minutes * 60 - elapsed))
            print(
                f"{(time.monotonic() - start) / 60:5.1f} {rss_mib(process.pid):8.1f} {sum(good.values()):9d} "
                f"{sum(failed.values()):12d} {sum(bad.values()):12d}",
                flush=True,
            )
    finally:
        stop.set()
        for thread in threads:
            thread.join(15)
        process.terminate()
        process.wait(10)
    print(f"good failures by code: {dict(failed) or 'none'}; bad replies by code: {dict(bad)}")
    print(f"bad requests refused with another code than expected: {dict(wrong) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
