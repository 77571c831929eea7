"""How the messages travel over zenoh: key expressions, encodings and session defaults.

Zenoh-free on purpose (the service and the clients both build their zenoh config from these), so
that this package stays importable without zenoh.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

JSON_ENCODING = "application/json"
FRAMES_ENCODING = "application/x-pickgraph-frames"
"""A JSON header followed by raw arrays: see pickgraph.proto.frames."""

DEFAULT_NAMESPACE = "pickgraph"
DEFAULT_FLEET = "default"
DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
"""The embedded default: the service listens here, clients connect here (one machine, no router)."""

ENDPOINTS = ("decide", "perceive", "info", "model", "metrics")
SHARED_ENDPOINTS = ("decide", "perceive")
"""Also declared fleet-wide (complete queryables: exactly one live instance answers)."""

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")

METRICS_ENCODING = "text/plain; version=0.0.4"
"""What the ``metrics`` endpoint answers: Prometheus' text exposition format."""


def deadline_attachment(timeout_s: float) -> bytes:
    """A request's zenoh attachment: how long its sender waits, ``{"timeout_ms": N}`` (JSON).

    A relative budget, not a time of day, so that the two machines' clocks need not agree: the
    service counts it from the request's arrival and drops the work once it has run out.
    """
    return json.dumps({"timeout_ms": round(timeout_s * 1e3, 3)}).encode()


def timeout_of_attachment(raw: bytes) -> float | None:
    """Seconds from :func:`deadline_attachment` (None: no timeout given); ValueError if malformed."""
    fields = json.loads(raw)
    if not isinstance(fields, dict):
        raise ValueError("the attachment must be a JSON object")
    timeout_ms = fields.get("timeout_ms")
    if timeout_ms is None:
        return None
    if isinstance(timeout_ms, bool) or not isinstance(timeout_ms, int | float) or not timeout_ms > 0:
        raise ValueError(f"timeout_ms must be a positive number, not {timeout_ms!r}")
    return float(timeout_ms) / 1e3


def check_chunk(name: str, what: str) -> str:
    """A fleet or instance name must be one plain key-expression chunk (no ``/``, ``*``, ``$``...)."""
    if not _CHUNK.match(name):
        raise ValueError(f"{what} {name!r} must be letters, digits, '_', '.' or '-'")
    return name


@dataclass(frozen=True)
class Keys:
    """The key expressions of one fleet, and of one instance in it."""

    namespace: str = DEFAULT_NAMESPACE
    fleet: str = DEFAULT_FLEET

    def __post_init__(self) -> None:
        for part in self.namespace.split("/"):
            check_chunk(part, "namespace part")
        check_chunk(self.fleet, "fleet")

    @property
    def prefix(self) -> str:
        return f"{self.namespace}/{self.fleet}"

    def shared(self, endpoint: str) -> str:
        """``<namespace>/<fleet>/<endpoint>``: any one live instance answers."""
        return f"{self.prefix}/{endpoint}"

    def instance(self, instance: str, endpoint: str) -> str:
        """``<namespace>/<fleet>/<instance>/<endpoint>``: that instance answers."""
        return f"{self.prefix}/{check_chunk(instance, 'instance')}/{endpoint}"

    def alive(self, instance: str) -> str:
        """The liveliness token of a running instance."""
        return self.instance(instance, "alive")

    @property
    def alive_pattern(self) -> str:
        return f"{self.prefix}/*/alive"

    def instance_of_alive(self, key: str) -> str | None:
        """The instance named by a liveliness key, or None for a key of another layout."""
        head, tail = f"{self.prefix}/", "/alive"
        if key.startswith(head) and key.endswith(tail):
            name = key[len(head) : -len(tail)]
            return name if _CHUNK.match(name) else None
        return None


def zenoh_reason(exc: BaseException) -> str:
    """Zenoh's error text on one line, without the Rust source location it appends (`` at /root/...``);
    a JSON5 syntax error's caret diagram is folded into the line. Only ``str(exc)`` is read, so this
    module stays zenoh-free."""
    lines = (line.strip(" |") for line in str(exc).split(" at /", 1)[0].splitlines())
    return " ".join(line for line in lines if line.strip("^-"))


def lease_entries(lease_ms: int) -> dict[str, str]:
    """Zenoh config entries for a lease of ``lease_ms``: the lease itself, and the longest a message
    that must not be dropped may wait for room on a link before the link is closed, the same time
    (zenoh's own is 5 s: a router whose link to a cut-off host fills up would hold every message it
    routes for that long, whatever the lease)."""
    return {
        "transport/link/tx/lease": str(lease_ms),
        "transport/link/tx/queue/congestion_control/block/wait_before_close": str(lease_ms * 1000),  # µs
    }


def session_entries(
    mode: str | None, listen: list[str] | None, connect: list[str] | None, *, defaults: bool
) -> dict[str, str]:
    """Zenoh config entries (key -> JSON5 value) for ``zenoh.Config.insert_json5``.

    With ``defaults`` (no config file given) the embedded default fills what was not given: peer
    mode, multicast scouting off, and nothing else. Without, only what was given is set, so a config
    file passes through untouched.
    """
    entries: dict[str, str] = {}
    if defaults:
        entries["mode"] = json.dumps("peer")
        entries["scouting/multicast/enabled"] = "false"
    if mode is not None:
        entries["mode"] = json.dumps(mode)
    if listen is not None:
        entries["listen/endpoints"] = json.dumps(list(listen))
    if connect is not None:
        entries["connect/endpoints"] = json.dumps(list(connect))
    return entries
