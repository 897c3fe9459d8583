"""Tests of scene sampling: objects rest on the table without overlapping, orientations, scales, viewpoints,
checked against brute-force references (grid rasterisation, k-d tree distances, LP feasibility)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, cKDTree

from fsnet.constants import CATEGORIES, MEAN_SIZES_M
from fsnet.synth.scene import (
    SceneConfig,
    axis_angle_matrix,
    look_at,
    polygons_separated,
    rest_on_table,
    sample_scene,
    sample_view,
)
from fsnet.synth.shape_library import ShapeLibrary


@pytest.fixture(scope="module")
def models():
    return ShapeLibrary.generate(n_train_per_category=2, n_test_per_category=0, seed=3).split("train")


def _grid_overlap(a_xz: np.ndarray, b_xz: np.ndarray, step: float = 0.002) -> int:
    """Number of grid points (``step`` metres) inside both convex hulls of two point sets."""
    lo = np.maximum(a_xz.min(0), b_xz.min(0))
    hi = np.minimum(a_xz.max(0), b_xz.max(0))
    if np.any(hi < lo):
        return 0
    gx, gz = np.meshgrid(np.arange(lo[0], hi[0] + step, step), np.arange(lo[1], hi[1] + step, step))
    pts = np.stack([gx.ravel(), gz.ravel()], axis=1)
    inside = [Path(p[ConvexHull(p).vertices]).contains_points(pts) for p in (a_xz, b_xz)]
    return int((inside[0] & inside[1]).sum())


@pytest.mark.parametrize("seed", range(4))
def test_objects_rest_on_table_inside_it_without_overlap(models, seed):
    cfg = SceneConfig(objects=(4, 6), distractors=(2, 3), tilt_prob=0.3, lying_prob=0.3)
    scene = sample_scene(models, np.random.default_rng(seed), cfg)
    assert cfg.objects[0] <= len(scene.objects) <= cfg.objects[1]
    assert [o.instance_id for o in scene.all_objects] == list(range(1, len(scene.all_objects) + 1))
    feet = []
    for o in scene.all_objects:
        v = o.table_vertices()
        assert abs(v[:, 1].min()) < 1e-9, f"{o.name} lowest point at y = {v[:, 1].min()}, not on the table"
        assert np.all(np.abs(v[:, 0]) <= scene.table_half_extent[0])
        assert np.all(np.abs(v[:, 2]) <= scene.table_half_extent[1])
        feet.append(v[:, [0, 2]])
    for i in range(len(feet)):
        for j in range(i + 1, len(feet)):
            # Vertical prisms over disjoint footprints cannot intersect; the footprints keep the gap.
            assert _grid_overlap(feet[i], feet[j]) == 0
            dist, _ = cKDTree(feet[j]).query(feet[i])
            assert dist.min() >= cfg.gap_m - 1e-9


def _square(x0: float, z0: float, side: float = 1.0) -> np.ndarray:
    return np.array([[x0, z0], [x0 + side, z0], [x0 + side, z0 + side], [x0, z0 + side]])


def test_polygons_separated_hand_cases():
    a = _square(0.0, 0.0)
    assert polygons_separated(a, _square(1.5, 0.0), gap=0.49)
    assert not polygons_separated(a, _square(1.5, 0.0), gap=0.51)
    assert not polygons_separated(a, _square(0.5, 0.5))  # overlapping
    assert not polygons_separated(a, _square(1.0, 0.0))  # touching along an edge
    # Diagonal neighbours: the true distance is 0.707 but only edge normals are tested (conservative).
    diag = _square(1.5, 1.5)
    assert polygons_separated(a, diag, gap=0.49)
    assert not polygons_separated(a, diag, gap=0.6)
    with pytest.raises(ValueError, match="polygons"):
        polygons_separated(a[:2], diag)


def _intersect_lp(a: np.ndarray, b: np.ndarray) -> bool:
    """Reference: whether two convex polygons share a point (LP feasibility of both half-plane sets)."""
    rows, rhs = [], []
    for poly in (a, b):
        hull = ConvexHull(poly)
        rows.append(hull.equations[:, :2])
        rhs.append(-hull.equations[:, 2])
    res = linprog(np.zeros(2), A_ub=np.concatenate(rows), b_ub=np.concatenate(rhs), bounds=[(None, None)] * 2)
    return res.status == 0


def test_polygons_separated_matches_lp_reference():
    rng = np.random.default_rng(0)
    outcomes = []
    for _ in range(100):
        a = rng.normal(size=(8, 2))
        b = rng.normal(size=(8, 2)) * rng.uniform(0.3, 1.5) + rng.uniform(-3.0, 3.0, size=2)
        a, b = a[ConvexHull(a).vertices], b[ConvexHull(b).vertices]
        separated = polygons_separated(a, b)
        assert separated == (not _intersect_lp(a, b))
        outcomes.append(separated)
    assert 20 < sum(outcomes) < 80  # both cases exercised


def test_orientations(models):
    bottles = [m for m in models if m.category == "bottle"]
    up = np.array([0.0, 1.0, 0.0])
    lying = sample_scene(bottles, np.random.default_rng(1),
                         SceneConfig(objects=(3, 3), distinct_categories=False, lying_prob=1.0, tilt_prob=0.0,
                                     distractors=(0, 0)))
    for o in lying.objects:
        assert o.pose_kind == "lying"
        assert abs(o.rotation[:, 1] @ up) < 1e-9  # model y (the bottle's axis) lies flat
        assert o.translation[1] == pytest.approx(rest_on_table(o.mesh.vertices, o.scale, o.rotation))
    tilted = sample_scene(models, np.random.default_rng(2),
                          SceneConfig(tilt_prob=1.0, lying_prob=0.0, tilt_deg=(10.0, 15.0)))
    for o in tilted.objects:
        angle = np.degrees(np.arccos(np.clip(o.rotation[:, 1] @ up, -1, 1)))
        assert o.pose_kind == "tilted" and 10.0 - 1e-6 <= angle <= 15.0 + 1e-6
    upright = sample_scene(models, np.random.default_rng(3), SceneConfig(tilt_prob=0.0, lying_prob=0.0))
    for o in upright.objects:
        np.testing.assert_allclose(o.rotation[:, 1], up, atol=1e-12)
        np.testing.assert_allclose(o.rotation.T @ o.rotation, np.eye(3), atol=1e-12)


def test_scales_categories_and_distractors(models):
    cfg = SceneConfig(scale_jitter=0.1, distractors=(2, 2), distractor_size_m=(0.05, 0.06))
    for seed in range(5):
        scene = sample_scene(models, np.random.default_rng(seed), cfg)
        cats = [o.category for o in scene.objects]
        assert len(set(cats)) == len(cats)  # distinct while there are enough categories
        for o in scene.objects:
            ratio = o.scale / np.linalg.norm(MEAN_SIZES_M[o.category])
            assert 0.9 - 1e-9 <= ratio <= 1.1 + 1e-9
            assert o.name in {m.name for m in models if m.category == o.category}
        for o in scene.distractors:
            assert o.category is None and o.is_distractor and 0.05 <= o.scale <= 0.06
        assert all(o.instance_id > len(scene.objects) for o in scene.distractors)


def test_same_seed_same_scene(models):
    a, b = (sample_scene(models, np.random.default_rng(7)) for _ in range(2))
    c = sample_scene(models, np.random.default_rng(8))
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    for oa, ob in zip(a.all_objects, b.all_objects, strict=True):
        np.testing.assert_array_equal(oa.pose, ob.pose)
    assert not all(np.array_equal(x.pose, y.pose) for x, y in zip(a.objects, c.objects, strict=False))


def test_look_at():
    eye, target = np.array([0.3, 0.5, 0.6]), np.array([0.05, 0.02, -0.01])
    T = look_at(eye, target)
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    cam_target = R @ target + T[:3, 3]
    np.testing.assert_allclose(cam_target[:2], 0.0, atol=1e-12)
    assert cam_target[2] == pytest.approx(np.linalg.norm(target - eye))
    np.testing.assert_allclose(T[:3, 3], -R @ eye)
    above = R @ (target + [0.0, 0.1, 0.0]) + T[:3, 3]
    assert above[1] < 0 and abs(R[0, 1]) < 1e-12  # up is up in the image, no roll
    with pytest.raises(ValueError, match="vertical"):
        look_at([0.0, 1.0, 0.0], [0.0, 0.0, 0.0])


def test_sample_view_ranges(models):
    cfg = SceneConfig(camera_distance_m=(0.5, 0.9), camera_elevation_deg=(30.0, 60.0), camera_roll_deg=5.0,
                      target_jitter_m=0.0, target_height_m=(0.0, 0.0))
    scene = sample_scene(models, np.random.default_rng(0), cfg)
    rng = np.random.default_rng(1)
    up = np.array([0.0, 1.0, 0.0])
    for _ in range(30):
        T = sample_view(scene, rng, cfg)
        R, t = T[:3, :3], T[:3, 3]
        c = R @ scene.centre + t  # the look-at point is on the optical axis
        np.testing.assert_allclose(c[:2], 0.0, atol=1e-9)
        assert 0.5 - 1e-9 <= c[2] <= 0.9 + 1e-9
        elevation = np.degrees(np.arcsin(-R[2] @ up))
        assert 30.0 - 1e-6 <= elevation <= 60.0 + 1e-6
        assert abs(R[0] @ up) <= np.sin(np.radians(5.0)) + 1e-9
        eye = -R.T @ t
        assert eye[1] > 0


def test_axis_angle_matrix():
    R = axis_angle_matrix([0.0, 0.0, 2.0], np.pi / 2)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="non-zero"):
        axis_angle_matrix([0.0, 0.0, 0.0], 1.0)


def test_invalid_configs(models):
    with pytest.raises(ValueError, match="objects"):
        SceneConfig(objects=(5, 3))
    with pytest.raises(ValueError, match="lying_prob"):
        SceneConfig(tilt_prob=0.7, lying_prob=0.5)
    with pytest.raises(ValueError, match="lying_categories"):
        SceneConfig(lying_categories=("sofa",))
    with pytest.raises(ValueError, match="camera_elevation_deg"):
        SceneConfig(camera_elevation_deg=(30.0, 95.0))
    with pytest.raises(ValueError, match="ShapeModel"):
        sample_scene([], np.random.default_rng(0))
    assert set(SceneConfig().lying_categories) <= set(CATEGORIES)
