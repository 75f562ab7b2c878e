"""Keep freed memory for reuse: the planner's batched arrays (a few hundred kB each, thousands per plan) are
above glibc's mmap threshold, so by default every one of them is mapped, page-faulted in and unmapped again,
which costs more than the arithmetic. Raising the thresholds keeps them on the heap (measured: the evaluation
of a population 1.7 times faster).

A process-wide setting with no effect on results, applied explicitly by whoever owns the process: the
``companion plan`` command, the benchmark, and the service's planning worker. A no-op where the C library is
not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1  # glibc mallopt parameters (malloc.h)
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 64 * 1024 * 1024  # allocations below this come from the heap ...
TRIM_THRESHOLD_BYTES = 128 * 1024 * 1024  # ... and the heap keeps this much free memory before returning it


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; True if it took effect."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mapped = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    ok = mapped and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    log.debug("allocator thresholds raised: %s", ok)
    return ok
