"""What one service instance is configured with (the ``pickgraph serve`` options, as a value)."""

from __future__ import annotations

import os
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from pickgraph.proto.transport import (
    DEFAULT_ENDPOINT,
    DEFAULT_FLEET,
    DEFAULT_NAMESPACE,
    Keys,
    session_entries,
)


def default_instance_name() -> str:
    """``<host>-<pid>``: unique on a machine and readable in ``info``."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "-", f"{socket.gethostname()}-{os.getpid()}")


@dataclass(frozen=True)
class ServiceSettings:
    namespace: str = DEFAULT_NAMESPACE
    fleet: str = DEFAULT_FLEET
    instance: str = field(default_factory=default_instance_name)
    mode: str | None = None
    """peer, client or router; None: peer, or the config file's."""
    listen: tuple[str, ...] | None = None
    """None: the embedded default (loopback, port 7447), or the config file's."""
    connect: tuple[str, ...] | None = None
    zenoh_config: Path | None = None
    """A zenoh JSON5 config passed straight through (TLS, authentication, access control)."""
    lease_ms: int | None = None
    """Zenoh's transport lease: how soon peers give up on this instance when it hangs (None: zenoh's
    10 s, or the config file's). It is this side's lease that counts: a hung process cannot renew it."""
    max_batch: int = 32
    batch_wait_ms: float = 1.0
    """How long a batch may wait for more requests once requests arrive concurrently."""
    queue_size: int = 256
    """Decide requests waiting beyond this many are refused with ``overloaded``."""
    perceive_queue_size: int = 16
    accept_models: bool = False
    """Take new models pushed to ``<ns>/<fleet>/<instance>/model`` (a roll-out); off: refuse them."""
    threads: int = 1
    """Torch and BLAS threads of the planner (one is safe when other processes share the cores)."""

    def __post_init__(self) -> None:
        if self.lease_ms is not None and self.lease_ms <= 0:
            raise ValueError(f"the lease must be a positive number of milliseconds, not {self.lease_ms}")

    @property
    def keys(self) -> Keys:
        return Keys(self.namespace, self.fleet)

    def zenoh_config_object(self) -> zenoh.Config:
        from_file = self.zenoh_config is not None
        config = zenoh.Config.from_file(str(self.zenoh_config)) if from_file else zenoh.Config()
        listen = self.listen
        if listen is None and not from_file and self.mode in (None, "peer", "router"):
            listen = (DEFAULT_ENDPOINT,)  # a client-mode session listens on nothing
        entries = session_entries(
            self.mode,
            list(listen) if listen is not None else None,
            list(self.connect) if self.connect is not None else None,
            defaults=not from_file,
        )
        if self.lease_ms is not None:
            entries["transport/link/tx/lease"] = str(self.lease_ms)
        for key, value in entries.items():
            config.insert_json5(key, value)
        return config
