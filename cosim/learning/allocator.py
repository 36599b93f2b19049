"""glibc's allocator told to keep freed memory for reuse (process-wide; a no-op off glibc).

A forward pass at 100 agents allocates and frees tensors of several MB each (A2A's 10,000 pairs x 64 channels).
glibc serves blocks above its mmap threshold (128 KB, raised only as large blocks are freed) by mmap and gives the
top of its heap back to the system above its trim threshold, so each pass faults its pages in anew: on this
project's 2-core VM, one core, shipped:log took 28-48 ms at 100 agents with the defaults and 20-33 ms with the
thresholds below (the same numbers; 20 and 50 agents unchanged). The cost is memory kept: at most about the trim
threshold of freed heap per process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
TRIM_THRESHOLD_BYTES = 256 << 20  # freed heap kept before any is given back
MMAP_THRESHOLD_BYTES = 64 << 20  # blocks below this come from the heap (reused), not from fresh mmap pages

_done = False


def keep_freed_memory() -> bool:
    """Set the two thresholds once per process; whether they are set (False off glibc)."""
    global _done
    if _done:
        return True
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        _done = bool(libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
                     and libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    except (OSError, AttributeError):
        return False
    return _done
