"""The 3DGC encoder: shapes and levels, neighbour counts, invariances and equivariances, seeded pooling."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components.gcn3d import GCN3DEncoder


def _random_rotation(seed=0):
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(seed)))
    return q * torch.sign(torch.det(q))


def _layer_outputs(enc, pts):
    out = enc(pts)
    return out.features + [out.global_feature]


def test_encoder_shapes_and_levels(cloud, small_encoder):
    enc = small_encoder()
    out = enc(cloud(2, 128, dtype=torch.float64))
    assert [tuple(f.shape) for f in out.features] == [
        (2, 128, 8),
        (2, 128, 8),
        (2, 32, 16),
        (2, 32, 16),
        (2, 8, 32),
    ]
    assert out.levels == [0, 0, 1, 1, 2] and out.channels == 80
    assert tuple(out.global_feature.shape) == (2, 32)
    assert out.up_index[0] is None and tuple(out.up_index[2].shape) == (2, 128)
    with pytest.raises(ValueError, match="at least"):
        enc(cloud(1, 20, dtype=torch.float64))


def test_encoder_neighbour_count_after_pooling(cloud, small_encoder):
    enc = small_encoder()
    topo = enc.topology(cloud(1, 128, dtype=torch.float64))
    ks = [enc.conv_graph(topo, lvl)[1].shape[-1] for lvl in range(3)]
    assert ks == [10, 4, 1]  # k, then min(k, N_l // 8) with N_l = 32, 8


@pytest.mark.parametrize("sampling", ["stride", "fps"])
def test_encoder_shift_and_scale_invariant(cloud, small_encoder, sampling):
    enc = small_encoder(eval_sampling=sampling)
    pts = cloud(2, 128, 9, torch.float64)
    base = _layer_outputs(enc, pts)
    for moved in (pts + torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64), pts * 3.7, (pts - 0.1) * 0.02):
        for a, b in zip(base, _layer_outputs(enc, moved), strict=True):
            assert torch.allclose(a, b, atol=1e-9)


def test_encoder_not_rotation_invariant(cloud, small_encoder):
    enc = small_encoder()
    pts = cloud(2, 128, 10, torch.float64)
    rotated = pts @ _random_rotation(1).double().t()
    assert (enc(pts).global_feature - enc(rotated).global_feature).abs().max() > 1e-3


def test_encoder_layers_before_pooling_are_permutation_equivariant(cloud, small_encoder):
    # With the default order-dependent 'stride' pooling, equivariance holds up to the first pooling.
    enc = small_encoder()
    pts = cloud(2, 128, 11, torch.float64)
    perm = torch.randperm(128, generator=torch.Generator().manual_seed(3))
    a, b = enc(pts), enc(pts[:, perm])
    for lvl0_a, lvl0_b in zip(a.features[:2], b.features[:2], strict=True):
        assert torch.allclose(lvl0_a[:, perm], lvl0_b, atol=1e-12)


def test_encoder_with_fps_pooling_is_fully_permutation_equivariant(cloud, small_encoder):
    enc = small_encoder(eval_sampling="fps")
    pts = cloud(2, 128, 12, torch.float64)
    perm = torch.randperm(128, generator=torch.Generator().manual_seed(4))
    a, b = enc(pts), enc(pts[:, perm])
    assert torch.allclose(a.dense()[:, perm], b.dense(), atol=1e-12)
    assert torch.allclose(a.global_feature, b.global_feature, atol=1e-12)


def test_encoder_eval_deterministic_and_training_pooling_seeded(cloud, small_encoder):
    enc = small_encoder()
    pts = cloud(2, 128, 14, torch.float64)
    a, b = _layer_outputs(enc, pts), _layer_outputs(enc, pts)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    enc.train()
    k1 = enc.topology(pts, torch.Generator().manual_seed(5)).keep
    k2 = enc.topology(pts, torch.Generator().manual_seed(5)).keep
    k3 = enc.topology(pts, torch.Generator().manual_seed(6)).keep
    assert all(torch.equal(x, y) for x, y in zip(k1, k2, strict=True))
    assert not torch.equal(k1[0], k3[0])


def test_encoder_constructor_errors():
    with pytest.raises(ValueError, match="5 positive widths"):
        GCN3DEncoder(widths=(8, 8, 8))
    with pytest.raises(ValueError, match="deterministic"):
        GCN3DEncoder(eval_sampling="random")
    with pytest.raises(ValueError, match="train_sampling"):
        GCN3DEncoder(train_sampling="voxel")
