"""Show an instance's model, plugins, request counts, errors and latency, or the whole fleet's.

Without --all, one instance in full (--instance NAME, else any live one). With --all (or a bare
--fleet), every live instance of the fleet, found by a liveliness query, with its model, load and
health: each is asked for its info at once, and one that holds a liveliness token but does not
answer within --timeout is shown as ``no reply`` (hung, or its queryable denied to this client).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from pydantic import BaseModel

from pickgraph.clients.commands.common import add_connection_arguments, client_of, run_request
from pickgraph.proto.messages import InfoReply

DISCOVERY_SETTLE_S = 0.3
"""A session that has just joined may learn the fleet's tokens over a moment: the listing is the
union of a liveliness query and the tokens seen by then."""


HELP = "show an instance's model, plugins, load and health, or the whole fleet's"
DESCRIPTION = """\
Show one planner instance in full: its model, plugins, request counts, errors and
latency (--instance NAME, else any live one). With --all, every live instance of the fleet
with its model, load and health; one that does not answer within --timeout shows as
"no reply".

Main options: --all, --instance, --fleet, --json, --connect, --timeout.

examples:
  pickgraph info
  pickgraph info --all --json
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--all", action="store_true", help="every live instance of the fleet: model, load and health"
    )
    add_connection_arguments(parser, bare_fleet_lists=True)


class FleetMember(BaseModel):
    """One live instance as ``info --all`` saw it: ``health`` is ``ok``, an error code, or ``no reply``."""

    instance: str
    health: str
    error: str | None = None
    info: InfoReply | None = None


class FleetReport(BaseModel):
    fleet: str
    instances: list[FleetMember]


def _describe(reply: Any) -> str:
    installed = ", ".join(reply.perception_available) or "none"
    lines = [
        f"instance {reply.instance} (fleet {reply.fleet}, v{reply.version}, up {reply.uptime_s:.0f} s)",
        f"model    {reply.model_id} ({reply.n_types} types, guard {'on' if reply.guard_default else 'off'})",
        f"perception {reply.perception or 'none'} (installed: {installed})",
        "requests " + (", ".join(f"{k} {v}" for k, v in sorted(reply.requests.items())) or "none"),
        "errors   " + (", ".join(f"{k} {v}" for k, v in sorted(reply.errors.items())) or "none"),
    ]
    for endpoint, s in sorted(reply.latency_ms.items()):
        lines.append(
            f"latency  {endpoint}: p50 {s.p50:.2f} p90 {s.p90:.2f} p99 {s.p99:.2f} ms over {s.count}"
        )
    return "\n".join(lines)


def _load(info: InfoReply) -> str:
    """Requests per second over the uptime, and the decide latency of the recent requests."""
    served = sum(info.requests.values())
    rate = served / info.uptime_s if info.uptime_s > 0 else 0.0
    text = f"{served} req ({rate:.1f}/s)"
    if (decide := info.latency_ms.get("decide")) is not None:
        text += f", decide p50 {decide.p50:.2f} ms p99 {decide.p99:.2f} ms"
    return text


def _describe_fleet(report: Any) -> str:
    rows = [("INSTANCE", "HEALTH", "MODEL", "TYPES", "LOAD")]
    for member in report.instances:
        info = member.info
        if info is None:
            rows.append((member.instance, member.health, "-", "-", member.error or "-"))
        else:
            rows.append((member.instance, member.health, info.model_id, str(info.n_types), _load(info)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = [f"fleet {report.fleet}: {len(report.instances)} live instances"]
    lines += ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) for row in rows]
    return "\n".join(line.rstrip() for line in lines)


def run(args: argparse.Namespace) -> int:
    if args.all:
        return run_request(args, lambda: _fleet(args), _describe_fleet)
    return run_request(args, lambda: _info(args), _describe)


def _info(args: argparse.Namespace) -> InfoReply:
    with client_of(args) as client:
        return client.info()


def _fleet(args: argparse.Namespace) -> FleetReport:
    from pickgraph.clients.client import PickgraphError

    # No retries: a hung instance is reported after one --timeout, not after three.
    with client_of(args, retries=0) as client:
        names = set(client.discover(timeout=args.timeout))
        time.sleep(DISCOVERY_SETTLE_S)
        names |= set(client.instances())

        def ask(name: str) -> FleetMember:
            try:
                return FleetMember(instance=name, health="ok", info=client.info(name))
            except PickgraphError as exc:
                health = "no reply" if exc.code in ("timeout", "unavailable") else exc.code
                return FleetMember(instance=name, health=health, error=exc.message)

        if not names:
            raise client.nobody(f"no live instance in fleet {args.fleet!r}")
        # One thread per instance: a hung one costs its timeout once, not once per instance after it.
        with ThreadPoolExecutor(max_workers=min(16, len(names))) as pool:
            members = list(pool.map(ask, sorted(names)))
    return FleetReport(fleet=args.fleet, instances=members)
