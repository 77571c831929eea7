"""Thread settings of torch and BLAS, set by the entry points (serve, eval, train, demo, benchmarks).

They are process-wide (or per OS thread), so no constructor sets them: a library user keeps the
process as they configured it. One thread is the safe default where other processes share the cores.
"""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_limits


def configure_threads(threads: int) -> None:
    """Torch's intra-op threads and denormal flushing for the calling OS thread, and BLAS's pool.

    Denormal flushing: denormals make some training epochs far slower. BLAS: numpy's idle worker
    threads spin, and on a shared machine they take the core that the service's zenoh threads and
    the clients need. Measurements: docs/results.md, "Policy notes moved from docstrings (issue 23)".
    """
    if threads < 1:
        raise ValueError(f"threads must be at least 1, not {threads}")
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    threadpool_limits(threads, user_api="blas")


def configure_worker_thread(threads: int) -> None:
    """Torch's per-OS-thread state (OpenMP team size, MXCSR) for a fresh worker thread: without it
    a new thread would run on every core and, beside another busy process, far slower."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
