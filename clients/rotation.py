"""Which instance of a fleet takes a client's next request: the live set, the balance policy, load
reports, instances left out for a while, and the hedge delay. No zenoh here: the client feeds it
what its liveliness and load subscribers hear (proto/PROTOCOL.md, "Spreading the load")."""

from __future__ import annotations

import math
import random
import threading
import time
from collections import deque
from typing import Literal

Balance = Literal["round_robin", "least_loaded", "shared"]
BALANCES: tuple[Balance, ...] = ("round_robin", "least_loaded", "shared")
"""How a request that is not pinned picks its instance."""
STALE_REPORTS = 3
"""A load report older than this many of its intervals is not believed (the instance is hung or cut off)."""
HEDGE_FACTOR = 4.0
HEDGE_MIN_S = 0.15
"""The hedge delay is HEDGE_FACTOR x the client's median answer time, at least HEDGE_MIN_S: well
past a busy instance's normal answer, well inside a robot's patience."""
SHUN_S = 5.0
"""How long an instance that let a request go unanswered stays out of the rotation, unless its
liveliness token is declared again first (a healed link brings it back at once)."""


class Rotation:
    """A client's view of its fleet, safe to use from zenoh's callback threads and the caller's."""

    def __init__(self, balance: Balance, rng: random.Random | None = None):
        if balance not in BALANCES:
            raise ValueError(f"balance must be one of {', '.join(BALANCES)}, not {balance!r}")
        self.balance = balance
        self._lock = threading.Lock()
        self._live: set[str] = set()
        self._random = rng or random.Random()
        self._turn = self._random.randrange(1 << 16)
        """Round-robin position; a random start, so that clients started together do not all begin
        on the same instance."""
        self._loads: dict[str, tuple[float, float]] = {}
        """instance -> (reported queued + busy, monotonic time after which the report is stale)"""
        self._in_flight: dict[str, int] = {}
        """This client's own requests under way per instance: load its reports do not show yet."""
        self._latencies: deque[float] = deque(maxlen=64)
        """Recent answer times (s), from which the hedge delay is taken."""
        self._shunned: dict[str, float] = {}
        """instance -> monotonic time until which the rotation leaves it out."""

    # What the client hears --------------------------------------------------------------------

    def saw_token(self, instance: str, alive: bool) -> None:
        """A liveliness token declared (``alive``) or lost; either way the instance is judged afresh."""
        with self._lock:
            self._shunned.pop(instance, None)
            if alive:
                self._live.add(instance)
            else:
                self._live.discard(instance)
                self._loads.pop(instance, None)

    def saw_load(self, instance: str, load: float, interval_s: float) -> None:
        """A load report: ``load`` is its queued + busy, believed for STALE_REPORTS intervals."""
        if math.isfinite(load) and math.isfinite(interval_s):
            with self._lock:
                self._loads[instance] = (load, time.monotonic() + STALE_REPORTS * interval_s)

    def answered_in(self, seconds: float) -> None:
        """One request's answer time, for the hedge delay."""
        self._latencies.append(seconds)

    def shun(self, instance: str) -> None:
        """Leave a live ``instance`` out until its token is declared again or SHUN_S has passed: it
        let a request go unanswered while its token was still listed."""
        with self._lock:
            if instance in self._live:
                self._shunned[instance] = time.monotonic() + SHUN_S

    def started(self, instance: str) -> None:
        with self._lock:
            self._in_flight[instance] = self._in_flight.get(instance, 0) + 1

    def finished(self, instance: str) -> None:
        with self._lock:
            self._in_flight[instance] -= 1

    # What the client asks ---------------------------------------------------------------------

    def instances(self) -> list[str]:
        with self._lock:
            return sorted(self._live)

    def shunned(self) -> set[str]:
        now = time.monotonic()
        with self._lock:
            return {name for name, until in self._shunned.items() if until > now}

    def choose(self, passed: set[str]) -> str | None:
        """The next target among the live instances not in ``passed``, by the balance policy; None:
        the shared key (policy ``shared`` while nothing is passed over or shunned; else no live
        instance left to try). Shunned instances come only when nothing else is left."""
        shunned = self.shunned()
        # The shared key lets zenoh choose, and zenoh may choose a shunned instance: then ask by name.
        if self.balance == "shared" and not passed and not shunned:
            return None
        candidates = [name for name in self.instances() if name not in passed]
        candidates = [name for name in candidates if name not in shunned] or candidates
        if not candidates:
            return None
        if self.balance == "round_robin":
            with self._lock:
                self._turn += 1
                return candidates[self._turn % len(candidates)]
        if self.balance == "least_loaded" and len(candidates) > 1:
            # Drawn with weight 1 / (1 + load)^2, not the least loaded of all: a report is up to an
            # interval old, and every client would pile onto the same instance until the next one.
            weights = [1.0 / (1.0 + self._weighed_load(name)) ** 2 for name in candidates]
            return self._random.choices(candidates, weights)[0]
        return candidates[0]

    def load_of(self, instance: str) -> float | None:
        """The instance's last reported load (queued requests + busy fraction), None when unknown or stale."""
        with self._lock:
            load, stale_at = self._loads.get(instance, (0.0, 0.0))
        return load if time.monotonic() < stale_at else None

    def _weighed_load(self, instance: str) -> float:
        """What ``least_loaded`` weighs: the report (0 when none) plus this client's requests under way."""
        with self._lock:
            mine = self._in_flight.get(instance, 0)
        return (self.load_of(instance) or 0.0) + mine

    def hedge_delay(self, timeout: float) -> float:
        """How long an attempt waits for its instance before asking another too: HEDGE_FACTOR x the
        median recent answer time, within [HEDGE_MIN_S, timeout / 2]."""
        recent = sorted(self._latencies)
        typical = recent[len(recent) // 2] if recent else 0.0
        return min(max(HEDGE_FACTOR * typical, HEDGE_MIN_S), timeout / 2)
