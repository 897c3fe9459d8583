"""The benchmarks' timing helpers: FLOP count (in-place matrix products count like their out-of-place forms),
timing against the GEMM rate, time in matrix products."""

from __future__ import annotations

import torch

from fsnet.utils.timing import count_flops, matmul_seconds, time_against_matmul


def test_count_flops_includes_in_place_products():
    a, b, c = torch.randn(10, 20), torch.randn(20, 30), torch.zeros(10, 30)
    ba, bb, bc = torch.randn(2, 10, 20), torch.randn(2, 20, 30), torch.zeros(2, 10, 30)
    out_of_place = count_flops(lambda: (torch.addmm(c, a, b), torch.baddbmm(bc, ba, bb)))
    in_place = count_flops(lambda: (c.clone().addmm_(a, b), bc.clone().baddbmm_(ba, bb)))
    assert out_of_place == in_place == 2 * 10 * 20 * 30 * 3


def test_time_against_matmul_ratio_is_the_time_over_the_implied_time():
    a = torch.randn(256, 256)
    # fn is the GEMM itself: it runs at the rate, so its time is about what its FLOPs imply
    got = time_against_matmul(lambda: a @ a, 2 * 256**3, repeats=5, size=256)
    assert 0.3 < got.median_ratio < 3.0 and got.best_ratio <= got.median_ratio
    assert 0 < got.best <= got.median
    # claiming half the FLOPs doubles the ratio (same calls)
    half = time_against_matmul(lambda: a @ a, 256**3, repeats=5, size=256)
    assert half.median_ratio > 1.2 * got.median_ratio


def test_matmul_seconds_counts_only_matrix_products():
    a = torch.randn(300, 300)
    assert matmul_seconds(lambda: a.exp().sum()) == 0.0
    assert matmul_seconds(lambda: (a @ a, torch.addmm(a, a, a))) > 0.0
