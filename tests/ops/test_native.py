"""The compiled extension: when it cannot be built, ``auto`` falls back to torch ops and ``native`` names why."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import knn, native, nearest_index, neighbor_directions, support_max

pytestmark = pytest.mark.usefixtures("needs_native")


def test_fallback_when_the_kernel_cannot_be_built(monkeypatch):
    g = torch.Generator().manual_seed(4)
    pts = torch.randn(1, 20, 3, generator=g) * 0.05
    nbr = knn(pts, 4)
    d = neighbor_directions(pts, nbr)
    kernel = torch.randn(3, 4, generator=g)
    want = support_max(d, kernel, nbr, 2, backend="torch")
    monkeypatch.setattr(native, "_load", lambda: (None, "no C++ compiler"))
    assert native.native_kernel_error() == "no C++ compiler"
    assert torch.allclose(support_max(d, kernel, nbr, 2, backend="auto"), want)  # falls back to torch ops
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler"):
        support_max(d, kernel, nbr, 2, backend="native")
    pts = torch.randn(1, 20, 3, generator=g)
    assert torch.equal(knn(pts, 4, backend="auto"), knn(pts, 4, backend="torch"))
    assert torch.equal(nearest_index(pts, pts[:, :5], backend="auto"), nearest_index(pts, pts[:, :5], "torch"))
