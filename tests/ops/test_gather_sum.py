"""Gathered rows added in place with an optional ReLU (native kernel), against embedding_bag."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import gather_sum_

pytestmark = pytest.mark.usefixtures("needs_native")


@pytest.mark.parametrize("relu", [False, True])
def test_native_gather_sum_adds_the_gathered_rows_in_place(relu):
    g = torch.Generator().manual_seed(9)
    out, table = torch.randn(40, 37, generator=g), torch.randn(11, 37, generator=g)  # 37: a scalar tail
    index = torch.randint(0, 11, (40, 3), generator=g)
    want = out + torch.nn.functional.embedding_bag(index, table, mode="sum")
    got = gather_sum_(out, table, index, relu)
    assert got is out
    assert torch.allclose(out, want.clamp_min(0) if relu else want, atol=1e-6)
    before = out.clone()
    with pytest.raises(RuntimeError, match="out of range"):
        gather_sum_(out, table, index.clone().fill_(11), relu)
    assert torch.equal(out, before)  # checked before anything is written
