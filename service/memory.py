"""Giving freed memory back to the system after large payloads; keeping the cyclic collector off
what lives as long as the service.

glibc keeps freed heap pages for reuse: a refused 64 MiB push left ``pickgraph serve`` ~64 MiB
larger for good (321 -> 385 MiB RSS), and a message that zenoh dropped for its size ~130 MiB
(-> 451 MiB). ``malloc_trim`` hands them back (321.3 -> 321.4 MiB after the refused push). The
idle decide worker trims after a large payload has gone, and every TRIM_INTERVAL_S otherwise (for
what zenoh dropped without the service seeing it); an idle trim costs ~2 us, the first after
200 MB freed ~65 us. Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging

log = logging.getLogger("pickgraph.service")

LARGE_PAYLOAD_BYTES = 16 << 20
"""Payloads from this size on are worth a trim once they are gone."""
TRIM_INTERVAL_S = 5.0
GC_YOUNG_THRESHOLD = 20_000
"""Allocations between two young collections (Python's default 700). A request allocates a few
hundred objects (the parsed request, the reply) and frees them itself, almost none in cycles (10
cyclic objects in 1685 requests under 16 clients): at 700 a burst of them still set off ~800
collections in 4 s and through them the full ones; at 20,000, none in those 4 s."""

_libc_name = ctypes.util.find_library("c")
try:
    _malloc_trim = ctypes.CDLL(_libc_name).malloc_trim if _libc_name else None
except (OSError, AttributeError):  # not glibc
    _malloc_trim = None


def release_freed_memory() -> None:
    if _malloc_trim is not None:
        _malloc_trim(0)


def settle_heap() -> None:
    """Once what lives as long as the service is loaded (torch, the model, pydantic's schemas: ~180k
    objects): move it out of the cyclic collector's sight, and collect the young seldom. Under 16
    clients the collector took 0.048 ms of the service's CPU per request, of which two full
    collections in 4 s most; frozen, 0.019 ms; with the threshold too, nothing. Process-wide: for
    the ``serve`` entry point, not for a library user's process."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(GC_YOUNG_THRESHOLD, *gc.get_threshold()[1:])
