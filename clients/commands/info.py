"""Show an instance's model, plugins, request counts, errors and latency."""

from __future__ import annotations

import argparse

from pickgraph.clients.commands.common import add_connection_arguments, client_of, run_request


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_connection_arguments(parser)


def _describe(reply) -> str:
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


def run(args: argparse.Namespace) -> int:
    return run_request(args, lambda: _info(args), _describe)


def _info(args: argparse.Namespace):
    with client_of(args) as client:
        return client.info()
