"""A soak of ``pickgraph serve --perception hsv`` with RGB-D frames: N clients for M minutes, each
mixing good frames and bad ones (issue 21); printed, never asserted. Targets: zero failed good
requests, every bad one answered with its code, RSS flat after warm-up.

    nice -n 10 .venv/bin/python benchmarks/soak_frames.py --minutes 10
    .venv/bin/python benchmarks/soak_frames.py --user-case      # issue 21's frame, once, measured

The frames come from ``tests/frame_cases.py``, which the frames fuzzer (``tests/service/test_frames_fuzz.py``)
uses too: good ones are ray-cast table scenes ``hsv`` reads whole (a perceive of the current
cubes, the same as a FrameSet of one view, a decide on the goal and current frames); bad ones a
pool of ``--pool`` cases, one of each family and the rest at random (depth in the wrong unit, noise,
no depth, bad intrinsics and quaternions, blobs of the wrong length, headers of any shape, and
frames that pass every check but stress the plugin). Each client sends, one request at a time
(timeout ``--timeout-s``), a bad case with probability ``--bad-fraction``, else a good one, over
its own zenoh session. Every ``--report-s`` the server's RSS and the counts so far are printed;
at the end: failed good requests by code, answers per code, bad cases answered with another code
than expected, latency p50/p99 of good and bad requests, and the server's RSS after warm-up
(start, end, peak, and their ratios).

``--user-case``: the server is warmed up with the good frames, then sent issue 21's frame (640x480
float32 millimetres declared as metres, a perceive) ``--repeat`` times; printed: the answer, the
time to it and the server's RSS growth (sampled every 5 ms, and its VmHWM). ``--server-as-gib``
limits the server's address space, for running it against a build that allocates without bound.
"""

from __future__ import annotations

import argparse
import json
import resource
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests.frame_cases

from pickgraph.proto.transport import FRAMES_ENCODING  # noqa: E402
from tests.frame_cases import FAMILIES, FrameCase, bad_case, good_cases, good_tasks, user_case  # noqa: E402

FLEET = "soakframes"


def status_mib(pid: int, field: str = "VmRSS") -> float:
    """VmRSS (or VmHWM, the peak) of a process, MiB; NaN once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def start_server(args: argparse.Namespace) -> tuple[subprocess.Popen[str], str]:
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
        FLEET,
        "--perception",
        "hsv",
    ]
    limit = int(args.server_as_gib * (1 << 30)) if args.server_as_gib else None

    def limited() -> None:
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO, preexec_fn=limited
    )
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("pickgraph serve: ready"):
            break
    else:
        raise SystemExit(f"pickgraph serve exited with {process.wait()}")
    threading.Thread(target=process.stdout.read, daemon=True).start()  # drain its log
    return process, where


def open_session(where: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([where]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def ask(session: zenoh.Session, endpoint: str, payload: bytes, timeout: float) -> tuple[str, float, str]:
    """(code or "ok", seconds, message); "no_reply" when none came within ``timeout``."""
    sent = time.monotonic()
    replies = list(
        session.get(
            f"pickgraph/{FLEET}/{endpoint}",
            payload=payload,
            encoding=zenoh.Encoding(FRAMES_ENCODING),
            timeout=timeout,
        )
    )
    took = time.monotonic() - sent
    if not replies:
        return "no_reply", took, ""
    if replies[0].ok is not None:
        return "ok", took, ""
    raw = replies[0].err.payload.to_bytes()
    try:
        body = json.loads(raw)
    except ValueError:  # zenoh's own error (a timeout), not the service's ErrorReply
        return "zenoh_error", took, raw.decode(errors="replace")
    return str(body.get("code")), took, str(body.get("message", ""))


def warm_up(session: zenoh.Session, goods: list[FrameCase], timeout: float) -> None:
    for case in goods:
        for _ in range(50):  # a fresh session may not know the queryables yet
            code, _, message = ask(session, case.endpoint, case.payload, timeout)
            if code != "no_reply":
                break
            time.sleep(0.1)
        if code != "ok":
            raise SystemExit(f"a good frame ({case.name}) was refused in the warm-up: {code} {message}")


def percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(values, q) * 1e3) if values else float("nan")


def user_case_run(args: argparse.Namespace) -> int:
    tasks = good_tasks(args.seed, 2)
    process, where = start_server(args)
    try:
        with open_session(where) as session:
            warm_up(session, good_cases(tasks), args.timeout_s)
            payload = user_case(tasks[0])
            print(f"issue 21's frame: a 640x480 float32 perceive of {len(payload) / 2**20:.2f} MiB")
            for k in range(args.repeat):
                before, hwm_before = status_mib(process.pid), status_mib(process.pid, "VmHWM")
                peak, done = [before], threading.Event()

                def sample(peak: list[float] = peak, done: threading.Event = done) -> None:
                    while not done.wait(0.005):
                        peak.append(status_mib(process.pid))

                sampler = threading.Thread(target=sample)
                sampler.start()
                code, took, message = ask(session, "perceive", payload, args.timeout_s)
                done.set()
                sampler.join()
                highest = max(r for r in peak if r == r) if any(r == r for r in peak) else float("nan")
                hwm = status_mib(process.pid, "VmHWM")
                print(
                    f"  try {k + 1}: {code} in {took:.3f} s; RSS {before:.0f} MiB before, peak sampled "
                    f"{highest:.0f} (+{highest - before:.0f}), VmHWM {hwm_before:.0f} -> {hwm:.0f} MiB; "
                    f"server {'alive' if process.poll() is None else f'exited {process.returncode}'}"
                )
                print(f"         {message[:300]}")
                if process.poll() is not None:
                    break
    finally:
        process.terminate()
        process.wait(10)
    return 0


def soak(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    tasks = good_tasks(args.seed, args.tasks)
    goods = good_cases(tasks)
    pool = [bad_case(rng, tasks, family) for family in FAMILIES]
    pool += [bad_case(rng, tasks) for _ in range(max(0, args.pool - len(pool)))]
    print(
        f"{args.clients} clients for {args.minutes} min, bad fraction {args.bad_fraction}; {len(goods)} good "
        f"requests, {len(pool)} bad ones ({len(FAMILIES)} families)",
        flush=True,
    )
    process, where = start_server(args)
    stop = threading.Event()
    lock = threading.Lock()
    good_codes, bad_codes, wrong, families_seen = (
        Counter[str](),
        Counter[str](),
        Counter[str](),
        Counter[str](),
    )
    good_s: list[float] = []
    bad_s: list[float] = []
    slowest: dict[str, float] = {}  # per family of bad case (and "good"), the longest wait
    rss: list[tuple[float, float]] = []
    t0 = time.monotonic()

    def client(k: int) -> None:
        local = np.random.default_rng(args.seed * 1000 + k)
        with open_session(where) as session:
            while not stop.is_set():
                bad = local.random() < args.bad_fraction
                case = pool[local.integers(len(pool))] if bad else goods[local.integers(len(goods))]
                code, took, _ = ask(session, case.endpoint, case.payload, args.timeout_s)
                with lock:
                    family = case.name if bad else "good"
                    slowest[family] = max(slowest.get(family, 0.0), took)
                    if bad:
                        bad_codes[code] += 1
                        bad_s.append(took)
                        families_seen[case.name] += 1
                        if case.code is not None and code != case.code:
                            wrong[f"{case.name}: {case.code}->{code}"] += 1
                        elif case.code is None and code in ("internal", "no_reply", "zenoh_error"):
                            wrong[f"{case.name}: ->{code}"] += 1
                    else:
                        good_codes[code] += 1
                        good_s.append(took)

    def sampler() -> None:
        while not stop.wait(1.0):
            rss.append((time.monotonic() - t0, status_mib(process.pid)))

    try:
        with open_session(where) as session:
            warm_up(session, goods, args.timeout_s)
        threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(args.clients)]
        threads.append(threading.Thread(target=sampler, daemon=True))
        t0 = time.monotonic()
        for thread in threads:
            thread.start()
        header = f"{'min':>5} {'RSS MiB':>8} {'good ok':>8} {'good failed':>12} {'bad':>7} {'bad wrong':>10}"
        print(header, flush=True)
        while (elapsed := time.monotonic() - t0) < args.minutes * 60:
            time.sleep(min(args.report_s, args.minutes * 60 - elapsed))
            with lock:
                ok, failed = good_codes["ok"], sum(good_codes.values()) - good_codes["ok"]
                bad, mismatched = sum(bad_codes.values()), sum(wrong.values())
            line = f"{(time.monotonic() - t0) / 60:5.1f} {status_mib(process.pid):8.1f} {ok:8d} {failed:12d}"
            print(f"{line} {bad:7d} {mismatched:10d}", flush=True)
    finally:
        stop.set()
        time.sleep(min(args.timeout_s, 10.0) + 0.5)  # let the last requests finish
        hwm = status_mib(process.pid, "VmHWM")
        alive = process.poll() is None
        process.terminate()
        process.wait(10)
    duration = time.monotonic() - t0
    failed = {c: n for c, n in good_codes.items() if c != "ok"}
    print(f"\nserver {'alive to the end' if alive else f'exited ({process.returncode})'}; {duration:.0f} s")
    print(f"good requests: {sum(good_codes.values())}, failed: {sum(failed.values())} {failed or ''}")
    print(f"bad requests: {sum(bad_codes.values())}, answers per code: {dict(bad_codes.most_common())}")
    print(f"bad requests answered otherwise than expected: {dict(wrong) or 'none'}")
    print(
        f"latency good p50 {percentile_ms(good_s, 50):.0f} ms p99 {percentile_ms(good_s, 99):.0f} ms; "
        f"bad p50 {percentile_ms(bad_s, 50):.0f} ms p99 {percentile_ms(bad_s, 99):.0f} ms; "
        f"{(len(good_s) + len(bad_s)) / duration:.1f} requests/s"
    )
    longest = sorted(slowest.items(), key=lambda kv: -kv[1])[:5]
    print("longest waits: " + ", ".join(f"{name} {took:.2f} s" for name, took in longest))
    after = [(t, r) for t, r in rss if t >= args.warmup_s and r == r]
    if after:
        start, end, peak = after[0][1], after[-1][1], max(r for _, r in after)
        print(
            f"server RSS after {args.warmup_s:.0f} s of warm-up: start {start:.0f} MiB, end {end:.0f} MiB "
            f"(x{end / start:.3f}), peak {peak:.0f} MiB (x{peak / start:.3f}); VmHWM {hwm:.0f} MiB"
        )
        every = max(1, len(after) // 10)
        print("RSS over time (s: MiB): " + ", ".join(f"{t:.0f}: {r:.0f}" for t, r in after[::every]))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=10.0, help="duration (default %(default)s)")
    parser.add_argument("--clients", type=int, default=16, help="clients (default %(default)s)")
    parser.add_argument(
        "--bad-fraction", type=float, default=0.5, help="share of bad requests (default %(default)s)"
    )
    parser.add_argument("--pool", type=int, default=48, help="bad cases drawn (default %(default)s)")
    parser.add_argument("--tasks", type=int, default=3, help="good tasks (default %(default)s)")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="per request (default %(default)s)")
    parser.add_argument(
        "--report-s", type=float, default=60.0, help="seconds between reports (default %(default)s)"
    )
    parser.add_argument(
        "--warmup-s", type=float, default=30.0, help="RSS counted after (default %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--user-case", action="store_true", help="issue 21's frame instead of the soak")
    parser.add_argument("--repeat", type=int, default=3, help="with --user-case: tries (default %(default)s)")
    parser.add_argument("--server-as-gib", type=float, default=None, help="the server's address-space limit")
    args = parser.parse_args()
    return user_case_run(args) if args.user_case else soak(args)


if __name__ == "__main__":
    raise SystemExit(main())
