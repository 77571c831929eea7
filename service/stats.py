"""Request counters and latency percentiles for ``info`` (thread-safe; workers and zenoh write)."""

from __future__ import annotations

import threading
from collections import Counter, deque

import numpy as np

from pickgraph.proto.messages import LatencyStats

_WINDOW = 4096
"""Latencies kept per endpoint: percentiles describe the recent past, memory stays bounded."""


class ServiceStats:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.requests: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self._latency: dict[str, deque[float]] = {}
        self._batches = 0
        self._batched = 0
        self._max_batch = 0

    def received(self, endpoint: str) -> None:
        with self._lock:
            self.requests[endpoint] += 1

    def answered(self, endpoint: str, latency_ms: float, error: str | None = None) -> None:
        with self._lock:
            self._latency.setdefault(endpoint, deque(maxlen=_WINDOW)).append(latency_ms)
            if error is not None:
                self.errors[error] += 1

    def batch(self, size: int) -> None:
        with self._lock:
            self._batches += 1
            self._batched += size
            self._max_batch = max(self._max_batch, size)

    def latency(self) -> dict[str, LatencyStats]:
        with self._lock:
            samples = {k: np.array(v) for k, v in self._latency.items() if v}
        out = {}
        for endpoint, values in samples.items():
            p50, p90, p99 = np.percentile(values, [50, 90, 99])
            out[endpoint] = LatencyStats(
                count=len(values), p50=float(p50), p90=float(p90), p99=float(p99), max=float(values.max())
            )
        return out

    def batches(self) -> dict[str, float]:
        with self._lock:
            mean = self._batched / self._batches if self._batches else 0.0
            return {"count": self._batches, "mean_size": mean, "max_size": self._max_batch}
