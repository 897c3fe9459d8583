"""Wall-clock timing helpers of the benchmarks (``experiments/``)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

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


def matmul_rate(size: int = 2048, repeats: int = 5) -> float:
    """fp32 GEMM rate in GFLOP/s (median over repeats) at the current thread count."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    return 2 * size**3 / time_call(lambda: a @ b, repeats, warmup=2)[0] / 1e9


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
