"""Options and output shared by the client subcommands."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from pickgraph.proto.transport import DEFAULT_ENDPOINT, DEFAULT_FLEET, DEFAULT_NAMESPACE


class _FleetOrAll(argparse.Action):
    """``--fleet NAME`` names the fleet; a bare ``--fleet`` asks for all of the default fleet (``--all``)."""

    def __call__(self, parser, namespace, value, option_string=None):  # type: ignore[no-untyped-def]
        if value is None:
            namespace.all = True
            value = DEFAULT_FLEET
        setattr(namespace, self.dest, value)


def add_connection_arguments(parser: argparse.ArgumentParser, *, bare_fleet_lists: bool = False) -> None:
    group = parser.add_argument_group("connection")
    group.add_argument(
        "--namespace", default=DEFAULT_NAMESPACE, help="first key chunk(s) (default %(default)s)"
    )
    if bare_fleet_lists:
        group.add_argument(
            "--fleet",
            nargs="?",
            action=_FleetOrAll,
            default=DEFAULT_FLEET,
            help="fleet to ask (default %(default)s); bare: list all of it, as --all",
        )
    else:
        group.add_argument("--fleet", default=DEFAULT_FLEET, help="fleet to ask (default %(default)s)")
    group.add_argument("--instance", help="ask this instance only (default: any live one, with failover)")
    group.add_argument(
        "--mode", choices=("peer", "client"), help="zenoh mode (default peer; client: through routers)"
    )
    group.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint (default {DEFAULT_ENDPOINT}); repeat it for each router or instance "
        "that can be the way in, so that losing one of them does not cut this client off",
    )
    group.add_argument("--zenoh-config", type=Path, metavar="FILE", help="zenoh JSON5 config, passed through")
    group.add_argument("--timeout", type=float, default=2.0, help="seconds per attempt (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the reply as JSON (for scripts)")


def client_of(args: argparse.Namespace, **overrides: Any):  # -> PickgraphClient (zenoh loads in run())
    """The client the connection options describe; a config zenoh refuses is an InputError."""
    import zenoh

    from pickgraph.clients.client import PickgraphClient, zenoh_reason
    from pickgraph.clients.inputs import InputError

    options = {
        "fleet": args.fleet,
        "namespace": args.namespace,
        "instance": args.instance,
        "mode": args.mode,
        "connect": args.connect,
        "zenoh_config": args.zenoh_config,
        "timeout": args.timeout,
    }
    try:
        return PickgraphClient(**(options | overrides))
    except zenoh.ZError as exc:
        where = args.zenoh_config or "the connection options"
        raise InputError(f"{where}: zenoh refuses it: {zenoh_reason(exc)}") from None


def run_request(
    args: argparse.Namespace, call: Callable[[], BaseModel], describe: Callable[[BaseModel], str]
) -> int:
    """Run one request; print the reply (readable, or JSON with --json); errors go to stderr."""
    from pickgraph.clients.client import PickgraphError
    from pickgraph.clients.inputs import InputError

    try:
        reply = call()
    except InputError as exc:
        print(f"pickgraph: {exc}", file=sys.stderr)
        return 2
    except PickgraphError as exc:
        if args.json:
            error = {"code": exc.code, "message": exc.message, "field": exc.field, "entity": exc.entity}
            print(json.dumps({"error": error}))
        else:
            where = "".join(f" [{k} {v}]" for k, v in (("field", exc.field), ("entity", exc.entity)) if v)
            print(f"error {exc.code}: {exc.message}{where}", file=sys.stderr)
        return 1
    print(reply.model_dump_json(indent=2) if args.json else describe(reply))
    return 0


def pose_text(position: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in position) + ")"
