"""BatchNorm folded into linear maps: per call (trainable modules) and once (FSNet's deployment copy)."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.batchnorm_folding import fold_batchnorms_, fold_into_linear, linear_bn, linear_bn_max
from fsnet.models.components.pointnet import PointMLP


def _randomise_statistics(module: torch.nn.Module, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=g) * 2 - 1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) * 1.5 + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) * 4 - 2)  # negative scales too
            m.bias.data.copy_(torch.rand(m.num_features, generator=g) - 0.5)


def test_batchnorm_folding_equals_batchnorm_in_eval_only():
    g = torch.Generator().manual_seed(6)
    lin, bn = torch.nn.Linear(5, 4), torch.nn.BatchNorm1d(4)
    _randomise_statistics(bn)
    x = torch.randn(16, 5, generator=g)
    for train in (False, True):
        lin.train(train), bn.train(train)
        assert torch.allclose(linear_bn(x, lin, bn), bn(lin(x)), atol=1e-5)


def test_linear_bn_max_is_the_max_over_points_of_linear_bn():
    # Eval mode and a folded-away norm add the bias after the max; training mode cannot (batch statistics).
    g = torch.Generator().manual_seed(7)
    x = torch.randn(3 * 10, 5, generator=g)
    for train in (True, False):
        lin, bn = torch.nn.Linear(5, 4), torch.nn.BatchNorm1d(4)
        _randomise_statistics(bn)  # negative BatchNorm scales: the max of the output, not of x W^T
        lin.train(train), bn.train(train)
        want = bn(lin(x)).view(3, 10, 4).amax(dim=1)
        assert torch.allclose(linear_bn_max(x, lin, bn, 10), want, atol=1e-5)
    identity = fold_into_linear(lin, bn)
    assert torch.allclose(linear_bn_max(x, lin, identity, 10), want, atol=1e-5)


def test_fold_batchnorms_replaces_the_norms_and_keeps_the_outputs():
    mlp = PointMLP(3, (8, 6))
    _randomise_statistics(mlp)
    mlp.eval()
    x = torch.randn(2, 10, 3)
    want = mlp(x)
    fold_batchnorms_(mlp)
    assert all(isinstance(n, torch.nn.Identity) for n in mlp.norms)
    assert torch.allclose(mlp(x), want, atol=1e-5)
    fold_batchnorms_(mlp)  # folding twice changes nothing
    assert torch.allclose(mlp(x), want, atol=1e-5)
    with pytest.raises(ValueError, match="eval mode"):
        fold_batchnorms_(PointMLP(3, (4,)).train())


@pytest.mark.parametrize("rotation_head", ["decoupled", "g2l"])
def test_fused_for_inference_is_a_snapshot_with_the_same_outputs(tiny_fsnet, rotation_head):
    torch.manual_seed(0)
    net = tiny_fsnet(rotation_head=rotation_head, rot_coords=True)
    _randomise_statistics(net, seed=1)
    g = torch.Generator().manual_seed(2)
    points = torch.randn(3, 256, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    category = torch.tensor([0, 3, 5])
    net.eval()
    fused = net.fused_for_inference()
    with torch.no_grad():
        want, got = net(points, category), fused(points, category)
    for key in ("seg_logits", "recon", "green", "red", "t_residual", "size_residual"):
        assert torch.allclose(got[key], want[key], atol=1e-4, rtol=1e-4), key
    head_norms = [m for part in (fused.seg_head, fused.rotation_head, fused.residual) for m in part.modules()
                  if isinstance(m, torch.nn.BatchNorm1d)]
    assert head_norms == []  # all folded; the encoder's norms follow a max and stay
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in net.residual.modules())  # original untouched
    with pytest.raises(RuntimeError, match="for inference"):
        fused.train()(points, category)
