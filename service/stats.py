"""Request counters, latency percentiles and histograms (thread-safe; workers and zenoh write).

``info`` reads the percentiles; the Prometheus metrics (service.metrics) read the counters and the
cumulative histograms, which count every request since the start.
"""

from __future__ import annotations

import bisect
import threading
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from pickgraph.proto.messages import LatencyStats

_WINDOW = 4096
"""Latencies kept per endpoint: percentiles describe the recent past, memory stays bounded."""

LATENCY_BUCKETS_S = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128)


@dataclass
class Histogram:
    """Prometheus-style: counts per upper bound (the last slot is +Inf), a sum and a count."""

    bounds: tuple[float, ...]
    counts: list[int] = field(default_factory=list)
    total: float = 0.0
    count: int = 0

    def __post_init__(self) -> None:
        self.counts = [0] * (len(self.bounds) + 1)

    def observe(self, value: float) -> None:
        self.counts[bisect.bisect_left(self.bounds, value)] += 1
        self.total += value
        self.count += 1

    def cumulative(self) -> list[tuple[str, int]]:
        """(le, cumulative count) pairs, ending with +Inf."""
        out, running = [], 0
        for bound, count in zip((*map(repr, self.bounds), "+Inf"), self.counts, strict=True):
            running += count
            out.append((bound, running))
        return out


@dataclass(frozen=True)
class Snapshot:
    requests: dict[str, int]
    errors: dict[str, int]
    latency: dict[str, Histogram]
    batch_size: Histogram


class ServiceStats:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.requests: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self._latency: dict[str, deque[float]] = {}
        self._latency_histograms: dict[str, Histogram] = {}
        self._batch_sizes = Histogram(BATCH_BUCKETS)
        self._max_batch = 0

    def received(self, endpoint: str) -> None:
        with self._lock:
            self.requests[endpoint] += 1

    def answered(self, endpoint: str, latency_ms: float, error: str | None = None) -> None:
        with self._lock:
            self._latency.setdefault(endpoint, deque(maxlen=_WINDOW)).append(latency_ms)
            histogram = self._latency_histograms.get(endpoint)
            if histogram is None:
                histogram = self._latency_histograms[endpoint] = Histogram(LATENCY_BUCKETS_S)
            histogram.observe(latency_ms / 1e3)
            if error is not None:
                self.errors[error] += 1

    def batch(self, size: int) -> None:
        with self._lock:
            self._batch_sizes.observe(size)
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
            sizes = self._batch_sizes
            mean = sizes.total / sizes.count if sizes.count else 0.0
            return {"count": sizes.count, "mean_size": mean, "max_size": self._max_batch}

    def snapshot(self) -> Snapshot:
        """A consistent copy for the metrics page."""
        with self._lock:
            copy = {k: _copied(h) for k, h in self._latency_histograms.items()}
            return Snapshot(dict(self.requests), dict(self.errors), copy, _copied(self._batch_sizes))


def _copied(histogram: Histogram) -> Histogram:
    out = Histogram(histogram.bounds)
    out.counts, out.total, out.count = list(histogram.counts), histogram.total, histogram.count
    return out
