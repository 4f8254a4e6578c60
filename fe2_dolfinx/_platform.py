"""Process-level settings for long runs (applied by the scene runner, not by the library).

glibc's malloc raises its mmap threshold dynamically each time a large block is freed, so the
large temporaries of the batched micro assembly (tens to hundreds of MB per batch) end up in the
heap arena, which fragments and is not returned to the system: a 2-rank FE² run of scene 2 at
the paper's resolution (270 RVEs of 500 fibrils per rank) grew to 12 GB per rank and was
OOM-killed at step 8, although the live data were below 1 GB (``malloc_trim`` brought a smaller
run back from 730 MB to 127 MB after every step). Fixing the threshold at 1 MB (which also
switches the dynamic adjustment off) makes large arrays come from mmap and go back on free.
Same effect as the environment variable ``MALLOC_MMAP_THRESHOLD_=1048576``.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

__all__ = ["limit_heap_fragmentation", "release_free_memory"]

_M_MMAP_THRESHOLD = -3          # glibc mallopt parameter
_DONE = False


def limit_heap_fragmentation(threshold: int = 1 << 20) -> bool:
    """Fix glibc's mmap threshold (bytes). Returns True if applied (glibc found), else False.
    Idempotent; not collective."""
    global _DONE
    if _DONE:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, int(threshold)))
    except (OSError, AttributeError):
        ok = False
    if ok:
        _DONE = True
        log.debug("malloc mmap threshold fixed at %d bytes", threshold)
    return ok


def release_free_memory() -> bool:
    """Return the heap's free pages to the system (glibc ``malloc_trim(0)``). Fixing the mmap
    threshold alone was not enough: measured on a 2 × 3 scene 2 with 500-fibril RVEs, RSS grew
    from 422 to 1226 MB over 22 steps with it, and fell back to 127 MB after each trim. The
    coupler calls this after every micro sweep (a few ms). Returns False where unavailable."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)
        return True
    except (OSError, AttributeError):
        return False
