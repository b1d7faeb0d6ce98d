"""Keep freed memory in the process instead of handing it back to the OS.

glibc returns large freed blocks to the kernel at once (mmap above 128 KiB, heap trimming),
so the next array of that size is fresh memory and every page of it faults on first touch.
On virtual machines a fault costs microseconds: planning 100,000 moves spent two thirds of its
time faulting. Real-time loops avoid page faults for the same reason (raise the mmap and trim
thresholds, as the PREEMPT_RT guides advise). The CLI calls :func:`keep_freed_memory` once at
start; library users may call it too. Elsewhere than glibc it does nothing.

:func:`touched_zeros` is the other half: an array a real-time loop will fill, with every page
faulted in before the loop (a recording of a 20 s run faulted in the loop stalled it for 4–7 ms
about every 2 s on this machine).
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: blocks up to this size come from the heap and stay there when freed
_KEEP_BYTES = 256 * 1024 * 1024


@functools.cache
def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds; True if the allocator took the settings."""
    # the process's own symbols (libc's among them): ctypes.util.find_library would run
    # ldconfig in a subprocess, 5-7 ms of every command's start-up
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):   # TypeError: Windows has no CDLL(None)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _KEEP_BYTES) and mallopt(_M_TRIM_THRESHOLD, _KEEP_BYTES))


def touched_zeros(shape, dtype=float) -> np.ndarray:
    """``np.zeros(shape, dtype)`` with every page written now, not on first use in a loop."""
    array = np.zeros(shape, dtype)
    array.fill(0)
    return array
