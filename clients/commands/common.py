"""Options and output shared by the client subcommands."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from pickgraph.cmdline.flags import connect_endpoint, seconds
from pickgraph.proto.transport import DEFAULT_ENDPOINT, DEFAULT_FLEET, DEFAULT_NAMESPACE, Keys, check_chunk


def _namespace(text: str) -> str:
    """argparse type of --namespace: key chunks separated by '/'."""
    try:
        Keys(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def instance_name(text: str) -> str:
    """argparse type of a fleet or instance name: one key chunk."""
    try:
        return check_chunk(text, "the name")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
        "--namespace",
        type=_namespace,
        default=DEFAULT_NAMESPACE,
        help="first key chunk(s) (default %(default)s)",
    )
    if bare_fleet_lists:
        group.add_argument(
            "--fleet",
            nargs="?",
            type=instance_name,
            action=_FleetOrAll,
            default=DEFAULT_FLEET,
            help="fleet to ask (default %(default)s); bare: list all of it, as --all",
        )
    else:
        group.add_argument(
            "--fleet", type=instance_name, default=DEFAULT_FLEET, help="fleet to ask (default %(default)s)"
        )
    group.add_argument(
        "--instance", type=instance_name, help="ask this instance only (default: any live one, with failover)"
    )
    group.add_argument(
        "--balance",
        choices=("round_robin", "least_loaded", "shared"),  # clients.client.BALANCES (zenoh loads late)
        default="round_robin",
        help="which live instance takes each request: the next in turn (default), one drawn at random "
        "with less weight the busier its load reports say it is, or the fleet's shared key (one "
        "instance while it lives); the others take over when it fails",
    )
    group.add_argument(
        "--no-hedge",
        dest="hedge",
        action="store_false",
        help="never send a decision or perception to a second instance while the first is silent "
        "(by default one that has no answer within the hedge delay, a few times the usual answer "
        "time, is also sent to another live instance, and the first answer wins)",
    )
    group.add_argument(
        "--mode", choices=("peer", "client"), help="zenoh mode (default peer; client: through routers)"
    )
    group.add_argument(
        "--connect",
        action="append",
        type=connect_endpoint,
        metavar="ENDPOINT",
        help=f"zenoh endpoint, PROTOCOL/HOST:PORT (default {DEFAULT_ENDPOINT}); repeat it for each "
        "router or instance that can be the way in, so that losing one of them does not cut this "
        "client off",
    )
    group.add_argument("--zenoh-config", type=Path, metavar="FILE", help="zenoh JSON5 config, passed through")
    group.add_argument(
        "--timeout",
        type=seconds,
        default=2.0,
        metavar="S",
        help="seconds an instance has to answer one attempt (default %(default)s); a slower answer "
        "is the error 'timeout', no answer at all 'unavailable'",
    )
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
        "balance": args.balance,
        "hedge": args.hedge,
    }
    if args.zenoh_config is not None and not args.zenoh_config.is_file():
        problem = "is a directory" if args.zenoh_config.is_dir() else "no such file"
        raise InputError(f"--zenoh-config {args.zenoh_config}: {problem}")
    try:
        return PickgraphClient(**(options | overrides))
    except zenoh.ZError as exc:
        where = f"--zenoh-config {args.zenoh_config}" if args.zenoh_config else "the connection options"
        raise InputError(f"{where}: zenoh refuses it: {zenoh_reason(exc)}") from None


def run_request(
    args: argparse.Namespace,
    call: Callable[[], BaseModel],
    describe: Callable[[BaseModel], str],
    refused: Callable[[BaseModel], str | None] | None = None,
) -> int:
    """Run one request; print the reply (readable, or JSON with --json); errors go to stderr.
    ``refused`` picks out a reply that answers an input the user must fix: its line goes to stderr
    (with --json the reply still goes to stdout) and the exit code is 2."""
    from pickgraph.clients.client import PickgraphError
    from pickgraph.clients.inputs import InputError

    try:
        reply = call()
    except InputError as exc:
        print(f"{_prog(args)}: {exc}", file=sys.stderr)
        return 2
    except PickgraphError as exc:
        if args.json:
            error = {"code": exc.code, "message": exc.message, "field": exc.field, "entity": exc.entity}
            print(json.dumps({"error": error}))
        else:
            where = "".join(f" [{k} {v}]" for k, v in (("field", exc.field), ("entity", exc.entity)) if v)
            hint = " (raise --timeout if the service is only slow)" if exc.code == "timeout" else ""
            print(f"error {exc.code}: {exc.message}{where}{hint}", file=sys.stderr)
        return 1
    mistake = refused(reply) if refused is not None else None
    if mistake is not None:
        if args.json:
            print(reply.model_dump_json(indent=2))
        print(f"{_prog(args)}: {mistake}", file=sys.stderr)
        return 2
    print(reply.model_dump_json(indent=2) if args.json else describe(reply))
    return 0


def _prog(args: argparse.Namespace) -> str:
    command = getattr(args, "command", None)
    return f"pickgraph {command}" if command else "pickgraph"


def pose_text(position: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in position) + ")"
