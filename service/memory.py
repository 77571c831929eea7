"""Giving freed memory back to the system after large payloads; keeping the cyclic collector off
what lives as long as the service.

glibc keeps freed heap pages for reuse, so a large payload (a refused model push, a message zenoh
dropped for its size) would leave ``pickgraph serve`` that much larger for good; ``malloc_trim``
hands them back. The idle decide worker trims after a large payload has gone, and every
TRIM_INTERVAL_S otherwise (for what zenoh dropped without the service seeing it). Elsewhere than
glibc it does nothing. Measurements: docs/results.md, "Protocol/service notes moved from docstrings".
"""

from __future__ import annotations

import ctypes
import gc
import logging
from collections.abc import Callable

log = logging.getLogger("pickgraph.service")

LARGE_PAYLOAD_BYTES = 16 << 20
"""Payloads from this size on are worth a trim once they are gone."""
TRIM_INTERVAL_S = 5.0
GC_YOUNG_THRESHOLD = 20_000
"""Allocations between two young collections (Python's default 700): a request allocates a few
hundred objects and frees them itself, almost none in cycles, so the default's collections under
load are wasted (docs/results.md)."""

_malloc_trim: Callable[[int], int] | None
try:  # the process's own symbols: glibc's, without asking ldconfig where libc is
    _malloc_trim = ctypes.CDLL(None).malloc_trim
except (OSError, AttributeError):  # not glibc
    _malloc_trim = None


def release_freed_memory() -> None:
    if _malloc_trim is not None:
        _malloc_trim(0)


def settle_heap() -> None:
    """Once what lives as long as the service is loaded (torch, the model, pydantic's schemas): move
    it out of the cyclic collector's sight, and collect the young seldom (GC_YOUNG_THRESHOLD).
    Process-wide: for the ``serve`` entry point, not for a library user's process."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(GC_YOUNG_THRESHOLD, *gc.get_threshold()[1:])
