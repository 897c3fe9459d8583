"""The compiled CPU kernels of the 3DGC layers: the neighbour max (same values and gradients as the formula,
the torch formulation and the whole network; threads), kNN and the nearest reference point (brute force);
the backend switch and its fallback."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.components import gcn3d_native
from fsnet.models.components.fsnet_net import FSNet
from fsnet.models.components.gcn3d import knn, nearest_index, neighbor_directions, support_max
from fsnet.models.components.gcn3d_native import native_kernel_error

pytestmark = pytest.mark.skipif(
    native_kernel_error() is not None, reason=f"native kernel not buildable here: {native_kernel_error()}"
)


def _graph(b, n, k, seed):
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(b, n, 3, generator=g) * 0.05
    nbr = knn(pts, k)
    return nbr, neighbor_directions(pts, nbr), g


@pytest.mark.parametrize("with_features", [False, True])
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("c", [7, 31])
def test_native_matches_the_float64_torch_formulation_values_and_grads(with_features, threads, c):
    # The float64 torch formulation is checked against the formula itself in test_gcn3d.py. S*C = 21 runs
    # only the kernel's scalar column loop; 93 = 64 + 16 + 13 runs its wide block, a 16-column block and it.
    b, n, k, s = 3, 50, 6, 3
    nbr, d, g = _graph(b, n, k, seed=1)
    # With features, also the graph conv's centre term, which the kernel adds on the fly.
    kernel = torch.nn.functional.normalize(torch.randn(3, s * c, generator=g), dim=0).requires_grad_()
    inputs = [kernel]
    if with_features:
        inputs += [torch.randn(b, n, s * c, generator=g), torch.randn(b, n, c, generator=g)]
    inputs = [t.requires_grad_() for t in inputs]

    def run(kernel, feats=None, centre=None, **kw):
        return support_max(d.to(kernel.dtype), kernel, nbr, s, feats, centre=centre, **kw)

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = run(*inputs, backend="native")
        ref_inputs = [t.detach().double().requires_grad_() for t in inputs]
        want = run(*ref_inputs, backend="torch")
        assert torch.allclose(got.double(), want, atol=1e-5)
        grad_out = torch.randn(got.shape, generator=g)
        for a, w in zip(
            torch.autograd.grad(got, inputs, grad_out),
            torch.autograd.grad(want, ref_inputs, grad_out.double()),
            strict=True,
        ):
            assert torch.allclose(a.double(), w, atol=1e-5), (a - w).abs().max()
    finally:
        torch.set_num_threads(before)


def test_native_without_grad_saves_nothing_and_agrees():
    nbr, d, g = _graph(2, 40, 5, seed=2)
    kernel = torch.randn(3, 8, generator=g).requires_grad_()
    feats = torch.randn(2, 40, 8, generator=g)
    with torch.no_grad():
        a = support_max(d, kernel, nbr, 2, feats, backend="native")
    assert torch.allclose(a, support_max(d, kernel, nbr, 2, feats, backend="torch"), atol=1e-6)


def test_native_ties_give_the_same_kernel_gradient_and_feature_total():
    # Duplicated points tie exactly; the kernel credits one winner where the torch formulation shares, so
    # the per-copy feature gradients differ but their sums (and the kernel gradient) are the same.
    g = torch.Generator().manual_seed(0)
    base = torch.randn(1, 10, 3, generator=g) * 0.05
    nbr = knn(torch.cat([base, base], dim=1), 5)
    d = neighbor_directions(torch.cat([base, base], dim=1), nbr)
    kernel = torch.randn(3, 4, generator=g).requires_grad_()
    f = torch.rand(1, 10, 4, generator=g) + 0.5
    feats = torch.cat([f, f], dim=1).requires_grad_()
    grads = {}
    for backend in ("native", "torch"):
        out = support_max(d, kernel, nbr, 2, feats, backend=backend)
        grads[backend] = torch.autograd.grad(out.sum(), [kernel, feats])
    (kn, fn), (kt, ft) = grads["native"], grads["torch"]
    assert torch.allclose(kn, kt, atol=1e-5)
    assert torch.allclose(fn[0, :10] + fn[0, 10:], ft[0, :10] + ft[0, 10:], atol=1e-5)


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


@pytest.mark.parametrize("relu", [False, True])
def test_native_gather_sum_adds_the_gathered_rows_in_place(relu):
    g = torch.Generator().manual_seed(9)
    out, table = torch.randn(40, 37, generator=g), torch.randn(11, 37, generator=g)  # 37: a scalar tail
    index = torch.randint(0, 11, (40, 3), generator=g)
    want = out + torch.nn.functional.embedding_bag(index, table, mode="sum")
    got = gcn3d_native.native_gather_sum_(out, table, index, relu)
    assert got is out
    assert torch.allclose(out, want.clamp_min(0) if relu else want, atol=1e-6)
    before = out.clone()
    with pytest.raises(RuntimeError, match="out of range"):
        gcn3d_native.native_gather_sum_(out, table, index.clone().fill_(11), relu)
    assert torch.equal(out, before)  # checked before anything is written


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
        mp.setattr("fsnet.models.components.gcn3d.native_gather_sum_",
                   lambda *a: calls.append(1) or gcn3d_native.native_gather_sum_(*a))  # fmt: skip
        with torch.no_grad():
            fused = feats.project(w, idx, bias, relu=True)
        assert calls, "the fused kernel was not used"
        autograd = feats.project(w, idx, bias, relu=True)  # the features carry gradients: torch ops
        assert len(calls) == 1
    assert torch.allclose(fused, want, atol=1e-4) and torch.allclose(autograd, want, atol=1e-4)


@pytest.mark.parametrize("threads", [1, 2])
def test_native_knn_matches_brute_force(threads):
    g = torch.Generator().manual_seed(7)
    pts = torch.randn(3, 70, 3, generator=g)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = knn(pts, 9, backend="native")
    finally:
        torch.set_num_threads(before)
    d = torch.cdist(pts.double(), pts.double())
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    assert torch.equal(got, d.topk(9, dim=2, largest=False).indices)
    assert torch.equal(got, knn(pts, 9, backend="torch"))


def test_native_knn_ties_keep_the_lower_index_first():
    # A 1D lattice: the neighbours at distance 1 are i - 1 and i + 1, in that order.
    pts = torch.zeros(1, 6, 3)
    pts[0, :, 0] = torch.arange(6.0)
    got = knn(pts, 2, backend="native")[0]
    assert got[2].tolist() == [1, 3] and got[0].tolist() == [1, 2]


@pytest.mark.parametrize("threads", [1, 2])
def test_native_nearest_matches_brute_force(threads):
    g = torch.Generator().manual_seed(8)
    query, reference = torch.randn(3, 150, 3, generator=g), torch.randn(3, 37, 3, generator=g)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = nearest_index(query, reference, backend="native")
    finally:
        torch.set_num_threads(before)
    assert torch.equal(got, torch.cdist(query.double(), reference.double()).argmin(dim=2))
    assert torch.equal(got, nearest_index(query, reference, backend="torch"))


def test_native_nearest_ties_give_the_lower_index():
    reference = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0], [2.0, 0, 0], [4.0, 0, 0]]])
    query = torch.tensor([[[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]]])  # 1 is as near 0 as 1; 3 as 1, 2, 3
    assert nearest_index(query, reference, backend="native")[0].tolist() == [0, 1, 1]


def test_backend_errors_and_fallback(monkeypatch):
    nbr, d, g = _graph(1, 20, 4, seed=4)
    kernel = torch.randn(3, 4, generator=g)
    with pytest.raises(ValueError, match="backend"):
        support_max(d, kernel, nbr, 2, backend="fast")
    with pytest.raises(ValueError, match="float32 CPU"):
        support_max(d.double(), kernel.double(), nbr, 2, backend="native")
    with pytest.raises(ValueError, match="backend"):
        FSNet.tiny(kernel_backend="gpu")
    want = support_max(d, kernel, nbr, 2, backend="torch")
    monkeypatch.setattr(gcn3d_native, "_load", lambda: (None, "no C++ compiler"))
    assert torch.allclose(support_max(d, kernel, nbr, 2, backend="auto"), want)  # falls back to torch ops
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler"):
        support_max(d, kernel, nbr, 2, backend="native")
    pts = torch.randn(1, 20, 3, generator=g)
    assert torch.equal(knn(pts, 4, backend="auto"), knn(pts, 4, backend="torch"))
    assert torch.equal(nearest_index(pts, pts[:, :5], backend="auto"), nearest_index(pts, pts[:, :5], "torch"))
