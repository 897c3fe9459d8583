"""Wall-clock timing helpers of the benchmarks (``experiments/``)."""

from __future__ import annotations

import os
import statistics
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch.utils import flop_counter


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 1) -> tuple[float, float]:
    """(median, min) wall time of ``fn`` in seconds over ``repeats`` calls after ``warmup`` untimed ones
    (the min: the uncontended speed)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def matmul_rate(size: int = 2048, repeats: int = 5, dtype: torch.dtype = torch.float32) -> float:
    """GEMM rate in GFLOP/s (median over repeats) at the current thread count, of ``dtype`` matrices."""
    a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
    return 2 * size**3 / time_call(lambda: a @ b, repeats, warmup=2)[0] / 1e9


@dataclass
class PairedTiming:
    """:func:`time_against_matmul`'s result: wall times of ``fn`` (s) and, per call, its time over the time
    its FLOPs imply at the GEMM rate measured just before it."""

    median: float
    best: float
    median_ratio: float
    best_ratio: float


def time_against_matmul(
    fn: Callable[[], object], flops: float, repeats: int, size: int = 2048, warmup: int = 1
) -> PairedTiming:
    """Time ``fn`` against the fp32 GEMM rate measured right before each call.

    On a shared machine the GEMM rate drifts by tens of percent within minutes, so a rate measured once
    and a time measured later do not form a reliable ratio; each call here is paired with the best of two
    ``size``^3 GEMMs run just before it. Medians and minima are over the pairs.

    Args:
        fn: the work to time.
        flops: floating-point operations ``fn`` does (its implied time is ``flops`` / rate).
        repeats: number of (GEMM, call) pairs.
        size: GEMM size of the rate.
        warmup: untimed calls of ``fn`` first.
    """
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(warmup):
        fn()
    time_call(lambda: a @ b, 1, warmup=1)
    times, ratios = [], []
    for _ in range(repeats):
        gemm = time_call(lambda: a @ b, 2, warmup=0)[1]
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        ratios.append(times[-1] / (flops * gemm / (2 * size**3)))
    return PairedTiming(statistics.median(times), min(times), statistics.median(ratios), min(ratios))


MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::addmm_", "aten::bmm", "aten::baddbmm", "aten::baddbmm_")
"""The profiler names of the matrix products :func:`matmul_seconds` adds up."""


@contextmanager
def _stderr_silenced():
    """Point file descriptor 2 at /dev/null (the profiler's C++ side logs every start and stop there)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)


def matmul_seconds(fn: Callable[[], object]) -> float:
    """Seconds one call of ``fn`` spends in matrix products (``torch.profiler``'s self CPU times of
    :data:`MATMUL_OPS`)."""
    from torch.profiler import profile

    with _stderr_silenced(), profile() as prof:
        fn()
    return sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in MATMUL_OPS) / 1e6


def _same_count_as(op: torch._ops.OpOverloadPacket) -> Callable:
    def count(*args, out_val=None, **kwargs) -> int:
        return flop_counter.flop_registry[op](*args, out_val=out_val, **kwargs)

    count._get_raw = True  # already shape-wrapped: FlopCounterMode must not wrap it again
    return count


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of the matrix products and convolutions ``fn`` runs (``torch.utils.flop_counter``), the
    in-place forms ``addmm_`` / ``baddbmm_`` included (the counter's table knows only the out-of-place ones)."""
    aten = torch.ops.aten
    counter = flop_counter.FlopCounterMode(
        display=False,
        custom_mapping={aten.addmm_: _same_count_as(aten.addmm), aten.baddbmm_: _same_count_as(aten.baddbmm)},
    )
    with counter:
        fn()
    return counter.get_total_flops()
