"""The surface conv on a hand-computed configuration."""

from __future__ import annotations

import math

import pytest
import torch

from fsnet.models.components.gcn3d import SurfaceConv
from fsnet.ops import neighbor_directions


def test_surface_conv_hand_computed():
    # Neighbours of the origin along +x, +y, +z; supports e_x and (e_y + e_z)/sqrt(2):
    # max_j ReLU(cos) = 1 and 1/sqrt(2), summed over the 2 supports.
    pts = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]])
    nbr = torch.tensor([[[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]])
    layer = SurfaceConv(kernels=1, supports=2)
    with torch.no_grad():
        layer.directions.copy_(torch.tensor([[2.0, 0], [0, 3], [0, 3]]))  # normalised at forward
    out = layer(neighbor_directions(pts, nbr), nbr)
    assert out[0, 0, 0].item() == pytest.approx(1 + 1 / math.sqrt(2), abs=1e-6)
    assert (out >= 0).all()
