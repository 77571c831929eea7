"""A request on its way through the service, free of any transport's types.

The transport adapter (service.zenoh_adapter) turns what arrives into a Job: the payload (read on
demand: copying a frame out of zenoh belongs on a worker, not on zenoh's thread), its encoding and
attachment, and one callback that sends the answer. Everything behind the adapter sees only Jobs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pickgraph.policy.scene import Scene
from pickgraph.proto import messages as m


@dataclass
class Job:
    endpoint: str
    key: str
    """The key expression the request was sent to (a wildcard when it matched several instances)."""
    declared_key: str
    """The key this instance declared for the endpoint."""
    encoding: str
    size: int
    """Payload bytes, known before the payload is copied."""
    read_payload: Callable[[], bytes]
    attachment: bytes | None
    reply: Callable[..., None]
    """``reply(body: bytes, *, error: bool = False, encoding: str = JSON_ENCODING)``; called once."""
    received: float = field(default_factory=time.perf_counter)
    deadline: float | None = None
    """perf_counter time after which nobody waits for the answer any more (None: no deadline)."""
    request: m.DecideRequest | None = None
    scene: Scene | None = None
    parse_ms: float = 0.0
    perceive_ms: float = 0.0
    prepared_ms: float = 0.0
    """Time in the perception worker before the decide queue (frames requests only)."""
    answered: bool = False

    def elapsed_ms(self, since: float | None = None) -> float:
        return (time.perf_counter() - (self.received if since is None else since)) * 1e3

    def expired(self) -> bool:
        return self.deadline is not None and time.perf_counter() > self.deadline
