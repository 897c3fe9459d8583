"""Farthest-point sampling (against a loop), the pooling layers' choice of points, the Z-order curve."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import farthest_point_sample, pool_sample_indices, spatial_order


def test_farthest_point_sample_matches_loop_and_ignores_order(cloud):
    pts = cloud(1, 30, 3, torch.float64)
    got = farthest_point_sample(pts, 6)[0].tolist()
    p = pts[0]
    chosen = [int(((p - p.mean(0)) ** 2).sum(1).argmax())]
    for _ in range(5):
        dist = torch.stack([((p - p[c]) ** 2).sum(1) for c in chosen]).min(0)[0]
        chosen.append(int(dist.argmax()))
    assert got == chosen
    perm = torch.randperm(30, generator=torch.Generator().manual_seed(0))
    again = farthest_point_sample(pts[:, perm], 6)[0]
    assert sorted(perm[again].tolist()) == sorted(chosen)


def test_pool_sample_indices_modes(cloud):
    pts = cloud(2, 40)
    assert pool_sample_indices(pts, 10, "stride")[0].tolist() == list(range(0, 40, 4))
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    a, b = pool_sample_indices(pts, 10, "random", g1), pool_sample_indices(pts, 10, "random", g2)
    assert torch.equal(a, b) and a.unique(dim=1).shape[1] == 10
    assert not torch.equal(a[0], a[1])  # each batch element draws its own subset
    assert not torch.equal(a, pool_sample_indices(pts, 10, "random", torch.Generator().manual_seed(2)))
    with pytest.raises(ValueError, match="expected one of"):
        pool_sample_indices(pts, 10, "grid")
    with pytest.raises(ValueError, match="1 <= m <= N"):
        pool_sample_indices(pts, 41, "stride")


def test_spatial_order_is_a_permutation(cloud):
    order = spatial_order(cloud(3, 33))
    assert torch.equal(order.sort(dim=1)[0], torch.arange(33).expand(3, 33))


def test_spatial_order_follows_the_morton_code():
    # A 2 x 2 x 2 grid: the Z-order interleaves the bits x (lowest), y, z, so it visits x fastest.
    grid = torch.tensor([[x, y, z] for z in (0.0, 1.0) for y in (0.0, 1.0) for x in (0.0, 1.0)])
    perm = torch.randperm(8, generator=torch.Generator().manual_seed(0))
    got = spatial_order(grid[perm].unsqueeze(0))[0]
    assert torch.equal(grid[perm][got], grid)
