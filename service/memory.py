"""Giving freed memory back to the system after large payloads.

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
import logging

log = logging.getLogger("pickgraph.service")

LARGE_PAYLOAD_BYTES = 16 << 20
"""Payloads from this size on are worth a trim once they are gone."""
TRIM_INTERVAL_S = 5.0

_libc_name = ctypes.util.find_library("c")
try:
    _malloc_trim = ctypes.CDLL(_libc_name).malloc_trim if _libc_name else None
except (OSError, AttributeError):  # not glibc
    _malloc_trim = None


def release_freed_memory() -> None:
    if _malloc_trim is not None:
        _malloc_trim(0)
