"""Unit vectors and the unit directions to the neighbours."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fsnet.ops import knn, neighbor_directions, unit_vectors


def test_unit_vectors_match_normalize_and_keep_zero():
    x = torch.randn(4, 5, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    x[1, 2] = 0.0
    assert torch.allclose(unit_vectors(x), F.normalize(x, dim=-1), atol=1e-12)
    assert torch.allclose(unit_vectors(x, dim=0), F.normalize(x, dim=0), atol=1e-12)
    assert torch.equal(unit_vectors(x)[1, 2], torch.zeros(3, dtype=torch.float64))


def test_neighbor_directions_unit_and_zero_for_duplicates(cloud):
    pts = cloud(1, 20)
    pts[0, 1] = pts[0, 0]  # a duplicate point: its direction to the original is the zero vector
    nbr = knn(pts, 4)
    d = neighbor_directions(pts, nbr)
    norms = d.norm(dim=-1)
    assert torch.allclose(norms[norms > 0], torch.ones(()), atol=1e-6)
    assert nbr[0, 0, 0] == 1 and norms[0, 0, 0] == 0
    want = (pts[0, nbr[0, 3, 2]] - pts[0, 3]) / (pts[0, nbr[0, 3, 2]] - pts[0, 3]).norm()
    assert torch.allclose(d[0, 3, 2], want, atol=1e-6)
