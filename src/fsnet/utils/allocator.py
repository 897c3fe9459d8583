"""Keep freed memory in the process heap (glibc malloc), so that large tensors stop page-faulting.

By default glibc serves every allocation above a threshold (at most 32 MiB) with fresh ``mmap`` pages and
returns them on free, so a forward pass whose activations are larger (batch 32 at paper widths: 130 MB per
head layer) pays a page fault per 4 KiB page on every call; ``sys`` time, not compute. Raising the mmap and
trim thresholds makes malloc reuse the freed heap instead, as PyTorch's CPU tuning guide achieves with
jemalloc or tcmalloc. Measured (``experiments/bench_shape_net.py``, 2 threads): batch-32 forward 53 -> 39
ms per object, paper-width training step 5.6 -> 4.5 s. The cost: the process keeps its peak heap.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
DEFAULT_RETAIN_BYTES = 1 << 30
"""Allocations up to this size come from the heap instead of fresh mmap pages."""


def retain_freed_memory(max_bytes: int = DEFAULT_RETAIN_BYTES) -> bool:
    """Set glibc's mmap/trim thresholds (process-wide). Returns whether it applied (False off glibc)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    # Trim threshold -1 (as size_t: the maximum): never give the top of the heap back.
    return bool(mallopt(M_MMAP_THRESHOLD, int(max_bytes))) and bool(mallopt(M_TRIM_THRESHOLD, -1))
