"""A small float64 3DGC encoder in eval mode, with non-trivial BatchNorm statistics."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.gcn3d import GCN3DEncoder


@pytest.fixture
def small_encoder():
    """``make(**kw)``: GCN3DEncoder(widths=(8, 8, 16, 16, 32), supports=3, **kw), float64, eval mode."""

    def make(**kw):
        torch.manual_seed(0)
        enc = GCN3DEncoder(widths=(8, 8, 16, 16, 32), supports=3, **kw).double()
        # Non-trivial BatchNorm statistics so that eval mode is not the identity.
        for bn in enc.norms:
            bn.running_mean.uniform_(-0.1, 0.1)
            bn.running_var.uniform_(0.5, 2.0)
        return enc.eval()

    return make
