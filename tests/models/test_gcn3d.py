"""3DGC layers and encoder: hand-computed layers, encoder shapes and invariances, the projection."""

from __future__ import annotations

import math

import pytest
import torch

from fsnet.models.components.gcn3d import GCN3DEncoder, GraphConv, GraphPool, SurfaceConv
from fsnet.ops import gather_points, knn, neighbor_directions, pool_sample_indices


def _cloud(b=2, n=64, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(b, n, 3, generator=g) * 0.05 + torch.tensor([0.1, -0.05, 0.7])).to(dtype)


def naive_support_max(d, kernel, nbr, s, feats=None):
    """Straightforward formula on the full (B, N, k, S*C) tensor."""
    b, n, k, _ = d.shape
    theta = torch.relu(d @ kernel)
    if feats is not None:
        theta = theta * gather_points(feats, nbr)
    return theta.view(b, n, k, s, -1).max(dim=2)[0].sum(dim=2)


def _random_rotation(seed=0):
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(seed)))
    return q * torch.sign(torch.det(q))


# -------------------------------------------------------------------------------------------- layers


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


def test_graph_conv_is_centre_plus_support_max_of_one_linear_map():
    pts = _cloud(1, 20, 7, torch.float64)
    nbr = knn(pts, 5)
    d = neighbor_directions(pts, nbr)
    layer = GraphConv(4, 3, supports=2).double()
    x = torch.randn(1, 20, 4, dtype=torch.float64)
    lin = x @ layer.weight.t() + layer.bias
    want = lin[..., :3] + naive_support_max(d, layer.unit_directions(), nbr, 2, lin[..., 3:])
    assert torch.allclose(layer(d, nbr, x), want, atol=1e-12)
    with pytest.raises(ValueError, match="expected features"):
        layer(d, nbr, x[..., :3])


def test_graph_pool_is_max_over_nearest_then_keep():
    pts = _cloud(2, 24, 8)
    nbr = knn(pts, 6)
    feats = torch.randn(2, 24, 5)
    keep = pool_sample_indices(pts, 6, "stride")
    want = gather_points(gather_points(feats, nbr[..., :4]).max(dim=2)[0], keep)
    assert torch.equal(GraphPool(4, 4)(feats, nbr, keep), want)
    with pytest.raises(ValueError, match="need 4 neighbours"):
        GraphPool(4, 4)(feats, nbr[..., :3], keep)


# ------------------------------------------------------------------------------------------- encoder


def _encoder(**kw):
    torch.manual_seed(0)
    enc = GCN3DEncoder(widths=(8, 8, 16, 16, 32), supports=3, **kw).double()
    # Non-trivial BatchNorm statistics so that eval mode is not the identity.
    for bn in enc.norms:
        bn.running_mean.uniform_(-0.1, 0.1)
        bn.running_var.uniform_(0.5, 2.0)
    return enc.eval()


def _layer_outputs(enc, pts):
    out = enc(pts)
    return out.features + [out.global_feature]


def test_encoder_shapes_and_levels():
    enc = _encoder()
    out = enc(_cloud(2, 128, dtype=torch.float64))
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
        enc(_cloud(1, 20, dtype=torch.float64))


def test_encoder_neighbour_count_after_pooling():
    enc = _encoder()
    topo = enc.topology(_cloud(1, 128, dtype=torch.float64))
    ks = [enc.conv_graph(topo, lvl)[1].shape[-1] for lvl in range(3)]
    assert ks == [10, 4, 1]  # k, then min(k, N_l // 8) with N_l = 32, 8


@pytest.mark.parametrize("sampling", ["stride", "fps"])
def test_encoder_shift_and_scale_invariant(sampling):
    enc = _encoder(eval_sampling=sampling)
    pts = _cloud(2, 128, 9, torch.float64)
    base = _layer_outputs(enc, pts)
    for moved in (pts + torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64), pts * 3.7, (pts - 0.1) * 0.02):
        for a, b in zip(base, _layer_outputs(enc, moved), strict=True):
            assert torch.allclose(a, b, atol=1e-9)


def test_encoder_not_rotation_invariant():
    enc = _encoder()
    pts = _cloud(2, 128, 10, torch.float64)
    rotated = pts @ _random_rotation(1).double().t()
    assert (enc(pts).global_feature - enc(rotated).global_feature).abs().max() > 1e-3


def test_encoder_layers_before_pooling_are_permutation_equivariant():
    # With the default order-dependent 'stride' pooling, equivariance holds up to the first pooling.
    enc = _encoder()
    pts = _cloud(2, 128, 11, torch.float64)
    perm = torch.randperm(128, generator=torch.Generator().manual_seed(3))
    a, b = enc(pts), enc(pts[:, perm])
    for lvl0_a, lvl0_b in zip(a.features[:2], b.features[:2], strict=True):
        assert torch.allclose(lvl0_a[:, perm], lvl0_b, atol=1e-12)


def test_encoder_with_fps_pooling_is_fully_permutation_equivariant():
    enc = _encoder(eval_sampling="fps")
    pts = _cloud(2, 128, 12, torch.float64)
    perm = torch.randperm(128, generator=torch.Generator().manual_seed(4))
    a, b = enc(pts), enc(pts[:, perm])
    assert torch.allclose(a.dense()[:, perm], b.dense(), atol=1e-12)
    assert torch.allclose(a.global_feature, b.global_feature, atol=1e-12)


def test_project_equals_dense_matmul():
    enc = _encoder()
    out = enc(_cloud(2, 128, 13, torch.float64))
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


def test_encoder_eval_deterministic_and_training_pooling_seeded():
    enc = _encoder()
    pts = _cloud(2, 128, 14, torch.float64)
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
