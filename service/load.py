"""Load reports: how busy an instance is, published for clients that balance on load.

Every ``LOAD_INTERVAL_S`` an instance puts one small JSON ``LoadReport`` on its key
``<ns>/<fleet>/<instance>/load`` (proto/PROTOCOL.md, "Spreading the load"). A client with the
``least_loaded`` policy subscribes to ``<ns>/<fleet>/*/load``; the others never subscribe, so zenoh
routes the reports nowhere and they cost the instance one put per interval.
"""

from __future__ import annotations

import threading
import time

from pydantic import Field

from pickgraph.proto.base import WireMessage

LOAD_INTERVAL_S = 0.5
"""Often enough to follow a load that shifts within a second; at 10,000 robots each report reaches
every least_loaded client, so not much more often (docs/results.md, "Fleet scale")."""


class LoadReport(WireMessage):
    """What an instance publishes on its ``load`` key (unknown fields are ignored by clients)."""

    instance: str
    queued: int = Field(ge=0, description="decide and perceive requests waiting for a worker now")
    busy: float = Field(ge=0, le=1, description="fraction of the last interval the decide worker worked")
    decide_per_s: float = Field(ge=0, description="decide requests answered per second, last interval")
    interval_ms: float = Field(gt=0, description="time between two reports: a later one is overdue")


class BusyMeter:
    """Time one worker spends working, and the answers it sends; read and reset by ``take`` (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._since = time.monotonic()
        self._busy_s = 0.0
        self._working_since: float | None = None
        self._answered = 0

    def begin(self) -> None:
        with self._lock:
            self._working_since = time.monotonic()

    def end(self, answered: int) -> None:
        with self._lock:
            if self._working_since is not None:
                self._busy_s += time.monotonic() - self._working_since
            self._working_since = None
            self._answered += answered

    def take(self) -> tuple[float, float]:
        """(busy fraction, answers per second) since the last call; a batch in progress counts up to now."""
        with self._lock:
            now = time.monotonic()
            busy = self._busy_s
            if self._working_since is not None:
                busy += now - self._working_since
                self._working_since = now  # the rest of that batch counts in the next interval
            span = max(now - self._since, 1e-9)
            answered = self._answered
            self._since, self._busy_s, self._answered = now, 0.0, 0
        return min(busy / span, 1.0), answered / span
