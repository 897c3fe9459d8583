"""The graph pool against the formula: max over the nearest neighbours, then keep the sampled points."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.gcn3d import GraphPool
from fsnet.ops import gather_points, knn, pool_sample_indices


def test_graph_pool_is_max_over_nearest_then_keep(cloud):
    pts = cloud(2, 24, 8)
    nbr = knn(pts, 6)
    feats = torch.randn(2, 24, 5)
    keep = pool_sample_indices(pts, 6, "stride")
    want = gather_points(gather_points(feats, nbr[..., :4]).max(dim=2)[0], keep)
    assert torch.equal(GraphPool(4, 4)(feats, nbr, keep), want)
    with pytest.raises(ValueError, match="need 4 neighbours"):
        GraphPool(4, 4)(feats, nbr[..., :3], keep)


