"""PointFeatures: the per-resolution projection equals the matmul on the dense, upsampled feature; at
inference on the native kernels the gathered sum and the ReLU run fused."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.gcn3d import GCN3DEncoder, point_features
from fsnet.ops import gather_sum_


def test_project_equals_dense_matmul(cloud, small_encoder):
    enc = small_encoder()
    out = enc(cloud(2, 128, 13, torch.float64))
    w1 = torch.randn(7, out.channels, dtype=torch.float64)
    w2 = torch.randn(5, out.channels, dtype=torch.float64)
    bias = torch.randn(2, 7, dtype=torch.float64)
    assert torch.allclose(out.project(w1), out.dense() @ w1.t(), atol=1e-10)
    assert torch.allclose(out.project(w1, biases=bias), out.dense() @ w1.t() + bias[:, None], atol=1e-10)
    for m in (5, 20, 300):  # fewer points than level 2 / between / more than level 0
        idx = torch.randint(0, 128, (2, m), generator=torch.Generator().manual_seed(m))
        got = out.project([w1, w2], idx, [bias, None])
        assert got[0].requires_grad  # the encoder's features carry gradients: the concatenating path
        assert torch.allclose(got[0], out.dense(idx) @ w1.t() + bias[:, None], atol=1e-10)
        assert torch.allclose(got[1], out.dense(idx) @ w2.t(), atol=1e-10)
        with torch.no_grad():  # inference writes the tables in place
            fast = out.project([w1, w2], idx, [bias, None])
        assert all(torch.allclose(a, b, atol=1e-12) for a, b in zip(fast, got, strict=True))
    with pytest.raises(ValueError, match="expected weight"):
        out.project(w1[:, :-1])


@pytest.mark.usefixtures("needs_native")
@pytest.mark.parametrize("index_points", [None, 100])
def test_project_with_relu_fuses_at_inference_and_agrees(index_points):
    # float32, native kernels: without autograd the gathered sum and the ReLU run in the fused kernel.
    enc = GCN3DEncoder(widths=(16, 16, 32, 32, 64)).eval()
    g = torch.Generator().manual_seed(10)
    feats = enc(torch.randn(2, 128, 3, generator=g))
    w, bias = torch.randn(9, feats.channels, generator=g), torch.randn(2, 9, generator=g)
    idx = None if index_points is None else torch.randint(0, 128, (2, index_points), generator=g)
    want = torch.relu(feats.dense(idx) @ w.t() + bias[:, None])
    calls = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(point_features, "gather_sum_", lambda *a: calls.append(1) or gather_sum_(*a))
        with torch.no_grad():
            fused = feats.project(w, idx, bias, relu=True)
        assert calls, "the fused kernel was not used"
        autograd = feats.project(w, idx, bias, relu=True)  # the features carry gradients: torch ops
        assert len(calls) == 1
    assert torch.allclose(fused, want, atol=1e-4) and torch.allclose(autograd, want, atol=1e-4)
