"""The backend switch: backend names and the tensors the native kernel takes."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import knn, neighbor_directions, support_max, use_native


def _graph():
    g = torch.Generator().manual_seed(4)
    pts = torch.randn(1, 20, 3, generator=g) * 0.05
    nbr = knn(pts, 4)
    return neighbor_directions(pts, nbr), nbr, torch.randn(3, 4, generator=g)


def test_backend_errors():
    d, nbr, kernel = _graph()
    with pytest.raises(ValueError, match="backend"):
        support_max(d, kernel, nbr, 2, backend="fast")
    with pytest.raises(ValueError, match="backend"):
        use_native("gpu", d)


@pytest.mark.usefixtures("needs_native")
def test_native_takes_float32_cpu_tensors_only():
    d, nbr, kernel = _graph()
    with pytest.raises(ValueError, match="float32 CPU"):
        support_max(d.double(), kernel.double(), nbr, 2, backend="native")
    assert use_native("native", d, None) and use_native("auto", d)
    assert not use_native("auto", d.double()) and not use_native("torch", d)
