"""Fixtures shared by the test folders: small point clouds, the native kernels."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import native_kernel_error


@pytest.fixture
def cloud():
    """``make(b=2, n=64, seed=0, dtype=float32)``: (b, n, 3) Gaussian points, 5 cm spread, about 0.7 m away."""

    def make(b=2, n=64, seed=0, dtype=torch.float32):
        g = torch.Generator().manual_seed(seed)
        return (torch.randn(b, n, 3, generator=g) * 0.05 + torch.tensor([0.1, -0.05, 0.7])).to(dtype)

    return make


@pytest.fixture
def needs_native():
    """Skip the test unless the compiled kernels of :mod:`fsnet.ops.native` build here."""
    error = native_kernel_error()
    if error is not None:
        pytest.skip(f"native kernel not buildable here: {error}")

