"""Tests of the depth sensor effects: exact quantisation when off, noise statistics, dropout locations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from fsnet.synth.render import Camera, SceneObject, TablePlane, render
from fsnet.synth.sensor import (
    DepthSensorConfig,
    apply_depth_effects,
    discontinuity_mask,
    grazing_mask,
    noise_sigma_mm,
    quantise_depth,
)

CAM = Camera(fx=150.0, fy=150.0, cx=80.0, cy=60.0, width=160, height=120)
OFF = DepthSensorConfig.none()


@pytest.fixture(scope="module")
def frame():
    """A box and a sphere on a tilted plane: depth (H, W) metres and normals (H, W, 3)."""
    box = trimesh.creation.box(extents=(0.12, 0.1, 0.1))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.06)
    T1, T2 = np.eye(4), np.eye(4)
    T1[:3, :3] = trimesh.transformations.rotation_matrix(0.6, [1, 1, 0])[:3, :3]
    T1[:3, 3] = (-0.08, 0.0, 0.7)
    T2[:3, 3] = (0.09, 0.02, 0.65)
    plane = TablePlane(point=(0.0, 0.08, 0.8), normal=(0.0, -1.0, -0.5), half_extent=(0.4, 0.4))
    out = render([SceneObject.from_trimesh(box, 1, T1), SceneObject.from_trimesh(sphere, 2, T2)], CAM, plane)
    return out.depth, out.normals


def test_all_off_is_exact_quantisation(frame):
    depth, normals = frame
    got = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(0), OFF)
    assert got.dtype == np.uint16
    assert np.array_equal(got, quantise_depth(depth))
    expected = np.where(depth > 0, np.rint(depth.astype(np.float64) * 1000.0), 0).astype(np.uint16)
    assert np.array_equal(got, expected)
    assert not OFF.any_enabled and DepthSensorConfig().any_enabled


def test_quantise_by_hand():
    depth = np.array([[0.0, 0.0004, 0.0006, 0.0015, 1.2344, 1.2346],
                      [np.nan, -1.0, np.inf, 65.535, 65.5356, 2.0]])
    expected = np.array([[0, 0, 1, 2, 1234, 1235], [0, 0, 0, 65535, 0, 2000]], dtype=np.uint16)
    assert np.array_equal(quantise_depth(depth), expected)
    assert np.array_equal(quantise_depth(depth.astype(np.float32))[0, 4:], [1234, 1235])


def test_noise_std_grows_with_depth_as_configured():
    cfg = dataclasses.replace(OFF, noise=True, noise_a_mm=1.0, noise_b_mm_per_m2=3.0)
    rng = np.random.default_rng(5)
    stds = []
    for z in (0.5, 1.0, 2.0):
        depth = np.full((200, 200), z)
        mm = apply_depth_effects(depth, None, CAM.K, rng, cfg).astype(np.float64)
        err = mm - 1000.0 * z
        assert abs(err.mean()) < 0.1
        sigma = float(noise_sigma_mm(z, cfg))
        # Rounding to whole millimetres adds a uniform error of variance 1/12.
        assert err.std() == pytest.approx(np.sqrt(sigma**2 + 1.0 / 12.0), rel=0.03)
        stds.append(err.std())
    assert stds[0] < stds[1] < stds[2]
    assert noise_sigma_mm(np.array([0.0, 2.0]), cfg).tolist() == [1.0, 13.0]


def _naive_discontinuities(depth: np.ndarray, cfg: DepthSensorConfig) -> np.ndarray:
    h, w = depth.shape
    out = np.zeros((h, w), dtype=bool)
    for r in range(h):
        for c in range(w):
            for dr, dc in ((0, 1), (1, 0)):
                r2, c2 = r + dr, c + dc
                if r2 >= h or c2 >= w:
                    continue
                z1, z2 = float(depth[r, c]), float(depth[r2, c2])
                v1, v2 = z1 > 0, z2 > 0
                thr = cfg.edge_threshold_m + cfg.edge_threshold_rel * min(z1, z2)
                jump = v1 and v2 and abs(z1 - z2) > thr
                if jump or (cfg.edge_include_missing and v1 != v2):
                    out[r, c] = out[r2, c2] = True
    return out


def test_discontinuity_mask_matches_naive_reference(frame):
    depth = frame[0][30:70, 40:110]
    for include in (True, False):
        cfg = dataclasses.replace(OFF, edge_include_missing=include)
        assert np.array_equal(discontinuity_mask(depth, cfg), _naive_discontinuities(depth, cfg))


@pytest.mark.parametrize("prob", [1.0, 0.5])
def test_edge_dropout_only_near_discontinuities(frame, prob):
    depth, normals = frame
    cfg = dataclasses.replace(OFF, edge_dropout=True, edge_width_px=2, edge_drop_prob=prob)
    got = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(1), cfg)
    clean = quantise_depth(depth)
    removed = (clean > 0) & (got == 0)
    assert np.array_equal(got[got > 0], clean[got > 0])  # kept pixels untouched
    # Band: within Chebyshev distance 2 of a discontinuity pixel (brute force over the shifts).
    disc = discontinuity_mask(depth, cfg)
    band = np.zeros_like(disc)
    padded = np.pad(disc, 2)
    for dr in range(-2, 3):
        for dc in range(-2, 3):
            band |= padded[2 + dr:2 + dr + disc.shape[0], 2 + dc:2 + dc + disc.shape[1]]
    assert removed.any()
    assert not np.any(removed & ~band)
    candidates = band & (clean > 0)
    if prob == 1.0:
        assert np.array_equal(removed, candidates)
    else:
        assert 0.4 < removed.sum() / candidates.sum() < 0.6


def test_grazing_dropout_matches_angle_threshold(frame):
    depth, normals = frame
    cfg = dataclasses.replace(OFF, grazing_dropout=True, grazing_max_angle_deg=70.0)
    got = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(2), cfg)
    rays = CAM.rays()
    cos = np.abs(np.sum(normals * rays, axis=-1)) / np.linalg.norm(rays, axis=-1)
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
    valid = depth > 0
    removed = valid & (got == 0)
    assert removed.any() and (valid & ~removed).any()
    clear = np.abs(angle - 70.0) > 1e-3
    assert np.array_equal(removed[clear], (valid & (angle > 70.0))[clear])
    assert np.array_equal(grazing_mask(normals, CAM.K, 70.0)[clear], (valid & (angle > 70.0))[clear])


def test_blob_and_range_dropout():
    depth = np.full((120, 160), 1.0)
    depth[:, :20] = 0.05  # closer than min_range
    depth[:, -20:] = 9.0  # beyond max_range
    cfg = dataclasses.replace(OFF, range_clip=True, min_range_m=0.1, max_range_m=6.0)
    got = apply_depth_effects(depth, None, CAM.K, np.random.default_rng(0), cfg)
    assert np.all(got[:, :20] == 0) and np.all(got[:, -20:] == 0) and np.all(got[:, 20:-20] == 1000)
    blobs = dataclasses.replace(OFF, blob_dropout=True, blob_mean_count=20.0, blob_radius_px=(3.0, 6.0))
    got = apply_depth_effects(np.full((120, 160), 1.0), None, CAM.K, np.random.default_rng(0), blobs)
    frac = np.mean(got == 0)
    assert 0.01 < frac < 0.5
    assert np.all(got[got > 0] == 1000)


def test_deterministic_and_effects_independent(frame):
    depth, normals = frame
    cfg = DepthSensorConfig(blob_dropout=True)
    a = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(7), cfg)
    b = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(7), cfg)
    c = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(8), cfg)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # Switching blobs off leaves the noise and the other dropouts as they were, outside the blobs.
    no_blobs = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(7),
                                   dataclasses.replace(cfg, blob_dropout=False))
    kept = a > 0
    assert np.array_equal(a[kept], no_blobs[kept])
    assert np.all(no_blobs[(a == 0)] >= 0) and (no_blobs > 0).sum() >= kept.sum()


def test_default_effects_on_a_rendered_frame(frame):
    depth, normals = frame
    got = apply_depth_effects(depth, normals, CAM.K, np.random.default_rng(3))
    clean = quantise_depth(depth)
    valid = clean > 0
    assert np.all(got[~valid] == 0)
    kept = got > 0
    assert 0.8 < kept.sum() / valid.sum() < 1.0
    diff = got[kept].astype(np.int64) - clean[kept]
    assert 0.5 < diff.std() < 10.0  # millimetres of noise at 0.6-1 m


def test_validation_errors(frame):
    depth, normals = frame
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="grazing_dropout needs"):
        apply_depth_effects(depth, None, CAM.K, rng)
    with pytest.raises(ValueError, match="normals: expected shape"):
        apply_depth_effects(depth, normals[:10], CAM.K, rng)
    with pytest.raises(ValueError, match="K: expected"):
        apply_depth_effects(depth, normals, CAM.K.T, rng)
    with pytest.raises(ValueError, match="depth_m: expected a float"):
        apply_depth_effects(np.zeros((4, 4), np.uint16), None, CAM.K, rng, OFF)
    with pytest.raises(ValueError, match="rng: expected a numpy Generator"):
        apply_depth_effects(depth, normals, CAM.K, 0)
    with pytest.raises(ValueError, match="edge_drop_prob"):
        DepthSensorConfig(edge_drop_prob=1.5)
    with pytest.raises(ValueError, match="min_range_m"):
        DepthSensorConfig(min_range_m=2.0, max_range_m=1.0)
