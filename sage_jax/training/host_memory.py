"""Host memory of a training process: resident size, peak, and handing freed heap back to the OS.

XLA's compiler and the parameter initialisation free hundreds of MB of host heap that glibc keeps
mapped (measured on configs/dp_reference.py: ~500 MB after compiling the train step). On a CPU the
"device" is that same heap, so `release_freed_memory` after initialisation and after the first
(compiling) step lowers the resident size the rest of training runs at.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import resource

_LIBC = None


def release_freed_memory() -> bool:
    """Return freed heap pages to the OS (glibc ``malloc_trim(0)``). False where unavailable."""
    global _LIBC
    if _LIBC is None:
        name = ctypes.util.find_library("c")
        try:
            _LIBC = ctypes.CDLL(name) if name else False
        except OSError:
            _LIBC = False
    if not _LIBC or not hasattr(_LIBC, "malloc_trim"):
        return False
    return bool(_LIBC.malloc_trim(0))


def rss_mb() -> float:
    """Current resident set size (MiB; Linux /proc, else the peak)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20
    except OSError:
        return peak_rss_mb()


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
