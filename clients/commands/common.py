"""Options and output shared by the client subcommands."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from pydantic import BaseModel

from pickgraph.proto.transport import DEFAULT_ENDPOINT, DEFAULT_FLEET, DEFAULT_NAMESPACE


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("connection")
    group.add_argument(
        "--namespace", default=DEFAULT_NAMESPACE, help="first key chunk(s) (default %(default)s)"
    )
    group.add_argument("--fleet", default=DEFAULT_FLEET, help="fleet to ask (default %(default)s)")
    group.add_argument("--instance", help="ask this instance only (default: any live one, with failover)")
    group.add_argument("--mode", choices=("peer", "client"), help="zenoh mode (default peer)")
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help=f"zenoh endpoint (default {DEFAULT_ENDPOINT})"
    )
    group.add_argument("--zenoh-config", type=Path, metavar="FILE", help="zenoh JSON5 config, passed through")
    group.add_argument("--timeout", type=float, default=2.0, help="seconds per attempt (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the reply as JSON (for scripts)")


def client_of(args: argparse.Namespace):  # -> PickgraphClient (kept lazy: zenoh loads in run())
    from pickgraph.clients.client import PickgraphClient

    return PickgraphClient(
        fleet=args.fleet,
        namespace=args.namespace,
        instance=args.instance,
        mode=args.mode,
        connect=args.connect,
        zenoh_config=args.zenoh_config,
        timeout=args.timeout,
    )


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
