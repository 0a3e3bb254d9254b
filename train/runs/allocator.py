"""Keep freed tensor memory for reuse (glibc): a process-wide setting that speeds up batched steps on CPU.

PyTorch's CPU tensors come from ``malloc``. glibc serves blocks above its mmap threshold
(128 KiB at start) with fresh ``mmap`` pages and returns them to the system on ``free``, so a
step that makes a few dozen state-sized temporaries (an RK4 field step at batch 4096 makes
about 20 of 344 KiB) pays a page fault per page of each one, every step. glibc raises the
threshold by itself once a large block is freed, which is why such a step can run 2-3x faster
later in a process than at its start. Raising it up front makes the fast state the
deterministic one. (Preloading jemalloc or tcmalloc, as PyTorch's CPU tuning guide suggests,
has the same effect.)
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
GLIBC_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc refuses larger values on 64-bit


def reuse_freed_memory(threshold: int = GLIBC_MMAP_THRESHOLD_MAX) -> bool:
    """Serve blocks up to ``threshold`` bytes from the heap and keep freed memory for reuse.

    Returns ``True`` if the C library accepted the setting (glibc), ``False`` elsewhere (the call
    is then a no-op). It affects the whole process, so applications, not libraries, should call
    it: ``python -m bench`` and the experiment commands do.
    """
    if not isinstance(threshold, int) or not 0 < threshold <= GLIBC_MMAP_THRESHOLD_MAX:
        raise ValueError(f"`threshold` must be an int in (0, {GLIBC_MMAP_THRESHOLD_MAX}] bytes, got {threshold!r}")
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, threshold)) and bool(mallopt(M_TRIM_THRESHOLD, 2 * threshold))
