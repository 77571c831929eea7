"""Serve the planner over zenoh: decide, perceive, info and model roll-out for one fleet instance.

The default needs nothing else: peer mode, listening on tcp/127.0.0.1:7447, multicast scouting off,
so clients on the same machine connect to it directly. Across machines use --listen/--connect or
--mode client with a router; --zenoh-config FILE passes a zenoh JSON5 config through (TLS,
authentication, access control); --lease-ms bounds how long peers keep routing to a hung instance.
SIGTERM or SIGINT stops it within 2 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from pickgraph.proto.transport import DEFAULT_ENDPOINT, DEFAULT_FLEET, DEFAULT_NAMESPACE


def add_arguments(parser: argparse.ArgumentParser) -> None:
    net = parser.add_argument_group("network")
    net.add_argument(
        "--namespace", default=DEFAULT_NAMESPACE, help="first key chunk(s) (default %(default)s)"
    )
    net.add_argument(
        "--fleet", default=DEFAULT_FLEET, help="fleet name: instances that share keys (%(default)s)"
    )
    net.add_argument("--instance", help="this instance's name (default <host>-<pid>)")
    net.add_argument("--mode", choices=("peer", "client", "router"), help="zenoh mode (default peer)")
    net.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on (default {DEFAULT_ENDPOINT})",
    )
    net.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to")
    net.add_argument("--zenoh-config", type=Path, metavar="FILE", help="zenoh JSON5 config, passed through")
    net.add_argument(
        "--lease-ms",
        type=int,
        metavar="MS",
        help="zenoh lease: a hung instance is dropped by its peers after this long (zenoh default 10000)",
    )
    policy = parser.add_argument_group("policy")
    policy.add_argument("--model", type=Path, help="model weights (default: the shipped model)")
    policy.add_argument(
        "--no-guard", action="store_true", help="answer with the network's raw choice by default"
    )
    policy.add_argument("--threads", type=int, default=1, help="torch and BLAS threads (default %(default)s)")
    policy.add_argument(
        "--accept-models",
        action="store_true",
        help="take new models pushed over zenoh (pickgraph rollout); off: refuse them",
    )
    plugins = parser.add_argument_group("perception")
    plugins.add_argument(
        "--perception", metavar="NAME", help="perception plugin (entry point) for RGB-D input"
    )
    plugins.add_argument(
        "--perception-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="option for the plugin's factory; VALUE is JSON, or a string",
    )
    batching = parser.add_argument_group("batching")
    batching.add_argument(
        "--max-batch", type=int, default=32, help="decide requests per forward pass (%(default)s)"
    )
    batching.add_argument(
        "--batch-wait-ms", type=float, default=1.0, help="wait for more requests under load (%(default)s ms)"
    )
    batching.add_argument("--queue-size", type=int, default=256, help="waiting requests before 'overloaded'")
    parser.add_argument("--log-level", default="WARNING", help="logging level (default %(default)s)")


def _options(pairs: list[str]) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--perception-option wants KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return options


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from pickgraph.plugins import registry
    from pickgraph.policy.checkpoint import ModelFileError
    from pickgraph.policy.planner import Planner
    from pickgraph.service.server import PlannerService
    from pickgraph.service.settings import ServiceSettings, default_instance_name

    try:
        settings = ServiceSettings(
            namespace=args.namespace,
            fleet=args.fleet,
            instance=args.instance or default_instance_name(),
            mode=args.mode,
            listen=tuple(args.listen) if args.listen else None,
            connect=tuple(args.connect) if args.connect else None,
            zenoh_config=args.zenoh_config,
            lease_ms=args.lease_ms,
            max_batch=args.max_batch,
            batch_wait_ms=args.batch_wait_ms,
            queue_size=args.queue_size,
            threads=args.threads,
            accept_models=args.accept_models,
        )
        settings.keys.instance(settings.instance, "decide")  # names are checked before anything opens
        planner = Planner.load(args.model, guard=not args.no_guard, threads=args.threads)
        perception = None
        if args.perception:
            perception = registry.load("perception", args.perception, **_options(args.perception_option))
    except (ValueError, ModelFileError, registry.PluginError) as exc:
        print(f"pickgraph serve: {exc}", file=sys.stderr)
        return 2

    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        service = PlannerService(planner, settings, perception, args.perception).start()
    except Exception as exc:  # zenoh refuses the config or the endpoint (port in use...)
        print(f"pickgraph serve: cannot open the zenoh session: {exc}", file=sys.stderr)
        if settings.listen is None and settings.zenoh_config is None:
            print(
                f"(another instance on {DEFAULT_ENDPOINT}? start this one with "
                f"--listen tcp/127.0.0.1:0 --connect {DEFAULT_ENDPOINT})",
                file=sys.stderr,
            )
        return 1
    try:
        keys = settings.keys
        print(
            f"pickgraph serve: ready; instance {settings.instance}, model {planner.model_id}, "
            f"keys {keys.shared('decide')} and {keys.instance(settings.instance, '*')}",
            flush=True,
        )
        while not stop.wait(0.1):  # a timed wait, so that signal handlers run promptly
            pass
    finally:
        service.close()
    print("pickgraph serve: stopped", flush=True)
    return 0
