"""The frames fuzzer: seeded random and adversarial RGB-D frames (``tests/frame_cases.py``: depth in
the wrong unit, noise, no depth, bad intrinsics and quaternions, blobs of the wrong length, headers
of any shape, frames that pass every check but stress the plugin) sent to ``pickgraph serve
--perception hsv`` on loopback, on ``perceive`` and ``decide``, one at a time. Each must be answered
within ``ANSWER_S`` with a reply or a documented code (the expected one where the case has one, and
never ``internal``), good frames between them still read; the server's RSS must stay within
``RSS_GROWTH_MIB`` of what it was after warming up (issue 21: one frame took 24 GB).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pickgraph.proto import messages as m
from pickgraph.proto.codes import ERROR_CODES
from pickgraph.proto.transport import FRAMES_ENCODING
from tests.frame_cases import FAMILIES, bad_case, field_matches, good_cases, good_tasks, user_case
from tests.helpers import endpoint, free_port, unique_fleet

SEED = 21
RANDOM_CASES = 80
"""Bad or adversarial requests of random families, after one of each family."""
ANSWER_S = 2.0
RSS_GROWTH_MIB = 256.0
"""The most the server's peak RSS may exceed its RSS after warming up (a 640x480 frame is 1.5-2 MiB;
``hsv`` allocates at most MEMORY_BYTES_PER_PIXEL a pixel)."""


def rss_mib(pid: int, field: str = "VmRSS") -> float:
    """The process's resident set (VmRSS) or its peak (VmHWM), from /proc."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no {field} for {pid}")


def ask(session: zenoh.Session, key: str, payload: bytes, timeout: float = 10.0) -> tuple[str, dict]:
    """("ok", reply) or ("error", ErrorReply), waiting out the moment before the key is known."""
    give_up = time.monotonic() + timeout
    while True:
        replies = list(
            session.get(key, payload=payload, encoding=zenoh.Encoding(FRAMES_ENCODING), timeout=timeout)
        )
        if replies:
            reply = replies[0]
            if reply.ok is not None:
                return "ok", json.loads(reply.ok.payload.to_bytes())
            return "error", json.loads(reply.err.payload.to_bytes())
        if time.monotonic() > give_up:
            raise AssertionError(f"no reply on {key}")
        time.sleep(0.05)


@pytest.fixture
def hsv_server(serve_process):
    """``pickgraph serve --perception hsv`` on a free loopback port, and a zenoh session to it."""
    where, fleet = endpoint(free_port()), unique_fleet()
    server = serve_process("--listen", where, "--fleet", fleet, "--perception", "hsv")
    tasks = good_tasks(SEED, 3)  # drawn while the server starts
    server.wait_ready(60.0)
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([where]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        yield server, session, fleet, tasks


def test_every_fuzzed_frame_is_answered_in_time_and_the_server_stays_small(hsv_server):
    server, session, fleet, tasks = hsv_server
    pid = server.process.pid
    goods = good_cases(tasks)
    for case in goods:  # warm-up: the first frames load what the plugin and the planner need
        kind, body = ask(session, f"pickgraph/{fleet}/{case.endpoint}", case.payload)
        assert kind == "ok", (case.name, body)
    start_mib = rss_mib(pid)

    rng = np.random.default_rng(SEED)
    cases = [bad_case(rng, tasks, family) for family in FAMILIES]
    cases += [bad_case(rng, tasks) for _ in range(RANDOM_CASES)]
    cases = [
        c for pair in zip(cases, goods * len(cases), strict=False) for c in pair
    ]  # a good one after each
    problems, codes, slowest = [], dict[str, int](), (0.0, "")
    for case in cases:
        sent = time.monotonic()
        kind, body = ask(session, f"pickgraph/{fleet}/{case.endpoint}", case.payload)
        took = time.monotonic() - sent
        slowest = max(slowest, (took, case.name))
        code = body.get("code") if kind == "error" else "ok"
        codes[str(code)] = codes.get(str(code), 0) + 1
        if took > ANSWER_S:
            problems.append(f"{case.name} ({case.where}): answered in {took:.2f} s")
        if case.good:
            if kind != "ok":
                problems.append(f"{case.name}: a good frame was refused {body}")
            else:
                (m.PerceiveReply if case.endpoint == "perceive" else m.DecideReply).model_validate(body)
            continue
        if kind == "ok":
            (m.PerceiveReply if case.endpoint == "perceive" else m.DecideReply).model_validate(body)
            if case.code is not None:
                problems.append(f"{case.name} ({case.where}): answered, not refused {case.code}")
            continue
        if code not in ERROR_CODES or code == "internal":
            problems.append(f"{case.name} ({case.where}): {code} {body.get('message')}")
        elif case.code is not None and (code != case.code or not field_matches(case, body.get("field"))):
            problems.append(
                f"{case.name} ({case.where}): {code} {body.get('field')}, not {case.code} {case.field}"
            )
    peak_mib, end_mib = rss_mib(pid, "VmHWM"), rss_mib(pid)
    assert not problems, "\n".join(problems)
    assert peak_mib - start_mib < RSS_GROWTH_MIB, (start_mib, peak_mib, end_mib)
    assert end_mib - start_mib < RSS_GROWTH_MIB, (start_mib, peak_mib, end_mib)
    print(
        f"{len(cases)} requests, codes {codes}; slowest {slowest[0]:.2f} s ({slowest[1]}); "
        f"RSS {start_mib:.0f} -> peak {peak_mib:.0f}, end {end_mib:.0f} MiB"
    )


def test_issue_21s_frame_is_refused_bad_depth_at_once(hsv_server):
    """Float32 millimetres declared as metres (640x480): ``bad_depth`` naming the field, within
    ANSWER_S, and the server no bigger."""
    server, session, fleet, tasks = hsv_server
    key = f"pickgraph/{fleet}/perceive"
    for case in good_cases(tasks[:1]):
        assert ask(session, f"pickgraph/{fleet}/{case.endpoint}", case.payload)[0] == "ok"
    start_mib = rss_mib(server.process.pid)
    sent = time.monotonic()
    kind, body = ask(session, key, user_case(tasks[0]))
    took = time.monotonic() - sent
    assert kind == "error" and body["code"] == "bad_depth" and body["field"] == "frame.depth", body
    assert "millimetres declared as metres" in body["message"]
    assert took < ANSWER_S
    assert rss_mib(server.process.pid, "VmHWM") - start_mib < 64
