"""Keep freed memory in the process so that large CPU tensors do not page-fault on every update.

glibc's malloc serves requests above its mmap threshold (128 KiB, raised
dynamically up to 32 MiB) with a fresh ``mmap`` and returns them with
``munmap`` when they are freed; it also trims the top of the heap back to the
OS. PyTorch's CPU allocator passes every tensor straight to malloc, so each
update re-allocates its large activations (a cpu-preset world-model update has
conv activations of 8 M floats) from pages the kernel has to fault in and zero
again: 73,000 minor page faults per cpu-preset world-model update, about 60 ms of its ~0.52 s
(paper preset: 640,000 faults, ~0.9 s of ~5.8 s). Intel's PyTorch CPU tuning guides recommend
preloading jemalloc or tcmalloc for the same reason.

:func:`retain_freed_memory` asks glibc (``mallopt``) to serve every request
from the heap (``M_MMAP_MAX = 0``) and never to trim it (``M_TRIM_THRESHOLD``
= 2 GiB - 1), so a freed tensor's pages are reused by the next allocation of
that size. The price is that the process keeps its peak heap until it exits,
which is what a training process needs anyway. The benchmark
(benchmarks/train.py) measures both versions of the update under it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1  # glibc malloc.h
M_MMAP_MAX = -4
_TRIM_THRESHOLD_BYTES = 2**31 - 1  # mallopt takes an int


def retain_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse (see the module docstring). Returns whether it took effect.

    A no-op returning False where the C library is not glibc (macOS, musl) or
    mallopt refuses; nothing else in the process changes.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES)) and bool(mallopt(M_MMAP_MAX, 0))
