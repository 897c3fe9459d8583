"""The whole network on the native kernels: same outputs and gradients as on torch ops; the fused projection."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.fsnet_net import FSNet
from fsnet.ops import gather_sum_

pytestmark = pytest.mark.usefixtures("needs_native")


def _tiny(backend, **kw):
    torch.manual_seed(0)
    model = FSNet.tiny(kernel_backend=backend, **kw)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    return model


@pytest.mark.parametrize("train", [False, True])
def test_network_outputs_and_gradients_equal_across_backends(train):
    g = torch.Generator().manual_seed(3)
    pts = torch.randn(3, 256, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    cat = torch.randint(0, 6, (3,), generator=g)
    mask = torch.rand(3, 256, generator=g) < 0.5
    outs, grads = {}, {}
    for backend in ("native", "torch"):
        model = _tiny(backend).train(train)
        torch.manual_seed(5)
        out = model(pts, cat, mask if train else None)
        loss = sum(out[k].square().mean() for k in ("seg_logits", "recon", "green", "red", "t_residual"))
        outs[backend], grads[backend] = out, torch.autograd.grad(loss, list(model.parameters()))
    for k in ("seg_logits", "recon", "green", "red", "t_residual", "size_residual"):
        assert torch.allclose(outs["native"][k], outs["torch"][k], atol=1e-4), k
    for a, b in zip(grads["native"], grads["torch"], strict=True):
        # float32 rounding, amplified by batch statistics over 3 objects: 1e-3 of the largest gradient
        assert torch.allclose(a, b, atol=2e-3 * max(1.0, b.abs().max().item())), (a - b).abs().max()


@pytest.mark.parametrize("rot_coords", [False, True])
def test_network_inference_without_autograd_equals_across_backends(rot_coords):
    # Without autograd the native backend fuses the heads' gathers (the deployment copy too).
    g = torch.Generator().manual_seed(4)
    pts = torch.randn(3, 256, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    cat = torch.randint(0, 6, (3,), generator=g)
    outs = {}
    with torch.no_grad():
        for backend in ("native", "torch"):
            model = _tiny(backend, rot_coords=rot_coords).eval()
            outs[backend], outs[backend + " deployed"] = model(pts, cat), model.fused_for_inference()(pts, cat)
    for name in ("native", "native deployed", "torch deployed"):
        for k in ("seg_logits", "recon", "green", "red", "t_residual", "size_residual"):
            assert torch.allclose(outs[name][k], outs["torch"][k], atol=1e-4), (name, k)


@pytest.mark.parametrize("index_points", [None, 100])
def test_project_with_relu_fuses_at_inference_and_agrees(index_points):
    # float32, native kernels: without autograd the gathered sum and the ReLU run in the fused kernel.
    enc = FSNet.tiny().encoder.eval()
    g = torch.Generator().manual_seed(10)
    feats = enc(torch.randn(2, 128, 3, generator=g))
    w, bias = torch.randn(9, feats.channels, generator=g), torch.randn(2, 9, generator=g)
    idx = None if index_points is None else torch.randint(0, 128, (2, index_points), generator=g)
    want = torch.relu(feats.dense(idx) @ w.t() + bias[:, None])
    calls = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("fsnet.models.components.gcn3d.gather_sum_", lambda *a: calls.append(1) or gather_sum_(*a))
        with torch.no_grad():
            fused = feats.project(w, idx, bias, relu=True)
        assert calls, "the fused kernel was not used"
        autograd = feats.project(w, idx, bias, relu=True)  # the features carry gradients: torch ops
        assert len(calls) == 1
    assert torch.allclose(fused, want, atol=1e-4) and torch.allclose(autograd, want, atol=1e-4)


def test_fsnet_rejects_an_unknown_kernel_backend():
    with pytest.raises(ValueError, match="backend"):
        FSNet.tiny(kernel_backend="gpu")
