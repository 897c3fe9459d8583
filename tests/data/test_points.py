"""Per-object point samples (fsnet.data.components.points): boxes, crop, cuts, centres, sampling, targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fsnet.constants import CATEGORY_ID, MASK_BACKGROUND, MEAN_SIZES_M
from fsnet.data.components.points import (
    ObjectTarget,
    PointConfig,
    box_iou_2d,
    clip_box,
    crop_points,
    cut_points,
    jitter_box,
    make_object_sample,
    pixel_point,
    point_targets,
    sample_fixed,
    slab_cut,
    sphere_cut,
    vector_targets,
)
from fsnet.geometry.camera import depth_to_points, intrinsics_matrix
from fsnet.geometry.rotation import random_rotation, rotation_about_y

H, W = 60, 80
K = intrinsics_matrix(100.0, 110.0, 40.5, 29.0, dtype=torch.float64)


def scene(object_depth: int = 800, background_depth: int = 1500):
    """A flat background and a 20x30 px object (instance 3) at a nearer depth, a few holes."""
    depth = np.full((H, W), background_depth, np.uint16)
    mask = np.full((H, W), MASK_BACKGROUND, np.uint8)
    depth[20:40, 25:55] = object_depth
    mask[20:40, 25:55] = 3
    depth[0, :] = 0
    depth[30, 30] = 0
    return depth, mask


def target(class_id: int = CATEGORY_ID["camera"], T=(0.0, 0.0, 0.8), R=None, hv: int = 1) -> ObjectTarget:
    R = np.eye(3, dtype=np.float32) if R is None else np.asarray(R, np.float32)
    return ObjectTarget(3, class_id, R, np.asarray(T, np.float32), np.array([0.1, 0.1, 0.1], np.float32), hv)


# ------------------------------------------------------------------------------------------------ boxes


def test_clip_box_rounds_outwards_and_clips():
    assert clip_box([-3.2, 10.5, 20.1, 200.0], (H, W)).tolist() == [0, 10, 21, W]
    with pytest.raises(ValueError, match="y2 > y1"):
        clip_box([10, 10, 5, 20], (H, W))
    with pytest.raises(ValueError, match="outside"):
        clip_box([100, 100, 120, 130], (H, W))
    with pytest.raises(ValueError, match=r"\[y1, x1, y2, x2\]"):
        clip_box([1, 2, 3], (H, W))


def test_jitter_box_stays_in_the_configured_ranges_and_is_seeded():
    box = torch.tensor([10, 20, 50, 60])  # 40 x 40 px, centre (30, 40), far from the borders of 200 x 200
    g = torch.Generator().manual_seed(0)
    out = torch.stack([jitter_box(box, (200, 200), (0.9, 1.2), 0.1, g) for _ in range(300)]).double()
    h, w = out[:, 2] - out[:, 0], out[:, 3] - out[:, 1]
    cy, cx = (out[:, 0] + out[:, 2]) / 2, (out[:, 1] + out[:, 3]) / 2
    # Outward rounding adds at most one pixel per side.
    assert h.min() >= 0.9 * 40 - 0.01 and h.max() <= 1.2 * 40 + 2
    assert w.min() >= 0.9 * 40 - 0.01 and w.max() <= 1.2 * 40 + 2
    assert (cy - 30).abs().max() <= 4 + 1 and (cx - 40).abs().max() <= 4 + 1
    assert h.std() > 2 and (cy - 30).abs().max() > 2  # it does move
    again = jitter_box(box, (200, 200), (0.9, 1.2), 0.1, torch.Generator().manual_seed(0))
    assert torch.equal(again, out[0].long())
    assert torch.equal(jitter_box(box, (200, 200), (1.0, 1.0), 0.0, g), box)


def test_box_iou_2d_hand_values():
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10]])
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]])
    iou = box_iou_2d(a, b)
    np.testing.assert_allclose(iou[0], [1.0, 50 / 150, 0.0])


# ------------------------------------------------------------------------------------------------ points


def test_crop_points_matches_full_frame_back_projection():
    depth, _ = scene()
    box = torch.tensor([15, 20, 45, 60])
    pts, pix = crop_points(depth, K, box)
    inside = np.zeros((H, W), bool)
    inside[15:45, 20:60] = True
    ref_pts, ref_pix = depth_to_points(depth, K, mask=inside, dtype=torch.float32)
    assert torch.equal(pix, ref_pix)
    torch.testing.assert_close(pts, ref_pts, rtol=0, atol=1e-6)
    assert pts.dtype == torch.float32 and not (pix[:, 0] == 0).any()  # the hole row is gone


def test_pixel_point_window_median_and_holes():
    depth, _ = scene()
    p = pixel_point(depth, K, (30, 30), window=0)
    assert p is None  # a hole and no window
    p = pixel_point(depth, K, (30, 30), window=1)
    z = 0.8
    torch.testing.assert_close(p, torch.tensor([(30 - 40.5) / 100 * z, (30 - 29.0) / 110 * z, z]))
    assert pixel_point(depth, K, (-1, 3)) is None
    assert pixel_point(depth, K, (0, 10), window=0) is None


def test_sphere_and_slab_cuts_against_brute_force():
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(500, 3, generator=g) * 2 - 1
    c = torch.tensor([0.1, -0.2, 0.3])
    sphere = sphere_cut(pts, c, 0.5)
    slab = slab_cut(pts, c, 0.5)
    for p, s, z in zip(pts.tolist(), sphere.tolist(), slab.tolist(), strict=True):
        assert s == (math.dist(p, c.tolist()) < 0.5)
        assert z == (abs(p[2] - 0.3) < 0.5)
    assert sphere.sum() < slab.sum()  # the slab is unbounded in x and y


def test_cuts_give_the_bits_of_the_torch_formulas_on_the_boundary():
    # The cuts run in numpy for speed; which points they keep must stay torch's, also for points whose squared
    # distance lands on the squared radius and for float64 points or centres.
    g = torch.Generator().manual_seed(2)
    for trial in range(60):
        dtype = torch.float64 if trial % 4 == 0 else torch.float32
        pts = (torch.randn(3000, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.0, 0.8])).to(dtype)
        c = pts[trial].to(torch.float64 if trial % 3 == 0 else dtype)
        squared = ((pts - c) ** 2).sum(-1)
        r = math.sqrt(float(squared[trial + 1])) * (1 + (trial % 5 - 2) * 1e-8)  # on the boundary, or next to it
        assert torch.equal(sphere_cut(pts, c, r), squared < r * r)
        r_z = abs(float(pts[trial + 1, 2] - c[2])) * (1 + (trial % 5 - 2) * 1e-8)
        assert torch.equal(slab_cut(pts, c, r_z), (pts[:, 2] - c[2]).abs() < r_z)


def test_pixel_point_depth_is_numpys_median_for_odd_and_even_counts():
    K64 = K.to(torch.float64)
    rng = np.random.default_rng(3)
    for _ in range(200):
        depth = rng.integers(0, 2000, (9, 9)).astype(np.uint16)
        depth[rng.uniform(size=depth.shape) < rng.uniform()] = 0
        window = int(rng.integers(0, 3))
        p = pixel_point(depth, K64, (4, 4), window=window)
        patch = depth[4 - window: 5 + window, 4 - window: 5 + window].astype(np.float64)
        valid = patch[patch > 0]
        if valid.size == 0:
            assert p is None
            continue
        z = float(np.median(valid)) * 0.001
        expected = torch.tensor([(4 - float(K64[0, 2])) / float(K64[0, 0]) * z,
                                 (4 - float(K64[1, 2])) / float(K64[1, 1]) * z, z], dtype=torch.float32)
        assert torch.equal(p, expected)


def test_cut_widens_until_enough_points_remain():
    pts = torch.tensor([[0.0, 0.0, z] for z in (1.0, 1.05, 1.3, 1.6, 2.5)])
    c = torch.tensor([0.0, 0.0, 1.0])
    keep, r = cut_points(pts, c, "slab", 0.1, min_points=4, widen_factor=2.0, max_widen=5)
    assert r == pytest.approx(0.8) and keep.tolist() == [True, True, True, True, False]
    keep, r = cut_points(pts, c, "slab", 0.1, min_points=4, widen_factor=2.0, max_widen=1)
    assert r == pytest.approx(0.2) and int(keep.sum()) == 2  # stops after max_widen steps
    with pytest.raises(ValueError, match="cut"):
        cut_points(pts, c, "cube", 0.1)


def test_sample_fixed_with_and_without_replacement():
    g = torch.Generator().manual_seed(0)
    idx, resampled = sample_fixed(50, 20, g)
    assert not resampled and idx.unique().numel() == 20 and idx.max() < 50
    idx, resampled = sample_fixed(7, 20, g)
    assert resampled and idx.shape == (20,) and set(idx.tolist()) == set(range(7))  # nothing lost
    with pytest.raises(ValueError, match="at least one"):
        sample_fixed(0, 20)


# ------------------------------------------------------------------------------------------------ targets


def test_point_targets_against_numpy():
    g = torch.Generator().manual_seed(2)
    pts = torch.rand(2, 30, 3, generator=g)
    labels = (torch.rand(2, 30, generator=g) > 0.4).long()
    T = torch.rand(2, 3, generator=g)
    t_res, recon, num = point_targets(pts, labels, T)
    for b in range(2):
        obj = labels[b].numpy() == 1
        np.testing.assert_allclose(t_res[b].numpy(), T[b].numpy() - pts[b].numpy()[obj].mean(0), atol=1e-6)
        np.testing.assert_allclose(recon[b].numpy()[obj], pts[b].numpy()[obj] - T[b].numpy(), atol=1e-6)
        assert (recon[b].numpy()[~obj] == 0).all() and num[b] == obj.sum()
    t_res, _, num = point_targets(pts[:1], torch.zeros(1, 30, dtype=torch.long), T[:1])
    assert num.item() == 0 and torch.isfinite(t_res).all()


def test_bottle_targets_are_invariant_to_a_rotation_about_y():
    R = random_rotation(4, torch.Generator().manual_seed(3))
    turned = R @ rotation_about_y(torch.tensor([0.3, 1.0, 2.0, -2.5]))
    for cls, hv, invariant in (("bottle", 1, True), ("bowl", 1, True), ("mug", 0, True), ("mug", 1, False),
                               ("camera", 1, False)):
        ids = torch.full((4,), CATEGORY_ID[cls])
        hvs = torch.full((4,), hv)
        g1, r1 = vector_targets(R, ids, hvs)
        g2, r2 = vector_targets(turned, ids, hvs)
        torch.testing.assert_close(g1, R[..., 1])  # green is always the y axis
        torch.testing.assert_close(g1, g2, atol=1e-5, rtol=0)
        assert torch.allclose(r1, r2, atol=1e-4) == invariant, cls


# ------------------------------------------------------------------------------------------------ samples


def test_sample_labels_and_recon_target_follow_the_mask():
    depth, mask = scene()
    cfg = PointConfig(n_points=256, cut="slab", slab_radius_mm={"default": 1000}, centre=("mask_median",),
                      min_object_points=10, jitter_scale=None, min_cut_points=0)
    tgt = target(T=(0.01, 0.02, 0.85))
    sample, reason = make_object_sample(depth, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt,
                                        generator=torch.Generator().manual_seed(0))
    assert reason == "ok"
    # Label 1 exactly at the object pixels (0.8 m), label 0 at the background (1.5 m).
    pts, lab = sample["points"], sample["labels"]
    assert lab.dtype == torch.int64 and 0 < lab.sum() < 256
    assert torch.allclose(pts[lab == 1, 2], torch.tensor(0.8)) and torch.allclose(pts[lab == 0, 2],
                                                                                   torch.tensor(1.5))
    assert sample["points"].shape == (256, 3) and not sample["resampled"]  # 1199 points in the cut
    obj = (lab == 1).unsqueeze(1)
    expected = torch.where(obj, pts - sample["T"], torch.zeros_like(pts))
    torch.testing.assert_close(sample["recon_target"], expected)
    torch.testing.assert_close(sample["t_residual"], sample["T"] - pts[lab == 1].mean(0))
    # A 300 mm slab around the object drops the background entirely.
    cfg = PointConfig(n_points=256, cut="slab", centre=("mask_median",), min_object_points=10,
                      jitter_scale=None)
    narrow, _ = make_object_sample(depth, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt)
    assert (narrow["labels"] == 1).all()
    size_res = sample["size"] - torch.tensor(MEAN_SIZES_M["camera"])
    torch.testing.assert_close(sample["size_residual"], size_res)
    assert sample["category"].item() == CATEGORY_ID["camera"] - 1 and not sample["symmetric"]
    for value in sample.values():
        assert torch.isfinite(value.float()).all()


def test_sample_resampled_flag_and_distinct_object_count():
    depth, mask = scene()
    tgt = target()
    cfg = PointConfig(n_points=2000, cut="slab", centre=("mask_median",), min_object_points=1,
                      jitter_scale=None)
    sample, _ = make_object_sample(depth, mask, K, [20, 25, 40, 55], tgt.class_id, cfg, tgt)
    assert sample["resampled"] and sample["num_object_points"].item() == 20 * 30 - 1  # one hole
    cfg = PointConfig(n_points=100, cut="slab", centre=("mask_median",), min_object_points=1,
                      jitter_scale=None)
    sample, _ = make_object_sample(depth, mask, K, [20, 25, 40, 55], tgt.class_id, cfg, tgt)
    assert not sample["resampled"] and sample["num_object_points"].item() == 100


def test_sphere_versus_slab_on_a_wide_flat_object():
    """Object pixels far to the side share the centre's depth: the slab keeps them, the sphere does not."""
    depth = np.full((H, W), 800, np.uint16)
    mask = np.full((H, W), 3, np.uint8)
    tgt = target(class_id=CATEGORY_ID["can"])
    common = dict(n_points=64, centre=("box_centre",), min_object_points=1, jitter_scale=None,
                  min_cut_points=0)
    slab, _ = make_object_sample(depth, mask, K, [0, 0, H, W], tgt.class_id,
                                 PointConfig(cut="slab", **common), tgt,
                                 generator=torch.Generator().manual_seed(0))
    sphere, _ = make_object_sample(depth, mask, K, [0, 0, H, W], tgt.class_id,
                                   PointConfig(cut="sphere", sphere_factor=1.0, **common), tgt,
                                   generator=torch.Generator().manual_seed(0))
    r_sphere = float(np.linalg.norm(MEAN_SIZES_M["can"]))
    assert sphere["radius"].item() == pytest.approx(r_sphere)
    assert slab["radius"].item() == pytest.approx(0.3)
    d_sphere = (sphere["points"] - sphere["centre"]).norm(dim=1)
    d_slab = (slab["points"] - slab["centre"]).norm(dim=1)
    assert d_sphere.max() < r_sphere
    assert d_slab.max() > 1.5 * r_sphere  # the whole 80 px wide plane at 0.8 m is inside the slab


def test_too_few_object_points_is_dropped_and_reported():
    depth, mask = scene()
    tgt = target()
    cfg = PointConfig(n_points=64, cut="slab", centre=("box_centre",), min_object_points=700,
                      jitter_scale=None)
    sample, reason = make_object_sample(depth, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt)
    assert sample is None and reason == "few_object_points"
    empty = np.zeros_like(depth)
    sample, reason = make_object_sample(empty, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt)
    assert sample is None and reason == "no_centre"


def test_centre_sources_fall_back_in_order():
    depth, mask = scene()
    tgt = target()
    cfg = PointConfig(n_points=32, cut="slab", centre=("detection", "box_centre"), min_object_points=0,
                      jitter_scale=None, centre_window=0)
    # Detection pixel on the object: its back-projection is the centre.
    s, _ = make_object_sample(depth, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt, centre_pixel=(25, 35))
    torch.testing.assert_close(s["centre"], pixel_point(depth, K, (25, 35), 0))
    # Detection pixel on a hole: the box centre (row 29, col 39) takes over.
    s, _ = make_object_sample(depth, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt, centre_pixel=(30, 30))
    torch.testing.assert_close(s["centre"], pixel_point(depth, K, (29, 39), 0))
    # No detection pixel at all (ground-truth boxes): the box centre as well.
    s, _ = make_object_sample(depth, mask, K, [15, 20, 45, 60], tgt.class_id, cfg, tgt)
    torch.testing.assert_close(s["centre"], pixel_point(depth, K, (29, 39), 0))


def test_random_object_point_centre_lies_on_the_object():
    depth, mask = scene()
    tgt = target()
    cfg = PointConfig(n_points=32, centre=("random_object_point",), min_object_points=1)
    g = torch.Generator().manual_seed(4)
    for _ in range(5):
        s, _ = make_object_sample(depth, mask, K, [20, 25, 40, 55], tgt.class_id, cfg, tgt, jitter=True,
                                  generator=g)
        assert s["centre"][2].item() == pytest.approx(0.8)


def test_sample_without_target_is_finite_and_flagged():
    depth, mask = scene()
    cfg = PointConfig(n_points=32, centre=("box_centre",), min_object_points=0, jitter_scale=None)
    s, _ = make_object_sample(depth, None, K, [15, 20, 45, 60], CATEGORY_ID["mug"], cfg, None)
    assert not s["has_target"] and (s["labels"] == 0).all()
    assert all(torch.isfinite(v.float()).all() for v in s.values())


def test_point_config_validation():
    with pytest.raises(ValueError, match="cut"):
        PointConfig(cut="cube")
    with pytest.raises(ValueError, match="centre"):
        PointConfig(centre=("nowhere",))
    with pytest.raises(ValueError, match="default"):
        PointConfig(slab_radius_mm={"bottle": 400})
    with pytest.raises(ValueError, match="unknown categories"):
        PointConfig(slab_radius_mm={"default": 300, "cup": 400})
    with pytest.raises(ValueError, match="unknown key"):
        PointConfig.from_mapping({"n_point": 5})
    with pytest.raises(ValueError, match="n_points"):
        PointConfig(n_points=0)
    cfg = PointConfig.from_mapping({"cut": "slab", "centre": ["box_centre"]})
    assert cfg.centre == ("box_centre",)
    assert cfg.radius(CATEGORY_ID["bottle"] - 1) == pytest.approx(0.4)
    assert cfg.radius(CATEGORY_ID["mug"] - 1) == pytest.approx(0.3)
