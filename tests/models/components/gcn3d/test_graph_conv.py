"""The graph conv against the formula: centre term plus the neighbour max of one linear map's supports."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.gcn3d import GraphConv
from fsnet.ops import gather_points, knn, neighbor_directions


def test_graph_conv_is_centre_plus_support_max_of_one_linear_map(cloud):
    pts = cloud(1, 20, 7, torch.float64)
    nbr = knn(pts, 5)
    d = neighbor_directions(pts, nbr)
    layer = GraphConv(4, 3, supports=2).double()
    x = torch.randn(1, 20, 4, dtype=torch.float64)
    lin = x @ layer.weight.t() + layer.bias
    # The neighbour max written out on the full (B, N, k, S*C) tensor.
    theta = torch.relu(d @ layer.unit_directions()) * gather_points(lin[..., 3:], nbr)
    want = lin[..., :3] + theta.view(1, 20, 5, 2, 3).max(dim=2)[0].sum(dim=2)
    assert torch.allclose(layer(d, nbr, x), want, atol=1e-12)
    with pytest.raises(ValueError, match="expected features"):
        layer(d, nbr, x[..., :3])
