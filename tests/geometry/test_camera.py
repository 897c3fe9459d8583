"""Tests of fsnet.geometry.camera: intrinsics, depth back-projection, projection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsnet.constants import NOCS_REAL_INTRINSICS
from fsnet.geometry.camera import (
    depth_to_points,
    intrinsics_from_dict,
    intrinsics_matrix,
    nocs_real_intrinsics,
    project_points,
)

F64 = torch.float64


def _small_K(dtype=F64) -> torch.Tensor:
    return intrinsics_matrix(100.0, 50.0, 2.0, 1.0, dtype=dtype)


# ------------------------------------------------------------------------------------------- intrinsics
def test_intrinsics_matrix_hand_values():
    K = intrinsics_matrix(500.0, 400.0, 320.0, 240.0, dtype=F64)
    assert torch.equal(K, torch.tensor([[500.0, 0, 320], [0, 400, 240], [0, 0, 1]], dtype=F64))
    assert intrinsics_matrix(1.0, 1.0, 0.0, 0.0).dtype == torch.get_default_dtype()
    Kb = intrinsics_matrix(torch.tensor([1.0, 2.0]), 3.0, 4.0, 5.0)
    assert Kb.shape == (2, 3, 3) and Kb[1, 0, 0] == 2.0 and Kb[0, 1, 1] == 3.0


def test_nocs_intrinsics_from_constants():
    K = nocs_real_intrinsics(dtype=F64)
    c = NOCS_REAL_INTRINSICS
    assert torch.equal(K, intrinsics_matrix(c["fx"], c["fy"], c["cx"], c["cy"], dtype=F64))
    assert torch.equal(intrinsics_from_dict(c, dtype=F64), K)
    assert K[0, 2].item() == c["cx"] and K[1, 1].item() == c["fy"]


def test_intrinsics_errors():
    with pytest.raises(ValueError, match=r"missing keys \['cy'\]"):
        intrinsics_from_dict({"fx": 1.0, "fy": 1.0, "cx": 0.0})
    with pytest.raises(ValueError, match="focal lengths must be > 0"):
        intrinsics_matrix(0.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="do not broadcast"):
        intrinsics_matrix(torch.ones(2), torch.ones(3), 0.0, 0.0)


# ------------------------------------------------------------------------------------------ back-projection
def test_depth_to_points_hand_values():
    depth = np.zeros((4, 5), dtype=np.uint16)
    depth[3, 4] = 1000  # 1 m
    depth[0, 2] = 500
    points, pixels = depth_to_points(depth, _small_K())
    assert pixels.dtype == torch.int64
    assert pixels.tolist() == [[0, 2], [3, 4]]  # row-major, zeros skipped
    # (row 3, col 4): x = (4 - 2) / 100 * 1, y = (3 - 1) / 50 * 1; (row 0, col 2): x = 0, y = -1/50 * 0.5
    expected = torch.tensor([[0.0, -0.01, 0.5], [0.02, 0.04, 1.0]], dtype=F64)
    assert points.dtype == F64
    assert torch.allclose(points, expected, atol=1e-12)


def test_depth_to_points_mask_types_and_dtypes():
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 3000, size=(6, 7)).astype(np.uint16)
    depth[0, :] = 0
    mask = rng.random((6, 7)) > 0.5
    pts, pix = depth_to_points(depth, _small_K(), mask=mask)
    expected_n = int(((depth > 0) & mask).sum())
    assert pts.shape == (expected_n, 3) and pix.shape == (expected_n, 2)
    assert mask[pix[:, 0].numpy(), pix[:, 1].numpy()].all()
    # Same result from torch inputs (int32 depth, torch mask), float32 via K.
    pts32, pix32 = depth_to_points(torch.from_numpy(depth.astype(np.int32)), _small_K(torch.float32),
                                   mask=torch.from_numpy(mask))
    assert pts32.dtype == torch.float32 and torch.equal(pix32, pix)
    assert torch.allclose(pts32.double(), pts, atol=1e-6)
    # numpy K gives torch's default dtype; a float depth map in metres with depth_scale=1.
    pts_np, _ = depth_to_points(depth.astype(np.float64) / 1000.0, _small_K().numpy(), mask=mask,
                                depth_scale=1.0)
    assert pts_np.dtype == torch.get_default_dtype()
    assert torch.allclose(pts_np.double(), pts, atol=1e-6)


def test_depth_to_points_skips_invalid_float_depth():
    depth = torch.tensor([[1.0, float("nan"), -2.0, float("inf"), 0.0]], dtype=F64)
    pts, pix = depth_to_points(depth, _small_K(), depth_scale=1.0)
    assert pix.tolist() == [[0, 0]] and pts.shape == (1, 3)


def test_depth_to_points_general_intrinsics_against_matrix_inverse():
    # A skewed K: every entry of K^-1 matters, so a swapped row/col term shows.
    K = torch.tensor([[520.0, 3.5, 310.0], [0.0, 505.0, 250.0], [0.0, 0.0, 1.0]], dtype=F64)
    rng = np.random.default_rng(3)
    depth = rng.integers(0, 2500, size=(9, 11)).astype(np.uint16)
    points, pixels = depth_to_points(depth, K)
    uv1 = torch.stack([pixels[:, 1].double(), pixels[:, 0].double(), torch.ones(len(pixels), dtype=F64)], -1)
    z = torch.from_numpy(depth[pixels[:, 0].numpy(), pixels[:, 1].numpy()] * 1e-3)
    assert torch.allclose(points, torch.linalg.solve(K, uv1.T).T * z[:, None], atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_round_trip_depth_to_points_and_projection(dtype):
    rng = np.random.default_rng(1)
    c = NOCS_REAL_INTRINSICS
    depth = rng.integers(200, 4000, size=(c["height"], c["width"])).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.3] = 0
    mask = np.zeros(depth.shape, dtype=bool)
    mask[rng.integers(0, c["height"], 300), rng.integers(0, c["width"], 300)] = True  # random pixels
    K = nocs_real_intrinsics(dtype=dtype)
    pts, pix = depth_to_points(depth, K, mask=mask)
    assert pts.shape[0] == int(((depth > 0) & mask).sum()) > 100
    assert torch.allclose(pts[:, 2].double(), torch.from_numpy(depth[pix[:, 0], pix[:, 1]] * 1e-3), atol=1e-6)
    uv = project_points(pts, K)
    assert uv.dtype == dtype
    tol = 1e-3 if dtype == torch.float32 else 1e-9
    assert torch.allclose(uv, pix.flip(-1).to(dtype), atol=tol)  # (u, v) = (col, row)


# ------------------------------------------------------------------------------------------- projection
def test_project_points_batched_against_naive():
    g = torch.Generator().manual_seed(2)
    pts = torch.randn(3, 10, 3, generator=g, dtype=F64) * 0.1 + torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    K = torch.stack([intrinsics_matrix(500.0 + 10 * i, 480.0, 320.0 - i, 240.0, dtype=F64) for i in range(3)])
    uv = project_points(pts, K)
    assert uv.shape == (3, 10, 2)
    for b in range(3):
        for n in range(10):
            x, y, z = pts[b, n].tolist()
            u = K[b, 0, 0].item() * x / z + K[b, 0, 2].item()
            v = K[b, 1, 1].item() * y / z + K[b, 1, 2].item()
            assert abs(uv[b, n, 0].item() - u) < 1e-9 and abs(uv[b, n, 1].item() - v) < 1e-9
    # A single K broadcasts over batch dims.
    assert torch.allclose(project_points(pts, K[0]), torch.stack([project_points(p, K[0]) for p in pts]))


def test_camera_errors():
    K = _small_K()
    with pytest.raises(ValueError, match=r"depth: expected shape \(H, W\)"):
        depth_to_points(np.zeros((2, 3, 3), dtype=np.uint16), K)
    with pytest.raises(ValueError, match="depth: expected a numpy array or torch tensor"):
        depth_to_points([[1, 2]], K)
    with pytest.raises(ValueError, match="depth: expected an integer or floating depth map"):
        depth_to_points(np.ones((2, 3), dtype=bool), K)
    with pytest.raises(ValueError, match=r"mask: expected shape \(2, 3\)"):
        depth_to_points(np.ones((2, 3), dtype=np.uint16), K, mask=np.ones((3, 2), dtype=bool))
    with pytest.raises(ValueError, match="mask: expected a bool"):
        depth_to_points(np.ones((2, 3), dtype=np.uint16), K, mask=np.ones((2, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="is K transposed"):
        depth_to_points(np.ones((2, 3), dtype=np.uint16), K.T)
    with pytest.raises(ValueError, match="depth_scale"):
        depth_to_points(np.ones((2, 3), dtype=np.uint16), K, depth_scale=0.0)
    with pytest.raises(ValueError, match=r"K: expected shape \(3, 3\) or"):
        project_points(torch.ones(4, 3, dtype=F64), torch.eye(4, dtype=F64))
    with pytest.raises(ValueError, match=r"points: expected shape \(\.\.\., N, 3\)"):
        project_points(torch.ones(3, dtype=F64), K)
    with pytest.raises(ValueError, match="does not broadcast"):
        project_points(torch.ones(2, 4, 3, dtype=F64), K.expand(3, 3, 3))


def test_intrinsics_check_is_torch_allclose_for_one_and_for_a_batch():
    from fsnet.geometry.checks import check_intrinsics

    good = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=torch.float64)
    for last, ok in (([0, 0, 1 + 1e-7], True), ([1e-9, 0, 1], True), ([0, 0, 1.01], False), ([320, 240, 1], False),
                     ([0, 0, float("nan")], False)):
        K = good.clone()
        K[2] = torch.tensor(last, dtype=torch.float64)
        assert torch.allclose(K[2], good[2]) == ok
        for candidate in (K, K.expand(2, 3, 3), K.numpy()):
            if ok:
                check_intrinsics(candidate)
            else:
                with pytest.raises(ValueError, match=r"K: last row must be \[0, 0, 1\]"):
                    check_intrinsics(candidate)


def test_depth_to_points_without_pixels_gives_the_same_points():
    depth = np.array([[1000, 0, 1200], [0, 1500, 900]], dtype=np.uint16)
    points, pixels = depth_to_points(depth, _small_K())
    alone, none = depth_to_points(depth, _small_K(), with_pixels=False)
    assert none is None and torch.equal(alone, points) and pixels.shape == (4, 2)
