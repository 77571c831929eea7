"""Roll a new model out to a fleet, one instance at a time.

Each live instance (or each one named with --to, in that order) is sent the model, checks it
against its card, loads it and swaps it in between two batches, so it never stops answering; its
``info`` must then report the new model before the next instance is touched. The first failure
stops the roll-out: the instances not reached keep their model. Instances take models only when
started with ``pickgraph serve --accept-models``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pickgraph.clients.commands.common import add_connection_arguments, client_of


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, required=True, help="the model (stem, .safetensors or .json)")
    parser.add_argument(
        "--to", action="append", metavar="INSTANCE", help="instances to update, in order (default: all live)"
    )
    parser.add_argument("--wait", type=float, default=5.0, help="seconds to wait for live instances")
    add_connection_arguments(parser)


STABLE_S = 0.5
"""A new session learns the fleet's liveliness tokens over a moment: the set of live instances
counts once it has not changed for this long."""


def _live_fleet(client, wait: float) -> list[str]:  # client: PickgraphClient
    give_up = time.monotonic() + wait
    live: list[str] = []
    since = time.monotonic()
    while time.monotonic() < give_up:
        now = client.discover()
        if now != live:
            live, since = now, time.monotonic()
        elif live and time.monotonic() - since >= STABLE_S:
            break
        time.sleep(0.1)
    return live


def run(args: argparse.Namespace) -> int:
    from pickgraph.clients.client import PickgraphError

    with client_of(args) as client:
        targets = args.to or _live_fleet(client, args.wait)
        if not targets:
            print(f"pickgraph rollout: no live instance in fleet {args.fleet!r}", file=sys.stderr)
            return 1
        for done, name in enumerate(targets):
            try:
                reply = client.push_model(args.model, name)
                info = client.info(name)
            except PickgraphError as exc:
                print(f"{name}: error {exc.code}: {exc.message}", file=sys.stderr)
                print(f"roll-out stopped: {done} of {len(targets)} instances updated", file=sys.stderr)
                return 1
            if info.model_id != reply.model_id:
                print(f"{name}: reports {info.model_id} after loading {reply.model_id}", file=sys.stderr)
                return 1
            if args.json:
                print(reply.model_dump_json())
            else:
                print(f"{name}: {reply.previous_model_id} -> {reply.model_id} ({reply.load_ms:.0f} ms)")
    if not args.json:
        print(f"roll-out done: {len(targets)} instances on the new model")
    return 0
