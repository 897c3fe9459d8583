"""3DGC building blocks: neighbour graphs, the chunked neighbour max, layers, encoder invariances."""

from __future__ import annotations

import math

import pytest
import torch

from fsnet.models.components.gcn3d import (
    GCN3DEncoder,
    GraphConv,
    GraphPool,
    SurfaceConv,
    farthest_point_sample,
    gather_points,
    knn,
    nearest_index,
    neighbor_directions,
    pool_sample_indices,
    spatial_order,
    support_max,
)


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


# --------------------------------------------------------------------------------------------- graphs


def test_knn_matches_brute_force_and_excludes_self():
    pts = _cloud(2, 50)
    got = knn(pts, 7)
    d = torch.cdist(pts.double(), pts.double())
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    want = d.argsort(dim=2)[:, :, :7]
    assert torch.equal(got, want)
    assert not (got == torch.arange(50).view(1, 50, 1)).any()


def test_knn_errors():
    with pytest.raises(ValueError, match="1 <= k <= N - 1"):
        knn(_cloud(1, 5), 5)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        knn(torch.zeros(5, 3), 2)


def test_neighbor_directions_unit_and_zero_for_duplicates():
    pts = _cloud(1, 20)
    pts[0, 1] = pts[0, 0]  # a duplicate point: its direction to the original is the zero vector
    nbr = knn(pts, 4)
    d = neighbor_directions(pts, nbr)
    norms = d.norm(dim=-1)
    assert torch.allclose(norms[norms > 0], torch.ones(()), atol=1e-6)
    assert nbr[0, 0, 0] == 1 and norms[0, 0, 0] == 0
    want = (pts[0, nbr[0, 3, 2]] - pts[0, 3]) / (pts[0, nbr[0, 3, 2]] - pts[0, 3]).norm()
    assert torch.allclose(d[0, 3, 2], want, atol=1e-6)


def test_nearest_index_matches_cdist():
    a, b = _cloud(2, 40, 1), _cloud(2, 9, 2)
    assert torch.equal(nearest_index(a, b), torch.cdist(a, b).argmin(dim=2))


def test_farthest_point_sample_matches_loop_and_ignores_order():
    pts = _cloud(1, 30, 3, torch.float64)
    got = farthest_point_sample(pts, 6)[0].tolist()
    p = pts[0]
    chosen = [int(((p - p.mean(0)) ** 2).sum(1).argmax())]
    for _ in range(5):
        dist = torch.stack([((p - p[c]) ** 2).sum(1) for c in chosen]).min(0)[0]
        chosen.append(int(dist.argmax()))
    assert got == chosen
    perm = torch.randperm(30, generator=torch.Generator().manual_seed(0))
    again = farthest_point_sample(pts[:, perm], 6)[0]
    assert sorted(perm[again].tolist()) == sorted(chosen)


def test_pool_sample_indices_modes():
    pts = _cloud(2, 40)
    assert pool_sample_indices(pts, 10, "stride")[0].tolist() == list(range(0, 40, 4))
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    a, b = pool_sample_indices(pts, 10, "random", g1), pool_sample_indices(pts, 10, "random", g2)
    assert torch.equal(a, b) and a.unique(dim=1).shape[1] == 10
    assert not torch.equal(a[0], a[1])  # each batch element draws its own subset
    assert not torch.equal(a, pool_sample_indices(pts, 10, "random", torch.Generator().manual_seed(2)))
    with pytest.raises(ValueError, match="expected one of"):
        pool_sample_indices(pts, 10, "grid")
    with pytest.raises(ValueError, match="1 <= m <= N"):
        pool_sample_indices(pts, 41, "stride")


def test_spatial_order_is_a_permutation():
    order = spatial_order(_cloud(3, 33))
    assert torch.equal(order.sort(dim=1)[0], torch.arange(33).expand(3, 33))


# --------------------------------------------------------------------------------------- support max


@pytest.mark.parametrize("with_features", [False, True])
@pytest.mark.parametrize("chunk", [37, 1 << 17])
def test_support_max_matches_naive_values_and_grads(with_features, chunk):
    pts = _cloud(2, 40, 4, torch.float64)
    nbr = knn(pts, 6)
    d = neighbor_directions(pts, nbr)
    s, c = 3, 5
    kernel = torch.randn(3, s * c, dtype=torch.float64, requires_grad=True)
    feats = torch.randn(2, 40, s * c, dtype=torch.float64, requires_grad=True) if with_features else None
    inputs = [kernel] + ([feats] if with_features else [])
    for order in (None, spatial_order(pts)):
        got = support_max(d, kernel, nbr, s, feats, order=order, chunk_elems=chunk)
        want = naive_support_max(d, kernel, nbr, s, feats)
        assert torch.allclose(got, want, atol=1e-12)
        g = torch.randn_like(got)
        for a, b in zip(
            torch.autograd.grad(got, inputs, g), torch.autograd.grad(want, inputs, g), strict=True
        ):
            assert torch.allclose(a, b, atol=1e-10)


def test_support_max_gradcheck():
    pts = _cloud(1, 16, 5, torch.float64)
    nbr = knn(pts, 4)
    d = neighbor_directions(pts, nbr)
    kernel = torch.randn(3, 6, dtype=torch.float64, requires_grad=True)
    feats = torch.randn(1, 16, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda k, f: support_max(d, k, nbr, 2, f, chunk_elems=50), (kernel, feats)
    )
    assert torch.autograd.gradcheck(lambda k: support_max(d, k, nbr, 2, None, chunk_elems=50), (kernel,))


@pytest.mark.parametrize("with_features", [False, True])
def test_support_max_ties_from_duplicate_points_share_the_gradient(with_features):
    # Sampling with replacement duplicates points, and duplicated neighbours tie exactly. The kernel gradient
    # must equal the single-winner one (not a multiple), the feature gradient summed over copies likewise.
    base = _cloud(1, 10, 6, torch.float64)
    pts = torch.cat([base, base], dim=1)  # point i + 10 duplicates point i
    nbr = knn(pts, 5)
    d = neighbor_directions(pts, nbr)
    kernel = torch.randn(
        3, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    ).requires_grad_()
    feats = None
    if with_features:
        f = torch.rand(1, 10, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) + 0.5
        feats = torch.cat([f, f], dim=1).requires_grad_()
    got = support_max(d, kernel, nbr, 2, feats)
    want = naive_support_max(d, kernel, nbr, 2, feats)
    assert torch.allclose(got, want)
    inputs = [kernel] + ([feats] if with_features else [])
    got_g = torch.autograd.grad(got.sum(), inputs)
    want_g = torch.autograd.grad(want.sum(), inputs)
    assert got_g[0].abs().sum() > 0
    assert torch.allclose(got_g[0], want_g[0], atol=1e-10)
    if with_features:
        gf, wf = got_g[1][0], want_g[1][0]
        assert not torch.allclose(gf, wf)  # ties were present and are shared, not given to the first...
        assert torch.allclose(gf[:10] + gf[10:], wf[:10] + wf[10:], atol=1e-10)  # ...with the same total


def test_support_max_errors():
    d = torch.zeros(1, 4, 2, 3)
    nbr = torch.zeros(1, 4, 2, dtype=torch.long)
    with pytest.raises(ValueError, match="kernel"):
        support_max(d, torch.zeros(3, 7), nbr, 2)
    with pytest.raises(ValueError, match="neighbors"):
        support_max(d, torch.zeros(3, 4), nbr[:, :3], 2)
    with pytest.raises(ValueError, match="support_features"):
        support_max(d, torch.zeros(3, 4), nbr, 2, torch.zeros(1, 4, 5))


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
