"""Run a zenoh router: the fleet's meeting point, so that no planner instance has to be the entry.

Instances (`pickgraph serve --mode client --connect R1 --connect R2`) and clients (`pickgraph
decide --mode client --connect R1 --connect R2 ...`) attach to routers; two routers that connect to
each other (`--connect` the other one) are a redundant pair: any one of them, or any one instance,
can die and new clients still reach every live instance. Multicast scouting is off unless a
--zenoh-config file says otherwise. SIGTERM or SIGINT stops it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from pydantic import ValidationError

from pickgraph.cmdline.flags import add_flag, connect_endpoint, flag_error, listen_endpoint, values
from pickgraph.proto.transport import DEFAULT_ENDPOINT, DEFAULT_PORT, zenoh_reason
from pickgraph.service.settings import ServiceSettings

_FLAGS = {
    "--listen": "listen",
    "--connect": "connect",
    "--zenoh-config": "zenoh_config",
    "--lease-ms": "lease_ms",
}
"""Flag -> ServiceSettings field: a router's zenoh session takes the same settings, validated alike."""
_ROUTER_HELP = {
    "listen": f"endpoint to listen on (default {DEFAULT_ENDPOINT}; tcp/0.0.0.0:7447 for every interface)",
    "connect": "another router to link with (its pair)",
    "zenoh_config": "zenoh JSON5 config (TLS, authentication, access control: see serve --init-security)",
    "lease_ms": "zenoh lease: how soon the others drop this router when it hangs (zenoh default 10000)",
}
"""What each setting means for a router, where an instance's help would mislead."""
_METAVARS = {"listen": "ENDPOINT", "connect": "ENDPOINT", "zenoh_config": "FILE", "lease_ms": "MS"}
ENDPOINT_TYPES = {"listen": listen_endpoint, "connect": connect_endpoint}
"""Endpoints are checked as they are parsed (PROTOCOL/HOST:PORT), before zenoh sees them."""


HELP = "run a zenoh router, the fleet's meeting point for instances and clients"
DESCRIPTION = """\
Run a zenoh router: planner instances (serve --mode client) and clients (--mode client)
connect to it, so that no instance has to be the entry point. Two routers that connect to
each other are a redundant pair: either one, or any instance, can stop and new clients
still reach every live instance. Multicast scouting is off unless a --zenoh-config file
says otherwise. SIGTERM or SIGINT stops it.

Main options: --listen (default tcp/127.0.0.1:7447), --connect (the other router of a
pair), --zenoh-config FILE, --lease-ms.

examples:
  pickgraph router --listen tcp/0.0.0.0:7447
  pickgraph router --listen tcp/0.0.0.0:7448 --connect tcp/10.0.0.1:7447
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, field in _FLAGS.items():
        extra = {"type": ENDPOINT_TYPES[field]} if field in ENDPOINT_TYPES else {}
        add_flag(
            parser, flag, ServiceSettings, field, help=_ROUTER_HELP[field], metavar=_METAVARS[field], **extra
        )


def router_config(
    listen: list[str] | None, connect: list[str] | None, config_file: Path | None, lease_ms: int | None
):  # -> zenoh.Config (zenoh is imported late: --help stays fast)
    import zenoh

    from pickgraph.proto.transport import lease_entries, session_entries

    config = zenoh.Config.from_file(str(config_file)) if config_file is not None else zenoh.Config()
    if listen is None and config_file is None:
        listen = [DEFAULT_ENDPOINT]
    entries = session_entries("router", listen, connect, defaults=config_file is None)
    if lease_ms is not None:
        entries |= lease_entries(lease_ms)
    for key, value in entries.items():
        config.insert_json5(key, value)
    return config


def entry_hint(mode: str | None, listen: list[str] | None, connect: list[str] | None) -> str | None:
    """What to do when an instance started from flags (no config file) cannot open its session."""
    if mode == "client":
        if not connect:
            return "--mode client joins through routers: name them with --connect ENDPOINT (pickgraph router)"
        return f"no router answers at {', '.join(connect)}: start one there with `pickgraph router --listen`"
    if mode in (None, "peer") and listen is None:
        second = f"tcp/127.0.0.1:{DEFAULT_PORT + 1}"
        return (
            f"another instance holds {DEFAULT_ENDPOINT}? give this one its own port, linked to the first: "
            f"--listen {second} --connect {DEFAULT_ENDPOINT} (clients then --connect both), "
            "or run routers (README: Deploying a fleet)"
        )
    return None


def _endpoints(text: str) -> list[str]:
    """Listen endpoints as a config holds them (JSON): one list, or one list per mode."""
    value = json.loads(text)
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(v) for v in value] if isinstance(value, list) else []


def run(args: argparse.Namespace) -> int:
    import zenoh

    try:
        settings = ServiceSettings(**values(args, ServiceSettings))
    except ValidationError as exc:
        print(
            f"pickgraph router: {flag_error(exc, {f: flag for flag, f in _FLAGS.items()})}", file=sys.stderr
        )
        return 2
    listen = list(settings.listen) if settings.listen is not None else None
    connect = list(settings.connect) if settings.connect is not None else None
    if settings.zenoh_config is not None and not settings.zenoh_config.is_file():
        problem = "is a directory" if settings.zenoh_config.is_dir() else "no such file"
        print(f"pickgraph router: --zenoh-config {settings.zenoh_config}: {problem}", file=sys.stderr)
        return 2
    try:
        config = router_config(listen, connect, settings.zenoh_config, settings.lease_ms)
    except (zenoh.ZError, OSError, ValueError) as exc:
        where = f" (--zenoh-config {settings.zenoh_config})" if settings.zenoh_config else ""
        print(f"pickgraph router: bad configuration{where}: {zenoh_reason(exc)}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        print(f"pickgraph router: cannot open the router: {zenoh_reason(exc)}", file=sys.stderr)
        return 1
    try:
        listening = ", ".join(_endpoints(config.get_json("listen/endpoints"))) or "nothing"
        print(f"pickgraph router: ready; id {session.info.zid()}, listening on {listening}", flush=True)
        while not stop.wait(0.1):  # a timed wait, so that signal handlers run promptly
            pass
    finally:
        session.close()
    print("pickgraph router: stopped", flush=True)
    return 0
