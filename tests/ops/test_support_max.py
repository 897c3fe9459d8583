"""The 3DGC neighbour max: the chunked torch formulation against the formula on the full (B, N, k, S*C) tensor
(values, gradients, ties), the native kernel against the float64 torch formulation (values, gradients,
threads, ties)."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops import gather_points, knn, neighbor_directions, spatial_order, support_max


def naive_support_max(d, kernel, nbr, s, feats=None):
    """Straightforward formula on the full (B, N, k, S*C) tensor."""
    b, n, k, _ = d.shape
    theta = torch.relu(d @ kernel)
    if feats is not None:
        theta = theta * gather_points(feats, nbr)
    return theta.view(b, n, k, s, -1).max(dim=2)[0].sum(dim=2)


def _graph(b, n, k, seed):
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(b, n, 3, generator=g) * 0.05
    nbr = knn(pts, k)
    return nbr, neighbor_directions(pts, nbr), g


# ------------------------------------------------------------------------------------- torch formulation


@pytest.mark.parametrize("with_features", [False, True])
@pytest.mark.parametrize("chunk", [37, 1 << 17])
def test_support_max_matches_naive_values_and_grads(cloud, with_features, chunk):
    pts = cloud(2, 40, 4, torch.float64)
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


def test_support_max_gradcheck(cloud):
    pts = cloud(1, 16, 5, torch.float64)
    nbr = knn(pts, 4)
    d = neighbor_directions(pts, nbr)
    kernel = torch.randn(3, 6, dtype=torch.float64, requires_grad=True)
    feats = torch.randn(1, 16, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda k, f: support_max(d, k, nbr, 2, f, chunk_elems=50), (kernel, feats)
    )
    assert torch.autograd.gradcheck(lambda k: support_max(d, k, nbr, 2, None, chunk_elems=50), (kernel,))


@pytest.mark.parametrize("with_features", [False, True])
def test_support_max_ties_from_duplicate_points_share_the_gradient(cloud, with_features):
    # Sampling with replacement duplicates points, and duplicated neighbours tie exactly. The kernel gradient
    # must equal the single-winner one (not a multiple), the feature gradient summed over copies likewise.
    base = cloud(1, 10, 6, torch.float64)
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


# ----------------------------------------------------------------------------------------- native kernel


@pytest.mark.usefixtures("needs_native")
@pytest.mark.parametrize("with_features", [False, True])
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("c", [7, 31])
def test_native_matches_the_float64_torch_formulation_values_and_grads(with_features, threads, c):
    # The float64 torch formulation is checked against the formula itself above. S*C = 21 runs only the
    # kernel's scalar column loop; 93 = 64 + 16 + 13 runs its wide block, a 16-column block and it.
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


@pytest.mark.usefixtures("needs_native")
def test_native_without_grad_saves_nothing_and_agrees():
    nbr, d, g = _graph(2, 40, 5, seed=2)
    kernel = torch.randn(3, 8, generator=g).requires_grad_()
    feats = torch.randn(2, 40, 8, generator=g)
    with torch.no_grad():
        a = support_max(d, kernel, nbr, 2, feats, backend="native")
    assert torch.allclose(a, support_max(d, kernel, nbr, 2, feats, backend="torch"), atol=1e-6)


@pytest.mark.usefixtures("needs_native")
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


def test_the_default_chunk_is_cache_sized_on_the_cpu_and_memory_sized_elsewhere(monkeypatch):
    """A GPU takes the torch formulation (the native kernels are CPU-only); with the CPU's cache-sized chunks it
    would issue thousands of small launches per forward, so off the CPU the chunks are large."""
    import sys

    from fsnet.ops import ACCELERATOR_CHUNK_ELEMS, DEFAULT_CHUNK_ELEMS, chunk_elements

    assert chunk_elements(torch.device("cpu")) == DEFAULT_CHUNK_ELEMS
    assert chunk_elements(torch.device("meta")) == ACCELERATOR_CHUNK_ELEMS >= 64 * DEFAULT_CHUNK_ELEMS
    module = sys.modules["fsnet.ops.support_max"]
    chosen = []

    def record(dirs, kernel, feats, neighbors, num_supports, chunk_elems):
        chosen.append(chunk_elems)
        return dirs.new_empty(dirs.shape[0], kernel.shape[1] // num_supports)

    monkeypatch.setattr(module.ChunkedSupportMax, "apply", record)
    b, n, k, s, c = 2, 16, 4, 3, 5
    for device in ("cpu", "meta"):  # meta: a device that is not the CPU, without needing one
        d = torch.randn(b, n, k, 3).to(device)
        kernel = torch.randn(3, s * c).to(device)
        nbr = torch.zeros(b, n, k, dtype=torch.long).to(device)
        support_max(d, kernel, nbr, s, backend="torch")
    support_max(d, kernel, nbr, s, backend="torch", chunk_elems=99)  # an explicit size wins
    assert chosen == [DEFAULT_CHUNK_ELEMS, ACCELERATOR_CHUNK_ELEMS, 99]


def test_reduced_precision_features_are_widened_and_take_the_native_kernel():
    """Under bfloat16 autocast the support features arrive as bfloat16; the neighbour max runs in float32 on the
    native kernel (backend 'native' would refuse anything it cannot run) and equals it on the widened input."""
    nbr, d, g = _graph(2, 30, 5, seed=3)
    s, c = 2, 4
    kernel = torch.nn.functional.normalize(torch.randn(3, s * c, generator=g), dim=0)
    feats = torch.randn(2, 30, s * c, generator=g).bfloat16()
    centre = torch.randn(2, 30, c, generator=g).bfloat16()
    out = support_max(d, kernel, nbr, s, feats, backend="native", centre=centre)
    expected = support_max(d, kernel, nbr, s, feats.float(), backend="native", centre=centre.float())
    assert out.dtype == torch.float32 and torch.equal(out, expected)
