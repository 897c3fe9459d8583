"""Batched training augmentation (fsnet.data.components.augment): deformation, rotation, shift, noise."""

from __future__ import annotations

import math

import pytest
import torch

from fsnet.constants import CATEGORIES, CATEGORY_ID, MEAN_SIZES_M
from fsnet.data.components.augment import (
    AugmentConfig,
    augment_batch,
    box_cage_deform,
    deformed_size,
    sample_deformation,
    small_rotations,
)
from fsnet.data.components.points import point_targets, vector_targets
from fsnet.geometry.rotation import geodesic_angle, random_rotation, rotation_about_y

B, N = 6, 200


def make_batch(seed: int = 0, categories=("mug", "bowl", "bottle", "camera", "laptop", "can")) -> dict:
    """Object points inside their boxes (and background points around), with consistent targets."""
    g = torch.Generator().manual_seed(seed)
    cat = torch.tensor([CATEGORY_ID[c] - 1 for c in categories])
    size = torch.tensor([MEAN_SIZES_M[c] for c in categories]) * (0.8 + 0.4 * torch.rand(B, 3, generator=g))
    R = random_rotation(B, g)
    T = torch.tensor([0.0, 0.0, 0.8]) + 0.2 * torch.rand(B, 3, generator=g)
    local = (torch.rand(B, N, 3, generator=g) - 0.5) * size.unsqueeze(1)  # inside the box
    labels = (torch.arange(N) < 150).long().expand(B, N).clone()
    local[:, 150:] = local[:, 150:] * 3.0  # background: around the box, partly outside
    points = local @ R.transpose(1, 2) + T.unsqueeze(1)
    hv = torch.tensor([0, 1, 1, 1, 1, 1])
    green, red = vector_targets(R, cat + 1, hv)
    t_res, recon, _ = point_targets(points, labels, T)
    mean_size = torch.tensor([MEAN_SIZES_M[c] for c in categories])
    return {
        "points": points, "labels": labels, "category": cat, "R": R, "T": T, "size": size,
        "mean_size": mean_size, "handle_visibility": hv, "green": green, "red": red, "t_residual": t_res,
        "size_residual": size - mean_size, "recon_target": recon, "centre": points[:, 0].clone(),
        "has_target": torch.ones(B, dtype=torch.bool), "frame": ["f"] * B,
    }


def local_points(batch: dict) -> torch.Tensor:
    """R^T (P - T) for every sample: (B, N, 3) object-frame coordinates."""
    return (batch["points"] - batch["T"].unsqueeze(1)) @ batch["R"]


def test_all_off_returns_the_raw_batch_exactly():
    batch = make_batch()
    out = augment_batch(batch, AugmentConfig.off(), torch.Generator().manual_seed(0))
    assert out.keys() == batch.keys()
    for key, value in batch.items():
        assert out[key] is value, key


def test_deformed_object_points_lie_inside_the_new_box():
    batch = make_batch()
    cfg = AugmentConfig(rotate=False, shift=False, noise=False)
    for seed in range(5):
        out = augment_batch(batch, cfg, torch.Generator().manual_seed(seed))
        local = local_points(out)[:, :150]
        half = out["size"].unsqueeze(1) / 2
        assert (local.abs() <= half + 1e-6).all()
        # ... and the box is tight: the object points reach close to its faces in every axis.
        assert (local.abs().amax(dim=1) > 0.9 * out["size"] / 2).all()
        assert not torch.allclose(out["size"], batch["size"])
    torch.testing.assert_close(out["size_residual"], out["size"] - batch["mean_size"])
    assert torch.equal(out["R"], batch["R"]) and torch.equal(out["T"], batch["T"])
    assert torch.equal(out["labels"], batch["labels"])


def test_deformation_targets_follow_the_new_points():
    batch = make_batch()
    out = augment_batch(batch, AugmentConfig(rotate=False, shift=False, noise=False),
                        torch.Generator().manual_seed(1))
    obj = (out["labels"] == 1).unsqueeze(-1)
    torch.testing.assert_close(out["recon_target"],
                               torch.where(obj, out["points"] - out["T"].unsqueeze(1), torch.zeros(())))
    mean = out["points"][:, :150].mean(1)
    torch.testing.assert_close(out["t_residual"], out["T"] - mean)
    assert not torch.allclose(out["t_residual"], batch["t_residual"])


def test_scale_alone_multiplies_object_coordinates():
    batch = make_batch()
    scale = torch.tensor([[0.8, 1.0, 1.2]]).expand(B, 3)
    pts, size = box_cage_deform(batch["points"], batch["R"], batch["T"], batch["size"], scale, torch.zeros(B))
    before, after = local_points(batch), (pts - batch["T"].unsqueeze(1)) @ batch["R"]
    torch.testing.assert_close(after, before * scale.unsqueeze(1), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(size, batch["size"] * scale)


def test_mug_taper_keeps_y_and_scales_x_z_linearly_in_height():
    batch = make_batch()
    s = 0.2
    taper = torch.full((B,), s)
    pts, size = box_cage_deform(batch["points"], batch["R"], batch["T"], batch["size"], torch.ones(B, 3),
                                taper)
    before, after = local_points(batch), (pts - batch["T"].unsqueeze(1)) @ batch["R"]
    torch.testing.assert_close(after[..., 1], before[..., 1], atol=1e-5, rtol=0)  # y unchanged
    height = batch["size"][:, 1:2]
    ratio = ((before[..., 1] + height / 2) / height).clamp(0, 1)
    expected = before[..., [0, 2]] * (1 + s * ratio).unsqueeze(-1)
    torch.testing.assert_close(after[..., [0, 2]], expected, atol=1e-5, rtol=1e-5)
    # Hand value: the top face widens by 1 + s, the bottom face stays; the box takes the wider face.
    torch.testing.assert_close(size, batch["size"] * torch.tensor([1 + s, 1.0, 1 + s]))
    narrower = deformed_size(batch["size"], torch.ones(B, 3), torch.full((B,), -s))
    torch.testing.assert_close(narrower, batch["size"])


def test_only_mug_and_bowl_are_tapered_and_ranges_hold():
    cat = torch.arange(6).repeat(50)
    scale, taper = sample_deformation(cat, AugmentConfig(), torch.Generator().manual_seed(0))
    tapered = torch.isin(cat, torch.tensor([CATEGORY_ID["mug"] - 1, CATEGORY_ID["bowl"] - 1]))
    assert (taper[~tapered] == 0).all() and (taper[tapered] != 0).all()
    assert taper.abs().max() <= 0.2 and scale.min() >= 0.8 and scale.max() <= 1.2
    assert scale.std() > 0.05


def test_rotation_keeps_object_frame_points_and_vectors_consistent():
    batch = make_batch()
    out = augment_batch(batch, AugmentConfig(deform=False, shift=False, noise=False),
                        torch.Generator().manual_seed(2))
    torch.testing.assert_close(local_points(out), local_points(batch), atol=1e-5, rtol=1e-5)
    dR = out["R"] @ batch["R"].transpose(1, 2)
    angle = geodesic_angle(dR, torch.eye(3).expand(B, 3, 3))
    assert (angle > 1e-3).all() and (angle <= math.radians(15) * math.sqrt(3) + 1e-6).all()
    green, red = vector_targets(out["R"], out["category"] + 1, out["handle_visibility"])
    torch.testing.assert_close(out["green"], green)
    torch.testing.assert_close(out["red"], red)
    turned_green = (dR @ batch["green"].unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(out["green"], turned_green, atol=1e-5, rtol=0)
    asym = ~torch.tensor([CATEGORIES[c] in ("bottle", "bowl", "can") for c in batch["category"]]) \
        & (batch["handle_visibility"] == 1)
    torch.testing.assert_close(out["red"][asym], out["R"][asym][..., 0])
    torch.testing.assert_close(out["T"], batch["T"])
    torch.testing.assert_close(out["t_residual"], (dR @ batch["t_residual"].unsqueeze(-1)).squeeze(-1),
                               atol=1e-5, rtol=1e-5)


def test_small_rotations_bound_each_euler_angle():
    R = small_rotations(500, 15.0, torch.Generator().manual_seed(0), dtype=torch.float64)
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(500, 3, 3))
    # R = Rz(c) Ry(b) Rx(a): b = -asin(R[2, 0]), a = atan2(R[2, 1], R[2, 2]), c = atan2(R[1, 0], R[0, 0]).
    b = -torch.asin(R[:, 2, 0])
    a = torch.atan2(R[:, 2, 1], R[:, 2, 2])
    c = torch.atan2(R[:, 1, 0], R[:, 0, 0])
    for angle in (a, b, c):
        assert angle.abs().max() <= math.radians(15) + 1e-9 and angle.abs().max() > math.radians(13)


def test_symmetric_bottle_vectors_ignore_the_turn_about_y():
    batch = make_batch(categories=("bottle",) * B)
    turned = dict(batch)
    turned["R"] = batch["R"] @ rotation_about_y(torch.linspace(0.2, 3.0, B))
    g1, r1 = vector_targets(batch["R"], batch["category"] + 1, batch["handle_visibility"])
    g2, r2 = vector_targets(turned["R"], turned["category"] + 1, turned["handle_visibility"])
    torch.testing.assert_close(g1, g2, atol=1e-5, rtol=0)
    torch.testing.assert_close(r1, r2, atol=1e-5, rtol=0)


def test_shift_moves_points_and_translation_together():
    batch = make_batch()
    out = augment_batch(batch, AugmentConfig(deform=False, rotate=False, noise=False, max_shift_mm=10.0),
                        torch.Generator().manual_seed(3))
    d = out["T"] - batch["T"]
    assert d.abs().max() <= 0.010 + 1e-7 and d.abs().max() > 0.002
    centred = batch["points"] - batch["T"].unsqueeze(1)
    torch.testing.assert_close(out["points"] - out["T"].unsqueeze(1), centred, atol=1e-6, rtol=0)
    torch.testing.assert_close(out["t_residual"], batch["t_residual"], atol=1e-6, rtol=0)
    torch.testing.assert_close(out["centre"], batch["centre"] + d)


def test_noise_has_the_configured_spread_and_targets_follow():
    batch = make_batch()
    out = augment_batch(batch, AugmentConfig(deform=False, rotate=False, shift=False, noise_std_mm=2.0),
                        torch.Generator().manual_seed(4))
    diff = out["points"] - batch["points"]
    assert diff.std().item() == pytest.approx(0.002, rel=0.1)
    obj = (out["labels"] == 1).unsqueeze(-1)
    torch.testing.assert_close(out["recon_target"],
                               torch.where(obj, out["points"] - out["T"].unsqueeze(1), torch.zeros(())))


def test_augmentation_is_reproducible_and_skips_samples_without_target():
    batch = make_batch()
    batch["has_target"] = torch.tensor([True, False, True, True, False, True])
    a = augment_batch(batch, AugmentConfig(), torch.Generator().manual_seed(5))
    b = augment_batch(batch, AugmentConfig(), torch.Generator().manual_seed(5))
    for key in ("points", "R", "T", "size", "green", "red", "t_residual", "recon_target"):
        assert torch.equal(a[key], b[key]), key
    off = ~batch["has_target"]
    assert torch.equal(a["points"][off], batch["points"][off]) and torch.equal(a["R"][off], batch["R"][off])
    assert not torch.allclose(a["points"][~off], batch["points"][~off])
    for value in a.values():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            assert torch.isfinite(value).all()


def test_empty_batch_passes_through():
    batch = make_batch()
    empty = {k: (v[:0] if isinstance(v, torch.Tensor) else []) for k, v in batch.items()}
    out = augment_batch(empty, AugmentConfig())
    assert out["points"].shape == (0, N, 3)


def test_config_validation():
    with pytest.raises(ValueError, match="scale"):
        AugmentConfig(scale=(1.2, 0.8))
    with pytest.raises(ValueError, match="taper_categories"):
        AugmentConfig(taper_categories=("cup",))
    with pytest.raises(ValueError, match="unknown key"):
        AugmentConfig.from_mapping({"deformation": True})
    with pytest.raises(ValueError, match="scale"):
        box_cage_deform(torch.zeros(1, 2, 3), torch.eye(3)[None], torch.zeros(1, 3), torch.ones(1, 3),
                        torch.zeros(1, 3), torch.zeros(1))
    with pytest.raises(ValueError, match="taper"):
        box_cage_deform(torch.zeros(1, 2, 3), torch.eye(3)[None], torch.zeros(1, 3), torch.ones(1, 3),
                        torch.ones(1, 3), torch.zeros(2))
    assert not AugmentConfig.off().any
    cfg = AugmentConfig.from_mapping({"scale": [0.9, 1.1], "taper_categories": ["mug"]})
    assert cfg.scale == (0.9, 1.1) and cfg.taper_categories == ("mug",)
