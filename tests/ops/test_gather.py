"""Rows of batched tensors by per-batch-element indices, against a loop."""

from __future__ import annotations

import torch

from fsnet.ops import flat_index, gather_points


def test_gather_points_matches_a_loop():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 11, 4, generator=g)
    index = torch.randint(0, 11, (3, 5, 2), generator=g)
    want = torch.stack([x[b][index[b]] for b in range(3)])
    assert torch.equal(gather_points(x, index), want)


def test_flat_index_addresses_the_flattened_rows():
    index = torch.tensor([[0, 4], [1, 2], [3, 3]])
    assert flat_index(index, 5).tolist() == [[0, 4], [6, 7], [13, 13]]
