"""The benchmarks' FLOP count: in-place matrix products count like their out-of-place forms."""

from __future__ import annotations

import torch

from fsnet.utils.timing import count_flops


def test_count_flops_includes_in_place_products():
    a, b, c = torch.randn(10, 20), torch.randn(20, 30), torch.zeros(10, 30)
    ba, bb, bc = torch.randn(2, 10, 20), torch.randn(2, 20, 30), torch.zeros(2, 10, 30)
    out_of_place = count_flops(lambda: (torch.addmm(c, a, b), torch.baddbmm(bc, ba, bb)))
    in_place = count_flops(lambda: (c.clone().addmm_(a, b), bc.clone().baddbmm_(ba, bb)))
    assert out_of_place == in_place == 2 * 10 * 20 * 30 * 3
