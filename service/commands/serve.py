"""Serve the planner over zenoh: decide, perceive, info, metrics and model roll-out for one fleet instance.

The default needs nothing else: peer mode, listening on tcp/127.0.0.1:7447, multicast scouting off,
so clients on the same machine connect to it directly. Across machines use --listen/--connect or
--mode client with a router; --zenoh-config FILE passes a zenoh JSON5 config through (TLS,
authentication, access control); --lease-ms bounds how long peers keep routing to a hung instance.
--metrics-port serves Prometheus metrics; --model-store DIR keeps pushed models across restarts.
SIGTERM or SIGINT stops it within 2 s.

--accept-models lets whoever reaches the instance replace its model. On loopback (the default)
that is this machine only; on any other listener (tcp/0.0.0.0:7447, a host's address, or a
--zenoh-config that listens on every interface) serve refuses to start unless the zenoh config
enforces access control (write one with --init-security DIR) or --insecure-accept-models is given.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pickgraph.cmdline.flags import FlagError, add_flag, flag_error, values, writable
from pickgraph.proto.transport import DEFAULT_NAMESPACE
from pickgraph.service.commands.router import ENDPOINT_TYPES
from pickgraph.service.settings import ServiceSettings

if TYPE_CHECKING:
    from pickgraph.policy.planner import Planner
    from pickgraph.proto.cell import CellDescription
    from pickgraph.proto.plugins import PerceptionPlugin

LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


class ServeOptions(BaseModel):
    """What ``pickgraph serve`` needs beyond the instance's settings: the model and the plugin."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Path | None = Field(None, description="model weights (default: the shipped model, or the store's)")
    guard: bool = Field(
        True, description="answer with the network's raw choice by default (the guard off; clients may ask)"
    )
    cell: Path | None = Field(
        None,
        description="the cell description (JSON or TOML: cube edge, table, workspace, palette, cameras; "
        "see proto/cell.py); default: the world of proto/world.py",
    )
    perception: str | None = Field(None, description="perception plugin (entry point) for RGB-D input")
    perception_option: tuple[str, ...] = Field(
        (), description="KEY=VALUE option for the plugin's factory, repeatable; VALUE is JSON, or a string"
    )
    log_level: LogLevel = Field(
        "WARNING", description="DEBUG: a line per request; INFO: a line per refused request"
    )


_FLAGS = {
    "network": [
        ("--namespace", "namespace"), ("--fleet", "fleet"), ("--instance", "instance"), ("--mode", "mode"),
        ("--listen", "listen"), ("--connect", "connect"), ("--zenoh-config", "zenoh_config"),
        ("--lease-ms", "lease_ms"),
    ],
    "policy": [
        ("--threads", "threads"), ("--accept-models", "accept_models"), ("--model-store", "model_store"),
    ],
    "batching": [
        ("--max-batch", "max_batch"), ("--batch-wait-ms", "batch_wait_ms"), ("--queue-size", "queue_size"),
    ],
    "metrics": [("--metrics-port", "metrics_port"), ("--metrics-host", "metrics_host")],
}  # fmt: skip
"""Flag -> ServiceSettings field, by help group: defaults and help come from the field."""


HELP = "serve the planner over zenoh: decide, perceive, info, metrics and model roll-out"
DESCRIPTION = """\
Serve the planner over zenoh as one instance of a fleet: it answers decide and perceive
requests, reports its info and metrics, and with --accept-models takes new models
(pickgraph rollout). By default it listens on tcp/127.0.0.1:7447 in peer mode with
multicast scouting off, so clients on this machine reach it directly. SIGTERM or SIGINT
stops it within 2 s.

Main options: --model, --no-guard, --perception NAME (for RGB-D requests), --cell FILE;
--listen/--connect, --mode client (through routers), --zenoh-config FILE (TLS,
authentication, access control), --init-security DIR (writes them); --metrics-port N
(Prometheus); --accept-models and --model-store DIR. On a listener other than loopback,
--accept-models needs access control in the zenoh config, or --insecure-accept-models.

examples:
  pickgraph serve
  pickgraph serve --perception hsv --listen tcp/127.0.0.1:7448
  pickgraph serve --mode client --connect tcp/10.0.0.2:7447
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    groups = {name: parser.add_argument_group(name) for name in _FLAGS}
    metavars = {"listen": "ENDPOINT", "connect": "ENDPOINT", "zenoh_config": "FILE", "model_store": "DIR"}
    for name, flags in _FLAGS.items():
        for flag, field in flags:
            extra: dict[str, Any] = {"metavar": metavars[field]} if field in metavars else {}
            if field in ENDPOINT_TYPES:
                extra["type"] = ENDPOINT_TYPES[field]
            add_flag(groups[name], flag, ServiceSettings, field, default=None, **extra)
    groups["policy"].add_argument(
        "--insecure-accept-models",
        action="store_true",
        help="take pushed models as --accept-models does, also on a listener that is not loopback "
        "and without access control: anyone who reaches it may replace the model (--accept-models "
        "alone refuses to start so)",
    )
    add_flag(groups["policy"], "--model", ServeOptions, "model", metavar="PATH")
    add_flag(groups["policy"], "--no-guard", ServeOptions, "guard", negate=True)
    perception = parser.add_argument_group("perception")
    add_flag(perception, "--cell", ServeOptions, "cell", metavar="FILE")
    add_flag(perception, "--perception", ServeOptions, "perception", metavar="NAME")
    add_flag(perception, "--perception-option", ServeOptions, "perception_option", metavar="KEY=VALUE")
    add_flag(parser, "--log-level", ServeOptions, "log_level", type=str.upper)
    security = parser.add_argument_group("security (write the files, then exit)")
    security.add_argument(
        "--init-security",
        type=Path,
        metavar="DIR",
        help="write a CA, router certificate, users and TLS + password + access-control configs to DIR",
    )
    security.add_argument(
        "--router-endpoint",
        action="append",
        metavar="tls/HOST:PORT",
        help="with --init-security: where the routers will be (repeatable; default tls/localhost:7447)",
    )


T = TypeVar("T")


def _named(flag: str, given: object, load: Callable[[], T]) -> T:
    """``load()``, its failure (a bad file, an unknown plugin) as a FlagError naming ``flag`` when
    the user gave it (``given``), as it is otherwise (the shipped default failed)."""
    try:
        return load()
    except (ValueError, OSError) as exc:
        if given is None or isinstance(exc, FlagError):
            raise
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise FlagError(f"{flag} {given}: {reason}") from None


def _exit_now(code: int) -> None:
    """Leave without the interpreter's teardown (2.5-2.8 s under load: torch, zenoh's threads): the
    service is closed and every output flushed, so nothing is left for it to do."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run(args: argparse.Namespace) -> int:
    if args.init_security is not None:
        from pickgraph.service.security import init_security

        return init_security(args.init_security, args.router_endpoint, args.namespace or DEFAULT_NAMESPACE)
    flags = {field: flag for group in _FLAGS.values() for flag, field in group}
    given = values(args, ServiceSettings) | ({"accept_models": True} if args.insecure_accept_models else {})
    try:
        settings = ServiceSettings(**given)
        options = ServeOptions(**values(args, ServeOptions))
    except ValidationError as exc:
        print(f"pickgraph serve: {flag_error(exc, flags)}", file=sys.stderr)
        return 2
    if settings.accept_models and not args.insecure_accept_models:
        from pickgraph.service.security import open_to_model_pushes

        if (refusal := open_to_model_pushes(settings)) is not None:
            print(f"pickgraph serve: {refusal}", file=sys.stderr)
            return 2
    logging.basicConfig(level=options.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from pickgraph.plugins import registry
    from pickgraph.policy.checkpoint import ModelFileError
    from pickgraph.policy.threads import configure_threads

    configure_threads(settings.threads)
    try:
        planner, perception, cell = _load(settings, options)
    except (ValueError, OSError, ModelFileError, registry.PluginError) as exc:
        print(f"pickgraph serve: {exc}", file=sys.stderr)
        return 2
    return _serve(settings, options, planner, perception, cell)


def _load(
    settings: ServiceSettings, options: ServeOptions
) -> tuple[Planner, PerceptionPlugin | None, CellDescription]:
    """The planner, the perception plugin (or None) and the cell the instance serves with; an error
    names the flag whose file or plugin it is about."""
    from pickgraph.plugins import registry
    from pickgraph.policy.checkpoint import DEFAULT_MODEL
    from pickgraph.policy.planner import Planner
    from pickgraph.policy.table import table_of
    from pickgraph.proto.cell import CellDescription, load_cell
    from pickgraph.service.models import ModelStore

    model = options.model or DEFAULT_MODEL
    if settings.model_store is not None:
        writable(settings.model_store, "--model-store", folder=True)
        store = ModelStore(settings.model_store)
        store.adopt(model)
        model = store.stem("current")  # the last model pushed here, or the one given
    plugin_options = registry.parse_options(options.perception_option, "--perception-option")
    if plugin_options and not options.perception:
        raise ValueError("--perception-option needs --perception NAME")
    cell = _named("--cell", options.cell, lambda: load_cell(options.cell) if options.cell else None)
    cell = cell or CellDescription.default()
    given_model = options.model if settings.model_store is None else None  # else the store's model
    planner = _named(
        "--model", given_model, lambda: Planner.load(model, guard=options.guard, table=table_of(cell))
    )
    perception = None
    if options.perception:
        context = {"cell": cell, "n_types": planner.n_types}
        perception = _named(
            "--perception",
            options.perception,
            lambda: registry.load("perception", options.perception, context, **plugin_options),
        )
    return planner, perception, cell


def _serve(
    settings: ServiceSettings,
    options: ServeOptions,
    planner: Planner,
    perception: PerceptionPlugin | None,
    cell: CellDescription,
) -> int:
    """Serve until SIGTERM or SIGINT; 1 when zenoh will not open the session."""
    from pickgraph.service.server import PlannerService

    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        service = PlannerService(planner, settings, perception, options.perception, cell).start()
    except Exception as exc:  # zenoh refuses the config or the endpoint (port in use...)
        from pickgraph.service.commands.router import entry_hint, zenoh_reason

        hint = None
        if settings.zenoh_config is None:  # a config file's own endpoints are its author's
            connect = list(settings.connect) if settings.connect is not None else None
            hint = entry_hint(settings.mode, settings.listen and list(settings.listen), connect)
        reason = zenoh_reason(exc) + (f"; {hint}" if hint else "")
        print(f"pickgraph serve: cannot open the zenoh session: {reason}", file=sys.stderr)
        return 1
    try:
        from pickgraph.service.memory import settle_heap

        settle_heap()
        keys = settings.keys
        metrics = f", metrics on port {service.metrics_port}" if service.metrics_port is not None else ""
        print(
            f"pickgraph serve: ready; instance {settings.instance}, model {planner.model_id}, "
            f"keys {keys.shared('decide')} and {keys.instance(settings.instance, '*')}{metrics}",
            flush=True,
        )
        while not stop.wait(0.1):  # a timed wait, so that signal handlers run promptly
            pass
    finally:
        service.close()
    print("pickgraph serve: stopped", flush=True)
    _exit_now(0)
    return 0
