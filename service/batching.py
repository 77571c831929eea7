"""Gathering queued decide requests into batches: one forward pass answers many requests."""

from __future__ import annotations

import queue
import time
from typing import Generic, TypeVar

T = TypeVar("T")


class Batcher(Generic[T]):
    """Takes batches off one bounded queue.

    A lone client never waits: lingering for more (``wait_ms``) only starts when this batch or the
    last one held several requests, so sequential latency stays that of one forward pass.
    """

    def __init__(self, pending: queue.Queue[T], max_batch: int, wait_ms: float):
        self.pending = pending
        self.max_batch = max_batch
        self.wait_s = wait_ms / 1e3
        self._last_size = 1

    def next_batch(self, poll_s: float) -> list[T]:
        """Everything already waiting, up to max_batch; an empty list after ``poll_s`` without work."""
        try:
            batch = [self.pending.get(timeout=poll_s)]
        except queue.Empty:
            return []
        limit = self.max_batch
        while len(batch) < limit:
            try:
                batch.append(self.pending.get_nowait())
            except queue.Empty:
                break
        if len(batch) < limit and (len(batch) > 1 or self._last_size > 1):
            deadline = time.perf_counter() + self.wait_s
            while len(batch) < limit and (remaining := deadline - time.perf_counter()) > 0:
                try:
                    batch.append(self.pending.get(timeout=remaining))
                except queue.Empty:
                    break
        self._last_size = len(batch)
        return batch
