"""The nearest reference point of every query point (both backends), against brute force."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import nearest_index


def test_nearest_index_matches_cdist(cloud):
    a, b = cloud(2, 40, 1), cloud(2, 9, 2)
    assert torch.equal(nearest_index(a, b), torch.cdist(a, b).argmin(dim=2))


@pytest.mark.usefixtures("needs_native")
@pytest.mark.parametrize("threads", [1, 2])
def test_native_nearest_matches_brute_force(threads):
    g = torch.Generator().manual_seed(8)
    query, reference = torch.randn(3, 150, 3, generator=g), torch.randn(3, 37, 3, generator=g)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = nearest_index(query, reference, backend="native")
    finally:
        torch.set_num_threads(before)
    assert torch.equal(got, torch.cdist(query.double(), reference.double()).argmin(dim=2))
    assert torch.equal(got, nearest_index(query, reference, backend="torch"))


@pytest.mark.usefixtures("needs_native")
def test_native_nearest_ties_give_the_lower_index():
    reference = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0], [2.0, 0, 0], [4.0, 0, 0]]])
    query = torch.tensor([[[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]]])  # 1 is as near 0 as 1; 3 as 1, 2, 3
    assert nearest_index(query, reference, backend="native")[0].tolist() == [0, 1, 1]
