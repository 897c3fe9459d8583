"""k nearest neighbours (both backends) and the squared distance matrix, against brute force."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import knn, squared_distances


def test_squared_distances_match_a_loop(cloud):
    a, b = cloud(2, 7, 1, torch.float64), cloud(2, 5, 2, torch.float64)
    want = torch.tensor([[[((a[i, n] - b[i, m]) ** 2).sum() for m in range(5)] for n in range(7)] for i in range(2)])
    assert torch.allclose(squared_distances(a, b), want.double(), atol=1e-12)


def test_knn_matches_brute_force_and_excludes_self(cloud):
    pts = cloud(2, 50)
    got = knn(pts, 7)
    d = torch.cdist(pts.double(), pts.double())
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    want = d.argsort(dim=2)[:, :, :7]
    assert torch.equal(got, want)
    assert not (got == torch.arange(50).view(1, 50, 1)).any()


def test_knn_errors(cloud):
    with pytest.raises(ValueError, match="1 <= k <= N - 1"):
        knn(cloud(1, 5), 5)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        knn(torch.zeros(5, 3), 2)


@pytest.mark.usefixtures("needs_native")
@pytest.mark.parametrize("threads", [1, 2])
def test_native_knn_matches_brute_force(threads):
    g = torch.Generator().manual_seed(7)
    pts = torch.randn(3, 70, 3, generator=g)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = knn(pts, 9, backend="native")
    finally:
        torch.set_num_threads(before)
    d = torch.cdist(pts.double(), pts.double())
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    assert torch.equal(got, d.topk(9, dim=2, largest=False).indices)
    assert torch.equal(got, knn(pts, 9, backend="torch"))


@pytest.mark.usefixtures("needs_native")
def test_native_knn_ties_keep_the_lower_index_first():
    # A 1D lattice: the neighbours at distance 1 are i - 1 and i + 1, in that order.
    pts = torch.zeros(1, 6, 3)
    pts[0, :, 0] = torch.arange(6.0)
    got = knn(pts, 2, backend="native")[0]
    assert got[2].tolist() == [1, 3] and got[0].tolist() == [1, 2]
