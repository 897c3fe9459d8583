"""The full FS-Net network: shapes, same maths as the straightforward formulation, invariances, selection."""

from __future__ import annotations

import pytest
import torch

from experiment_scripts import load_experiment
from fsnet.geometry.boxes import box_corners
from fsnet.models.components.fsnet_net import FSNet, count_parameters, predicted_object_mask, select_head_points
from fsnet.models.components.rotation_heads import box_corner_targets, rotation_from_box_corners

N = 256
ABLATIONS = [
    dict(encoder="3dgc", rotation_head="decoupled"),
    dict(encoder="3dgc", rotation_head="g2l"),
    dict(encoder="pointnet", rotation_head="decoupled"),
    dict(encoder="pointnet", rotation_head="g2l"),
]


def _straightforward():
    return load_experiment("bench_shape_net").straightforward_forward


def _inputs(b=3, n=N, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    pts = (torch.randn(b, n, 3, generator=g) * 0.05 + torch.tensor([0.05, -0.02, 0.75])).to(dtype)
    cat = torch.randint(0, 6, (b,), generator=g)
    mask = torch.rand(b, n, generator=g) < 0.45
    return pts, cat, mask


@pytest.fixture
def tiny_model(tiny_fsnet):
    """``make(seed=0, **kw)``: the tiny preset in float64, non-trivial running statistics."""

    def make(seed=0, **kw):
        torch.manual_seed(seed)
        model = tiny_fsnet(**kw).double()
        for m in model.modules():  # non-trivial running statistics so eval mode is a real test
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
        return model

    return make


def _loss(out):
    keys = [
        k
        for k in ("seg_logits", "recon", "green", "red", "corners", "t_residual", "size_residual")
        if k in out
    ]
    return sum((out[k] * torch.linspace(0.5, 1.5, out[k].numel(), dtype=out[k].dtype).view_as(out[k])).sum()
               for k in keys if out[k].requires_grad)  # fmt: skip


@pytest.mark.parametrize("kw", ABLATIONS)
def test_output_shapes(tiny_model, kw):
    model = tiny_model(**kw).eval()
    pts, cat, mask = _inputs()
    out = model(pts, cat, mask)
    b, m = 3, model.num_head_points
    want = {"seg_logits": (b, N, 2), "recon": (b, N, 3), "green": (b, 3), "red": (b, 3), "t_residual": (b, 3),
            "size_residual": (b, 3), "centroid": (b, 3), "translation": (b, 3), "head_index": (b, m),
            "head_mask": (b, N), "global_feature": (b, 64)}  # fmt: skip
    if kw["rotation_head"] == "g2l":
        want.update(corners=(b, 8, 3), rotation=(b, 3, 3))
    assert {k: tuple(v.shape) for k, v in out.items()} == want


@pytest.mark.parametrize(
    "kw", ABLATIONS + [dict(eval_pool_sampling="fps", train_pool_sampling="fps"), dict(rot_coords=True)]
)
@pytest.mark.parametrize("train", [False, True])
def test_fast_equals_straightforward_outputs_and_gradients(tiny_model, kw, train):
    straightforward = _straightforward()
    model = tiny_model(**kw).train(train)
    pts, cat, mask = _inputs(seed=1)
    gt = mask if train else None
    torch.manual_seed(7)  # dropout, pooling and selection draw in the same order in both
    fast = model(pts, cat, gt)
    torch.manual_seed(7)
    ref = straightforward(model, pts, cat, gt)
    assert fast.keys() == ref.keys()
    for k in fast:
        assert torch.allclose(fast[k], ref[k], atol=1e-10, rtol=0), k
    params = [p for p in model.parameters()]
    g_fast = torch.autograd.grad(_loss(fast), params, allow_unused=True)
    g_ref = torch.autograd.grad(_loss(ref), params, allow_unused=True)
    scale = max(g.abs().max().item() for g in g_ref if g is not None)
    for (name, _), a, b in zip(model.named_parameters(), g_fast, g_ref, strict=True):
        assert (a is None) == (b is None), name
        if a is not None:
            assert torch.allclose(a, b, atol=1e-10 * scale, rtol=1e-8), name


@pytest.mark.parametrize("kw", ABLATIONS + [dict(rot_coords=True)])
def test_gradients_reach_all_parameters(tiny_model, kw):
    model = tiny_model(**kw).eval()  # eval: BatchNorm uses running stats, so biases before it get gradients too
    pts, cat, mask = _inputs(seed=2)
    _loss(model(pts, cat, mask)).backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert dead == []


@pytest.mark.parametrize("rot_coords", [False, True])
def test_the_deployed_network_runs_under_bfloat16_autocast_near_its_float32_outputs(tiny_model, rot_coords):
    """Inference in bfloat16 (fsnet.inference.precision): the deployment form's fused gathers and the extra
    coordinate terms of the rotation heads accept the autocast products; the outputs move by the format's
    precision, no more."""
    from fsnet.inference.precision import network_precision, widened

    model = tiny_model(rot_coords=rot_coords).float().eval().fused_for_inference()
    pts, cat, _ = _inputs(seed=5)
    pts = pts.float()
    with torch.inference_mode():
        exact = model(pts, cat)
        with network_precision("bfloat16", pts.device):
            fast = widened(model(pts, cat))
    for key in ("green", "red", "translation", "size_residual"):
        assert fast[key].dtype == torch.float32
        difference = (fast[key] - exact[key]).abs().max()
        assert 0 < difference < 0.05, key


def test_training_step_gradients_finite_and_present(tiny_model):
    model = tiny_model().train()
    pts, cat, mask = _inputs(seed=3)
    _loss(model(pts, cat, mask, generator=torch.Generator().manual_seed(0))).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_eval_is_deterministic_and_training_is_seeded(tiny_model):
    model = tiny_model().eval()
    pts, cat, _ = _inputs(seed=4)
    a, b = model(pts, cat), model(pts, cat)
    assert all(torch.equal(a[k], b[k]) for k in a)
    model.train()
    for dec in model.rotation_head.decoders.values():  # dropout draws from the global RNG
        dec.dropout.p = 0.0
    model.residual.dropout.p = 0.0
    outs = [model(pts, cat, generator=torch.Generator().manual_seed(s)) for s in (1, 1, 2)]
    assert torch.equal(outs[0]["seg_logits"], outs[1]["seg_logits"])
    assert not torch.equal(outs[0]["seg_logits"], outs[2]["seg_logits"])  # the pooling choice changed


def test_training_gradients_are_reproducible(tiny_model):
    model = tiny_model().train()
    pts, cat, mask = _inputs(seed=10)
    grads = []
    for _ in range(2):
        torch.manual_seed(3)  # dropout
        model.zero_grad()
        _loss(model(pts, cat, mask, generator=torch.Generator().manual_seed(4))).backward()
        grads.append([p.grad.clone() for p in model.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*grads, strict=True))


def test_parameter_count_at_paper_widths():
    model = FSNet()
    n = count_parameters(model)
    print(f"FSNet parameters at paper widths: {n / 1e6:.3f} M")
    assert 6.5e6 < n < 8.0e6
    assert 2 * 1.6e6 < count_parameters(model.rotation_head) < 2 * 1.7e6  # two decoders of ~1.65 M


def test_permutation_equivariance_with_fps_pooling(tiny_model):
    model = tiny_model(eval_pool_sampling="fps").eval()
    pts, cat, mask = _inputs(seed=5)
    mask[:, model.num_head_points :] = False  # <= num_head_points object points: the selection covers all
    perm = torch.randperm(N, generator=torch.Generator().manual_seed(0))
    a, b = model(pts, cat, mask), model(pts[:, perm], cat, mask[:, perm])
    for k in ("seg_logits", "recon"):
        assert torch.allclose(a[k][:, perm], b[k], atol=1e-10)
    for k in ("green", "red", "t_residual", "size_residual", "centroid", "global_feature"):
        assert torch.allclose(a[k], b[k], atol=1e-10), k


@pytest.mark.parametrize("rot_coords", [False, True])
def test_shift_invariance_of_the_3dgc_network(tiny_model, rot_coords):
    model = tiny_model(rot_coords=rot_coords).eval()
    pts, cat, mask = _inputs(seed=6)
    shift = torch.tensor([0.2, -0.1, 0.3], dtype=torch.float64)
    a, b = model(pts, cat, mask), model(pts + shift, cat, mask)
    for k in ("seg_logits", "recon", "green", "red", "t_residual", "size_residual"):
        assert torch.allclose(a[k], b[k], atol=1e-9), k
    assert torch.allclose(a["translation"] + shift, b["translation"], atol=1e-9)


def test_rotation_changes_the_rotation_outputs(tiny_model):
    model = tiny_model().eval()
    pts, cat, mask = _inputs(seed=7)
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64))
    centre = pts.mean(dim=1, keepdim=True)
    rotated = (pts - centre) @ q.t() + centre
    assert (model(pts, cat, mask)["green"] - model(rotated, cat, mask)["green"]).abs().max() > 1e-4


def test_rotation_coords_are_scale_invariant_and_matter(tiny_model):
    model, plain = tiny_model(rot_coords=True).eval(), tiny_model().eval()
    pts, cat, mask = _inputs(seed=8)
    centre = pts.mean(dim=1, keepdim=True)
    scaled = (pts - centre) * 1.7 + centre
    a, b = model(pts, cat, mask), model(scaled, cat, mask)
    for k in ("green", "red"):
        assert torch.allclose(a[k], b[k], atol=1e-9), k
    head = model.rotation_head
    assert head.decoders["green"].first.in_features == plain.rotation_head.decoders["green"].first.in_features + 3
    with torch.no_grad():  # the coordinate columns feed the output
        for dec in head.decoders.values():
            dec.first.weight[:, -3:] += 1.0
    assert (model(pts, cat, mask)["green"] - a["green"]).abs().max() > 1e-6


def test_metric_output_unit_scales_exactly_the_length_outputs(tiny_model, tiny_fsnet):
    pts, cat, mask = _inputs(seed=9)
    metres, decimetres = tiny_model(metric_output_unit=1.0).eval(), tiny_model(metric_output_unit=0.1).eval()
    a, b = metres(pts, cat, mask), decimetres(pts, cat, mask)  # same weights (same seed)
    for k in ("recon", "t_residual", "size_residual"):
        assert torch.allclose(b[k], 0.1 * a[k], atol=1e-12), k
    for k in ("seg_logits", "green", "red"):
        assert torch.allclose(b[k], a[k], atol=1e-12), k
    with pytest.raises(ValueError, match="metric_output_unit"):
        tiny_fsnet(metric_output_unit=0.0)


def test_predicted_mask_used_without_ground_truth(tiny_model):
    model = tiny_model().eval()
    pts, cat, _ = _inputs(seed=8)
    out = model(pts, cat)
    seg = out["seg_logits"]
    predicted = seg[..., 1] > seg[..., 0]
    expect = predicted | ~predicted.any(dim=1, keepdim=True)
    assert torch.equal(out["head_mask"], expect)
    w = expect.double().unsqueeze(-1)
    assert torch.allclose(out["centroid"], (pts * w).sum(1) / w.sum(1))


def test_segmentation_threshold_is_an_object_probability():
    logits = torch.tensor([[[0.0, 0.0], [0.0, 1e-6], [1.0, 0.0], [0.0, 1.0], [0.0, 2.0]]])
    assert predicted_object_mask(logits).tolist() == [[False, True, False, True, True]]  # 0.5: object > background
    p = torch.softmax(logits, -1)[..., 1]
    for t in (0.3, 0.6, 0.8, 0.9):
        assert torch.equal(predicted_object_mask(logits, t), p > t)
    for bad in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="segmentation threshold"):
            predicted_object_mask(logits, bad)


def test_a_higher_segmentation_threshold_gives_the_heads_fewer_points(tiny_model, tiny_fsnet):
    model = tiny_model().eval()
    pts, cat, _ = _inputs(seed=8)
    probs = torch.softmax(model(pts, cat)["seg_logits"], -1)[..., 1]
    low, high = (float(q) for q in torch.quantile(probs.flatten().float(), torch.tensor([0.25, 0.75])))
    masks = {}
    for t in (low, high):  # an untrained network's probabilities: thresholds inside their range
        model.seg_threshold = t
        masks[t] = model(pts, cat)["head_mask"]
        assert torch.equal(masks[t], (probs > t) | ~(probs > t).any(dim=1, keepdim=True))
    assert (probs > high).any(dim=1).all()  # no row falls back to all points, so the masks nest
    assert (masks[high] & ~masks[low]).sum() == 0 and masks[high].sum() < masks[low].sum()
    with pytest.raises(ValueError, match="segmentation threshold"):
        tiny_fsnet(seg_threshold=1.0)


# ---------------------------------------------------------------------------------------- selection


def test_select_head_points_deterministic_spread():
    mask = torch.zeros(3, 20, dtype=torch.bool)
    mask[0, [2, 5, 7]] = True  # fewer than M: every point used floor/ceil(M / count) times
    mask[1, :15] = True  # more than M: a subset without repetition
    idx, used = select_head_points(mask, 8, random=False)
    assert torch.equal(used[:2], mask[:2]) and used[2].all()  # an empty row falls back to all points
    counts = torch.bincount(idx[0], minlength=20)
    assert set(counts[[2, 5, 7]].tolist()) <= {2, 3} and counts.sum() == 8 and counts[~mask[0]].sum() == 0
    assert idx[1].unique().numel() == 8 and mask[1, idx[1]].all()
    assert torch.equal(idx, select_head_points(mask, 8, random=False)[0])


def test_select_head_points_random_uses_generator():
    mask = torch.rand(2, 50, generator=torch.Generator().manual_seed(0)) < 0.5
    a = select_head_points(mask, 10, True, torch.Generator().manual_seed(1))[0]
    b = select_head_points(mask, 10, True, torch.Generator().manual_seed(1))[0]
    c = select_head_points(mask, 10, True, torch.Generator().manual_seed(2))[0]
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert all(mask[i, a[i]].all() and a[i].unique().numel() == 10 for i in range(2))
    with pytest.raises(ValueError, match="bool mask"):
        select_head_points(mask.float(), 10, False)


# ----------------------------------------------------------------------------------------------- g2l


def test_kabsch_recovers_rotation_from_box_corners():
    g = torch.Generator().manual_seed(0)
    q, _ = torch.linalg.qr(torch.randn(4, 3, 3, generator=g, dtype=torch.float64))
    rot = q * torch.det(q).sign().view(4, 1, 1)
    size = torch.rand(4, 3, generator=g, dtype=torch.float64) * 0.3 + 0.05
    corners = box_corner_targets(rot, size) + torch.randn(4, 1, 3, generator=g, dtype=torch.float64)
    fit = rotation_from_box_corners(corners)
    assert torch.allclose(fit, rot, atol=1e-10)
    assert torch.allclose(torch.det(fit), torch.ones(4, dtype=torch.float64))
    # Corner k of the target is R applied to corner k of the geometry module's (NOCS-order) box.
    assert torch.allclose(corners[0, 3] - corners[0].mean(0), rot[0] @ box_corners(size[0])[3])


def test_g2l_outputs_green_red_as_rotation_columns(tiny_model):
    model = tiny_model(rotation_head="g2l").eval()
    pts, cat, mask = _inputs(seed=9)
    out = model(pts, cat, mask)
    assert torch.allclose(out["rotation"], rotation_from_box_corners(out["corners"]))
    assert torch.equal(out["green"], out["rotation"][:, :, 1]) and torch.equal(
        out["red"], out["rotation"][:, :, 0]
    )


# -------------------------------------------------------------------------------------------- errors


def test_input_errors(tiny_model, tiny_fsnet):
    model = tiny_model().eval()
    pts, cat, mask = _inputs()
    with pytest.raises(ValueError, match="points: expected float"):
        model(pts[..., :2], cat)
    with pytest.raises(ValueError, match="at least"):
        model(pts[:, :20], cat)
    with pytest.raises(ValueError, match="finite"):
        model(torch.where(pts > 0.8, float("nan"), pts), cat)
    with pytest.raises(ValueError, match="values in 0..5"):
        model(pts, cat + 6)
    with pytest.raises(ValueError, match="category: expected integer"):
        model(pts, cat.double())
    with pytest.raises(ValueError, match="object_mask"):
        model(pts, cat, mask.double())
    with pytest.raises(ValueError, match="encoder"):
        FSNet(encoder="dgcnn")
    with pytest.raises(ValueError, match="rotation head"):
        tiny_fsnet(rotation_head="quaternion")


# ------------------------------------------------------------------- native kernels against torch ops


@pytest.fixture
def tiny_on(tiny_fsnet):
    """``make(backend, **kw)``: the tiny preset in float32 on a kernel backend, non-trivial running statistics."""

    def make(backend, **kw):
        torch.manual_seed(0)
        model = tiny_fsnet(kernel_backend=backend, **kw)
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
        return model

    return make


@pytest.mark.usefixtures("needs_native")
@pytest.mark.parametrize("train", [False, True])
def test_network_outputs_and_gradients_equal_across_backends(tiny_on, train):
    g = torch.Generator().manual_seed(3)
    pts = torch.randn(3, 256, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    cat = torch.randint(0, 6, (3,), generator=g)
    mask = torch.rand(3, 256, generator=g) < 0.5
    outs, grads = {}, {}
    for backend in ("native", "torch"):
        model = tiny_on(backend).train(train)
        torch.manual_seed(5)
        out = model(pts, cat, mask if train else None)
        loss = sum(out[k].square().mean() for k in ("seg_logits", "recon", "green", "red", "t_residual"))
        outs[backend], grads[backend] = out, torch.autograd.grad(loss, list(model.parameters()))
    for k in ("seg_logits", "recon", "green", "red", "t_residual", "size_residual"):
        assert torch.allclose(outs["native"][k], outs["torch"][k], atol=1e-4), k
    for a, b in zip(grads["native"], grads["torch"], strict=True):
        # float32 rounding, amplified by batch statistics over 3 objects: 1e-3 of the largest gradient
        assert torch.allclose(a, b, atol=2e-3 * max(1.0, b.abs().max().item())), (a - b).abs().max()


@pytest.mark.usefixtures("needs_native")
@pytest.mark.parametrize("rot_coords", [False, True])
def test_network_inference_without_autograd_equals_across_backends(tiny_on, rot_coords):
    # Without autograd the native backend fuses the heads' gathers (the deployment copy too).
    g = torch.Generator().manual_seed(4)
    pts = torch.randn(3, 256, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    cat = torch.randint(0, 6, (3,), generator=g)
    outs = {}
    with torch.no_grad():
        for backend in ("native", "torch"):
            model = tiny_on(backend, rot_coords=rot_coords).eval()
            outs[backend], outs[backend + " deployed"] = model(pts, cat), model.fused_for_inference()(pts, cat)
    for name in ("native", "native deployed", "torch deployed"):
        for k in ("seg_logits", "recon", "green", "red", "t_residual", "size_residual"):
            assert torch.allclose(outs[name][k], outs["torch"][k], atol=1e-4), (name, k)


def test_fsnet_rejects_an_unknown_kernel_backend(tiny_fsnet):
    with pytest.raises(ValueError, match="backend"):
        tiny_fsnet(kernel_backend="gpu")
