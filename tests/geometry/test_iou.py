"""Tests of fsnet.geometry.iou against hand values, Monte Carlo, scipy polytopes and a NOCS transcription."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest
import torch
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from fsnet.constants import MEAN_SIZES_M
from fsnet.geometry.boxes import make_rt
from fsnet.geometry.iou import MODES, SYMMETRY_STEPS, iou_3d, y_rotations

F64 = torch.float64


def _rt(R, t, scale=None) -> torch.Tensor:
    s = None if scale is None else torch.as_tensor(scale, dtype=F64)
    return make_rt(torch.as_tensor(R, dtype=F64), torch.as_tensor(t, dtype=F64), s)


def _random_pairs(n: int, seed: int, spread: float = 0.05):
    """Random overlapping oriented boxes: (RT_1, size_1, RT_2, size_2) as float64 tensors."""
    rng = np.random.default_rng(seed)
    R1 = Rotation.random(n, random_state=rng).as_matrix()
    R2 = Rotation.random(n, random_state=rng).as_matrix()
    t1 = rng.normal(size=(n, 3)) * 0.1 + [0.0, 0.0, 0.8]
    t2 = t1 + rng.normal(size=(n, 3)) * spread
    s1 = rng.uniform(0.05, 0.3, (n, 3))
    s2 = rng.uniform(0.05, 0.3, (n, 3))
    return _rt(R1, t1), torch.tensor(s1), _rt(R2, t2), torch.tensor(s2)


# ------------------------------------------------------------------------------ independent references
def _halfspaces(RT: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Rows [n, -c] of the 6 face half-spaces n.x <= c of an oriented box (scipy's A x + b <= 0)."""
    R, t = RT[:3, :3], RT[:3, 3]
    rows = []
    for e, s in itertools.product(range(3), (1.0, -1.0)):
        n = s * R[:, e]
        rows.append(np.r_[n, -(n @ t + size[e] / 2)])
    return np.array(rows)


def _polytope_iou(RT_1, s_1, RT_2, s_2) -> float:
    """Exact IoU through scipy: the intersection as a half-space intersection, its convex hull volume."""
    H = np.vstack([_halfspaces(RT_1, s_1), _halfspaces(RT_2, s_2)])
    A, b = H[:, :3], -H[:, 3]
    # Chebyshev centre: an interior point, and the radius of the largest inscribed ball.
    res = linprog(np.r_[0, 0, 0, -1], A_ub=np.c_[A, np.linalg.norm(A, axis=1)], b_ub=b,
                  bounds=[(None, None)] * 3 + [(0, None)])
    v1, v2 = np.prod(s_1), np.prod(s_2)
    inter = 0.0
    if res.status == 0 and res.x[3] > 1e-9:
        inter = ConvexHull(HalfspaceIntersection(H, res.x[:3]).intersections).volume
    return inter / (v1 + v2 - inter)


def _monte_carlo_iou(RT_1, s_1, RT_2, s_2, n: int, rng) -> float:
    """IoU estimated from ``n`` uniform points in box 1 (inside-box-2 fraction times vol 1)."""
    local = (rng.random((n, 3)) - 0.5) * s_1
    pts = local @ RT_1[:3, :3].T + RT_1[:3, 3]
    in_2 = np.all(np.abs((pts - RT_2[:3, 3]) @ RT_2[:3, :3]) <= s_2 / 2, axis=1)
    v1, v2 = np.prod(s_1), np.prod(s_2)
    inter = in_2.mean() * v1
    return inter / (v1 + v2 - inter)


def _nocs_get_3d_bbox(scale):
    bbox_3d = np.array([[scale[0] / 2, +scale[1] / 2, scale[2] / 2],
                        [scale[0] / 2, +scale[1] / 2, -scale[2] / 2],
                        [-scale[0] / 2, +scale[1] / 2, scale[2] / 2],
                        [-scale[0] / 2, +scale[1] / 2, -scale[2] / 2],
                        [+scale[0] / 2, -scale[1] / 2, scale[2] / 2],
                        [+scale[0] / 2, -scale[1] / 2, -scale[2] / 2],
                        [-scale[0] / 2, -scale[1] / 2, scale[2] / 2],
                        [-scale[0] / 2, -scale[1] / 2, -scale[2] / 2]])
    return bbox_3d.transpose()


def _nocs_transform_coordinates_3d(coordinates, RT):
    coordinates = np.vstack([coordinates, np.ones((1, coordinates.shape[1]), dtype=np.float32)])
    new_coordinates = RT @ coordinates
    return new_coordinates[:3, :] / new_coordinates[3, :]


def _nocs_iou(RT_1, RT_2, scales_1, scales_2, symmetric):
    """Plain per-pair transcription of the NOCS ``compute_3d_iou_new``, defect included."""
    def asymmetric_3d_iou(RT_1, RT_2, scales_1, scales_2):
        bbox_3d_1 = _nocs_transform_coordinates_3d(_nocs_get_3d_bbox(scales_1), RT_1)
        bbox_3d_2 = _nocs_transform_coordinates_3d(_nocs_get_3d_bbox(scales_2), RT_2)
        bbox_1_max = np.amax(bbox_3d_1, axis=0)
        bbox_1_min = np.amin(bbox_3d_1, axis=0)
        bbox_2_max = np.amax(bbox_3d_2, axis=0)
        bbox_2_min = np.amin(bbox_3d_2, axis=0)
        overlap_min = np.maximum(bbox_1_min, bbox_2_min)
        overlap_max = np.minimum(bbox_1_max, bbox_2_max)
        if np.amin(overlap_max - overlap_min) < 0:
            intersections = 0
        else:
            intersections = np.prod(overlap_max - overlap_min)
        union = np.prod(bbox_1_max - bbox_1_min) + np.prod(bbox_2_max - bbox_2_min) - intersections
        return intersections / union

    if not symmetric:
        return asymmetric_3d_iou(RT_1, RT_2, scales_1, scales_2)

    def y_rotation_matrix(theta):
        return np.array([[np.cos(theta), 0, np.sin(theta), 0],
                         [0, 1, 0, 0],
                         [-np.sin(theta), 0, np.cos(theta), 0],
                         [0, 0, 0, 1]])

    n = 20
    max_iou = 0
    for i in range(n):
        rotated_RT_1 = RT_1 @ y_rotation_matrix(2 * math.pi * i / float(n))
        max_iou = max(max_iou, asymmetric_3d_iou(rotated_RT_1, RT_2, scales_1, scales_2))
    return max_iou


# ----------------------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("mode", MODES)
def test_identical_boxes_give_one(mode):
    RT_1, s_1, _, _ = _random_pairs(8, 0)
    iou = iou_3d(RT_1, s_1, RT_1, s_1, mode=mode)
    assert iou.dtype == F64 and iou.shape == (8,)
    torch.testing.assert_close(iou, torch.ones(8, dtype=F64), atol=1e-8, rtol=0)


@pytest.mark.parametrize("mode", ["aabb", "exact"])
def test_disjoint_boxes_give_zero(mode):
    RT_1, s_1, RT_2, s_2 = _random_pairs(6, 1)
    RT_2 = RT_2.clone()
    RT_2[:, 0, 3] += 1.0  # 1 m away, boxes are at most 0.3 m wide
    assert torch.all(iou_3d(RT_1, s_1, RT_2, s_2, mode=mode) == 0)


def test_legacy_can_overlap_disjoint_boxes():
    """The NOCS defect compares per-corner (x, y, z) ranges, which far-apart boxes can share."""
    one = torch.full((3,), 0.1, dtype=F64)
    RT_1, RT_2 = _rt(np.eye(3), [0.0, 0.0, 1.0]), _rt(np.eye(3), [0.5, 0.0, 1.0])
    legacy = iou_3d(RT_1, one, RT_2, one, mode="nocs_legacy").item()
    assert legacy > 0.1 and iou_3d(RT_1, one, RT_2, one, mode="exact").item() == 0
    ref = _nocs_iou(RT_1.numpy(), RT_2.numpy(), one.numpy(), one.numpy(), False)
    assert legacy == pytest.approx(ref, abs=1e-12)


@pytest.mark.parametrize("mode", ["aabb", "exact"])
def test_unit_boxes_shifted_by_half_a_side(mode):
    one = torch.ones(3, dtype=F64)
    RT_2 = torch.eye(4, dtype=F64)
    RT_2[0, 3] = 0.5
    iou = iou_3d(torch.eye(4, dtype=F64), one, RT_2, one, mode=mode)
    assert abs(iou.item() - 1.0 / 3.0) < 1e-8


def test_touching_boxes_give_zero():
    one = torch.ones(3, dtype=F64)
    RT_2 = torch.eye(4, dtype=F64)
    RT_2[0, 3] = 1.0  # face to face
    for mode in ("aabb", "exact"):
        assert iou_3d(torch.eye(4, dtype=F64), one, RT_2, one, mode=mode).item() < 1e-8


def test_exact_matches_monte_carlo():
    RT_1, s_1, RT_2, s_2 = _random_pairs(4, 2)
    exact = iou_3d(RT_1, s_1, RT_2, s_2).numpy()
    rng = np.random.default_rng(123)
    for k in range(4):
        mc = _monte_carlo_iou(RT_1[k].numpy(), s_1[k].numpy(), RT_2[k].numpy(), s_2[k].numpy(), 200_000, rng)
        assert abs(exact[k] - mc) < 0.01
    assert np.all(exact > 0.02)  # the pairs do overlap, the comparison means something


def test_exact_matches_polytope_reference_random():
    RT_1, s_1, RT_2, s_2 = _random_pairs(40, 3, spread=0.1)
    exact = iou_3d(RT_1, s_1, RT_2, s_2).numpy()
    ref = [_polytope_iou(RT_1[k].numpy(), s_1[k].numpy(), RT_2[k].numpy(), s_2[k].numpy()) for k in range(40)]
    np.testing.assert_allclose(exact, ref, atol=1e-8, rtol=0)
    assert np.count_nonzero(np.asarray(ref) > 0.01) > 20


def test_exact_matches_polytope_reference_degenerate():
    """Coplanar faces, edges on faces, shared vertices: 45-degree turns and grid offsets."""
    rng = np.random.default_rng(4)
    cases = []
    for _ in range(60):
        R1 = Rotation.from_euler("xyz", rng.integers(0, 8, 3) * 45, degrees=True).as_matrix()
        R2 = Rotation.from_euler("xyz", rng.integers(0, 8, 3) * 45, degrees=True).as_matrix()
        s1, s2 = rng.integers(1, 4, 3) * 0.5, rng.integers(1, 4, 3) * math.sqrt(2) / 4
        t1, t2 = rng.integers(-2, 3, 3) * 0.25, rng.integers(-2, 3, 3) * math.sqrt(2) / 4
        cases.append((_rt(R1, t1).numpy(), s1, _rt(R2, t2).numpy(), s2))
    RT_1, s_1, RT_2, s_2 = (torch.tensor(np.stack(x)) for x in zip(*cases, strict=True))
    exact = iou_3d(RT_1, s_1, RT_2, s_2).numpy()
    swapped = iou_3d(RT_2, s_2, RT_1, s_1).numpy()
    ref = [_polytope_iou(*case) for case in cases]
    np.testing.assert_allclose(exact, ref, atol=1e-8, rtol=0)
    np.testing.assert_allclose(swapped, ref, atol=1e-8, rtol=0)


def test_exact_nearly_parallel_faces():
    """Identical boxes turned by 1e-12 .. 1e-3 rad: the ill-conditioned regime stays accurate."""
    rng = np.random.default_rng(17)
    cases = []
    for k, log_angle in enumerate(np.linspace(-12, -3, 19)):
        R1 = Rotation.random(random_state=rng).as_matrix()
        axis = np.zeros(3)
        axis[k % 3] = 10.0 ** log_angle
        R2 = R1 @ Rotation.from_rotvec(axis).as_matrix()
        t, s = rng.normal(size=3) * 0.1, rng.uniform(0.05, 0.3, 3)
        cases.append((_rt(R1, t).numpy(), s, _rt(R2, t).numpy(), s))
    RT_1, s_1, RT_2, s_2 = (torch.tensor(np.stack(x)) for x in zip(*cases, strict=True))
    ref = [_polytope_iou(*case) for case in cases]
    np.testing.assert_allclose(iou_3d(RT_1, s_1, RT_2, s_2).numpy(), ref, atol=1e-6, rtol=0)


def test_exact_equals_aabb_for_axis_aligned_boxes():
    rng = np.random.default_rng(5)
    n = 200
    perms = [np.eye(3)[list(p)] for p in itertools.permutations(range(3))]
    R = np.stack([perms[i] * np.linalg.det(perms[i]) for i in rng.integers(0, 6, 2 * n)])  # 90-degree turns
    # Sizes and offsets on a grid, so that many faces are coplanar or touch.
    s = rng.integers(1, 5, (2 * n, 3)) * 0.25
    t = rng.integers(-3, 4, (2 * n, 3)) * 0.125
    RT = _rt(R, t)
    size = torch.tensor(s)
    exact = iou_3d(RT[:n], size[:n], RT[n:], size[n:], mode="exact")
    aabb = iou_3d(RT[:n], size[:n], RT[n:], size[n:], mode="aabb")
    torch.testing.assert_close(exact, aabb, atol=1e-8, rtol=0)
    assert (aabb > 0).sum() > n // 4 and (aabb == 0).sum() > 10


def test_exact_is_symmetric_and_invariant():
    RT_1, s_1, RT_2, s_2 = _random_pairs(50, 6, spread=0.08)
    base = iou_3d(RT_1, s_1, RT_2, s_2)
    torch.testing.assert_close(iou_3d(RT_2, s_2, RT_1, s_1), base, atol=1e-9, rtol=0)
    # A common rigid transform of both boxes.
    G = _rt(Rotation.random(random_state=7).as_matrix(), [0.3, -1.0, 2.0])
    torch.testing.assert_close(iou_3d(G @ RT_1, s_1, G @ RT_2, s_2), base, atol=1e-9, rtol=0)
    # A common scale of the whole scene: positions and sizes times 3.7.
    scale = 3.7
    S1, S2 = RT_1.clone(), RT_2.clone()
    S1[:, :3, 3] *= scale
    S2[:, :3, 3] *= scale
    torch.testing.assert_close(iou_3d(S1, scale * s_1, S2, scale * s_2), base, atol=1e-9, rtol=0)


def test_exact_ignores_reflections_of_the_box_axes():
    RT_1, s_1, RT_2, s_2 = _random_pairs(10, 8)
    flip = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=F64))  # a box is symmetric under it
    torch.testing.assert_close(iou_3d(RT_1 @ flip, s_1, RT_2, s_2), iou_3d(RT_1, s_1, RT_2, s_2),
                               atol=1e-9, rtol=0)


def test_legacy_matches_nocs_transcription():
    RT_1, s_1, RT_2, s_2 = _random_pairs(30, 9, spread=0.03)
    sym = torch.arange(30) % 2 == 0
    got = iou_3d(RT_1, s_1, RT_2, s_2, mode="nocs_legacy", symmetric=sym).numpy()
    ref = [_nocs_iou(RT_1[k].numpy(), RT_2[k].numpy(), s_1[k].numpy(), s_2[k].numpy(), bool(sym[k]))
           for k in range(30)]
    np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)
    assert np.count_nonzero(np.asarray(ref) > 0) > 10


def test_legacy_laptop_turned_half_a_turn():
    size = torch.tensor(MEAN_SIZES_M["laptop"], dtype=F64)
    RT = _rt(np.eye(3), [0.0, 0.0, 0.9])
    turned = RT @ y_rotations()[SYMMETRY_STEPS // 2]  # 180 degrees about y: the same box
    legacy = iou_3d(RT, size, turned, size, mode="nocs_legacy").item()
    assert 0.04 < legacy < 0.07
    assert legacy == pytest.approx(_nocs_iou(RT.numpy(), turned.numpy(), size.numpy(), size.numpy(), False),
                                   abs=1e-12)
    for mode in ("aabb", "exact"):
        assert iou_3d(RT, size, turned, size, mode=mode).item() == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize("mode", MODES)
def test_scale_in_rt_equals_scaled_size(mode):
    RT_1, s_1, RT_2, s_2 = _random_pairs(12, 10, spread=0.03)
    k1 = torch.rand(12, dtype=F64) + 0.5
    k2 = torch.rand(12, dtype=F64) + 0.5
    sR_1, sR_2 = RT_1.clone(), RT_2.clone()
    sR_1[:, :3, :3] *= k1[:, None, None]
    sR_2[:, :3, :3] *= k2[:, None, None]
    sym = torch.arange(12) % 3 == 0
    with_scale = iou_3d(sR_1, s_1 / k1[:, None], sR_2, s_2 / k2[:, None], mode=mode, symmetric=sym)
    plain = iou_3d(RT_1, s_1, RT_2, s_2, mode=mode, symmetric=sym)
    torch.testing.assert_close(with_scale, plain, atol=1e-9, rtol=0)


@pytest.mark.parametrize("mode", MODES)
def test_symmetric_sweep_is_max_over_turns(mode):
    RT_1, s_1, RT_2, s_2 = _random_pairs(10, 11, spread=0.02)
    swept = iou_3d(RT_1, s_1, RT_2, s_2, mode=mode, symmetric=torch.ones(10, dtype=torch.bool))
    turns = RT_1[:, None] @ y_rotations()  # (10, 20, 4, 4)
    brute = iou_3d(turns, s_1[:, None], RT_2[:, None], s_2[:, None], mode=mode).amax(-1)
    torch.testing.assert_close(swept, brute, atol=1e-12, rtol=0)
    assert torch.all(swept >= iou_3d(RT_1, s_1, RT_2, s_2, mode=mode) - 1e-12)


def test_symmetric_sweep_recovers_a_quarter_turn():
    size = torch.tensor([0.1, 0.3, 0.2], dtype=F64)
    RT = _rt(Rotation.random(random_state=12).as_matrix(), [0.0, 0.1, 0.7])
    quarter = RT @ y_rotations()[5]  # 5 * 18 = 90 degrees
    assert iou_3d(quarter, size, RT, size).item() < 0.9
    assert iou_3d(quarter, size, RT, size, symmetric=True).item() == pytest.approx(1.0, abs=1e-8)


def test_broadcasting_over_leading_dims():
    RT_1, s_1, RT_2, s_2 = _random_pairs(5, 13)
    grid = iou_3d(RT_1[:, None], s_1[:, None], RT_2[None], s_2[None])  # all 5 x 5 pairs
    assert grid.shape == (5, 5)
    torch.testing.assert_close(grid.diagonal(), iou_3d(RT_1, s_1, RT_2, s_2))
    one = iou_3d(RT_1[0], s_1[0], RT_2, s_2, symmetric=torch.tensor([True, False, True, False, True]))
    assert one.shape == (5,)
    assert iou_3d(RT_1[0], s_1[0], RT_2[0], s_2[0]).shape == ()


def test_float32_close_to_float64():
    RT_1, s_1, RT_2, s_2 = _random_pairs(20, 14)
    f32 = iou_3d(RT_1, s_1, RT_2, s_2, dtype=torch.float32)
    assert f32.dtype == torch.float32
    torch.testing.assert_close(f32.double(), iou_3d(RT_1, s_1, RT_2, s_2), atol=1e-4, rtol=0)


def test_exact_zero_size_box_gives_zero():
    RT_1, s_1, RT_2, s_2 = _random_pairs(3, 15)
    s_1 = s_1.clone()
    s_1[:, 1] = 0.0  # a flat box: no volume (its tilted axis-aligned box would have some)
    assert torch.all(iou_3d(RT_1, s_1, RT_2, s_2) == 0)
    assert torch.all(iou_3d(RT_1, s_1, RT_1, s_1) == 0)  # zero union: 0, not nan


def test_errors():
    eye, one = torch.eye(4, dtype=F64), torch.ones(3, dtype=F64)
    with pytest.raises(ValueError, match=r"unknown IoU mode 'iou'.*'exact', 'aabb', 'nocs_legacy'"):
        iou_3d(eye, one, eye, one, mode="iou")
    with pytest.raises(ValueError, match=r"RT_2: expected shape \(\.\.\., 4, 4\)"):
        iou_3d(eye, one, torch.eye(3), one)
    with pytest.raises(ValueError, match=r"size_1: expected shape \(\.\.\., 3\)"):
        iou_3d(eye, torch.ones(2), eye, one)
    with pytest.raises(ValueError, match="sizes must be >= 0"):
        iou_3d(eye, -one, eye, one)
    with pytest.raises(ValueError, match="non-finite"):
        iou_3d(eye, one * math.nan, eye, one)
    with pytest.raises(ValueError, match="do not broadcast"):
        iou_3d(eye.expand(2, 4, 4), one, eye.expand(3, 4, 4), one)
    with pytest.raises(ValueError, match="symmetric: expected a bool"):
        iou_3d(eye, one, eye, one, symmetric=torch.tensor(1))
    skew = eye.clone()
    skew[0, 1] = 0.5
    with pytest.raises(ValueError, match="orthogonal columns"):
        iou_3d(skew, one, eye, one)
    assert iou_3d(skew, one, eye, one, mode="aabb").item() > 0  # corner modes take any transform
    projective = eye.clone()
    projective[3, 0] = 0.1
    with pytest.raises(ValueError, match=r"bottom row \(0, 0, 0, w\)"):
        iou_3d(eye, one, projective, one)


@pytest.mark.slow
def test_exact_speed_20k_pairs_20_turns():
    """The metric's workload: 20k pairs, all swept in 20 steps (400k exact IoUs)."""
    torch.set_num_threads(1)
    RT_1, s_1, RT_2, s_2 = _random_pairs(20_000, 16, spread=0.02)
    sym = torch.ones(20_000, dtype=torch.bool)
    iou_3d(RT_1[:100], s_1[:100], RT_2[:100], s_2[:100], symmetric=sym[:100])
    start = time.process_time()
    iou = iou_3d(RT_1, s_1, RT_2, s_2, symmetric=sym)
    elapsed = time.process_time() - start
    assert iou.shape == (20_000,) and torch.all(iou > 0)
    assert elapsed < 5.0, f"20k x 20 exact IoUs took {elapsed:.2f} s of CPU"
