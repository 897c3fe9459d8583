"""Tests of fsnet.geometry.boxes: corner order, transforms, projection, 2D boxes from masks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fsnet.constants import MASK_BACKGROUND, NOCS_REAL_INTRINSICS
from fsnet.geometry.boxes import (
    box_2d_from_mask,
    box_corners,
    box_corners_in_camera,
    box_edges,
    boxes_from_instance_mask,
    make_rt,
    project_box,
    transform_points,
)


def _rotations(n: int, seed: int) -> torch.Tensor:
    return torch.tensor(Rotation.random(n, random_state=seed).as_matrix())


def test_corner_order_is_nocs():
    corners = box_corners(torch.tensor([2.0, 4.0, 6.0]))
    expected = torch.tensor([
        [1, 2, 3], [1, 2, -3], [-1, 2, 3], [-1, 2, -3],
        [1, -2, 3], [1, -2, -3], [-1, -2, 3], [-1, -2, -3],
    ], dtype=torch.float32)
    assert torch.equal(corners, expected)


def test_box_corners_batched_and_dtype():
    size = torch.rand(2, 5, 3, dtype=torch.float64)
    corners = box_corners(size)
    assert corners.shape == (2, 5, 8, 3) and corners.dtype == torch.float64
    torch.testing.assert_close(corners[1, 3], box_corners(size[1, 3]))
    torch.testing.assert_close(corners.amax(-2) - corners.amin(-2), size)


def test_box_corners_rejects_bad_shape():
    with pytest.raises(ValueError, match=r"size: expected shape \(\.\.\., 3\)"):
        box_corners(torch.ones(4))


def test_box_edges_join_corners_differing_in_one_axis():
    edges = box_edges()
    assert edges.shape == (12, 2) and edges.dtype == torch.int64
    corners = box_corners(torch.tensor([2.0, 4.0, 6.0]))
    diff = (corners[edges[:, 0]] != corners[edges[:, 1]]).sum(-1)
    assert torch.all(diff == 1)
    axis = (corners[edges[:, 0]] != corners[edges[:, 1]]).int().argmax(-1)
    assert torch.bincount(axis, minlength=3).tolist() == [4, 4, 4]
    assert torch.bincount(edges.flatten(), minlength=8).tolist() == [3] * 8
    assert len({tuple(sorted(e)) for e in edges.tolist()}) == 12


def test_transform_points_matches_homogeneous_numpy():
    rng = np.random.default_rng(0)
    RT = rng.normal(size=(3, 4, 4))
    RT[:, 3] = [0.01, -0.02, 0.03, 1.5]  # a projective bottom row: the divide by w matters
    pts = rng.normal(size=(3, 7, 3))
    hom = np.concatenate([pts, np.ones((3, 7, 1))], -1) @ RT.transpose(0, 2, 1)
    expected = hom[..., :3] / hom[..., 3:]
    got = transform_points(torch.tensor(pts), torch.tensor(RT))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)
    # One transform broadcast over a batch of point sets.
    got = transform_points(torch.tensor(pts), torch.tensor(RT[0]))
    single = transform_points(torch.tensor(pts[2]), torch.tensor(RT[0]))
    np.testing.assert_allclose(got[2].numpy(), single.numpy())


def test_transform_points_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"RT: expected shape \(\.\.\., 4, 4\)"):
        transform_points(torch.zeros(5, 3), torch.eye(3))
    with pytest.raises(ValueError, match=r"points: expected shape \(\.\.\., N, 3\)"):
        transform_points(torch.zeros(3), torch.eye(4))


def test_make_rt_is_a_similarity():
    R = _rotations(4, 1)
    t = torch.randn(4, 3, dtype=torch.float64)
    s = torch.tensor([0.5, 1.0, 2.0, 3.0], dtype=torch.float64)
    RT = make_rt(R, t, s)
    assert RT.shape == (4, 4, 4)
    assert torch.equal(RT[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64).expand(4, 4))
    p = torch.randn(4, 6, 3, dtype=torch.float64)
    expected = s[:, None, None] * p @ R.transpose(-1, -2) + t[:, None]
    torch.testing.assert_close(transform_points(p, RT), expected)
    torch.testing.assert_close(make_rt(R, t)[:, :3, :3], R)
    # A single rotation broadcast against several translations.
    assert make_rt(R[0], t).shape == (4, 4, 4)


def test_box_corners_in_camera():
    R, t = _rotations(2, 2), torch.randn(2, 3, dtype=torch.float64)
    size = torch.rand(2, 3, dtype=torch.float64) + 0.1
    scale = torch.tensor([2.0, 0.5], dtype=torch.float64)
    got = box_corners_in_camera(make_rt(R, t, scale), size)
    expected = scale[:, None, None] * box_corners(size) @ R.mT + t[:, None]
    torch.testing.assert_close(got, expected)


def test_project_box_matches_pinhole():
    k = NOCS_REAL_INTRINSICS
    K = torch.tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]], dtype=torch.float64)
    R, t = _rotations(3, 3), torch.tensor([[0.1, -0.05, 0.8], [0.0, 0.0, 1.0], [-0.2, 0.1, 1.5]],
                                           dtype=torch.float64)
    size = torch.tensor([0.1, 0.2, 0.15], dtype=torch.float64)
    RT = make_rt(R, t)
    uv = project_box(RT, size, K)
    assert uv.shape == (3, 8, 2)
    p = box_corners_in_camera(RT, size)
    torch.testing.assert_close(uv[..., 0], k["fx"] * p[..., 0] / p[..., 2] + k["cx"])
    torch.testing.assert_close(uv[..., 1], k["fy"] * p[..., 1] / p[..., 2] + k["cy"])
    torch.testing.assert_close(project_box(RT, size, K.expand(3, 3, 3)), uv)


def test_box_2d_from_mask_hand_made():
    mask = np.zeros((10, 12), dtype=bool)
    mask[2:5, 3:7] = True
    mask[6, 1] = True
    assert box_2d_from_mask(mask) == (2, 1, 7, 7)  # y2, x2 exclusive
    assert box_2d_from_mask(torch.from_numpy(mask[::-1].copy())) == (3, 1, 8, 7)
    assert box_2d_from_mask(mask[::-1]) == (3, 1, 8, 7)  # negative-stride numpy view
    single = np.zeros((4, 4), dtype=np.uint8)
    single[3, 0] = 1
    assert box_2d_from_mask(single) == (3, 0, 4, 1)


def test_box_2d_from_mask_errors():
    with pytest.raises(ValueError, match="empty"):
        box_2d_from_mask(np.zeros((3, 3), dtype=bool))
    with pytest.raises(ValueError, match=r"expected a \(H, W\) image"):
        box_2d_from_mask(np.ones((2, 3, 3), dtype=bool))


def test_boxes_from_instance_mask():
    mask = np.full((9, 11), MASK_BACKGROUND, dtype=np.uint8)
    mask[1:4, 2:5] = 1
    mask[5:9, 0:11] = 2
    mask[0, 10] = 2
    boxes = boxes_from_instance_mask(mask, [2, 1, 7])
    assert boxes.dtype == torch.int64
    assert boxes.tolist() == [[0, 0, 9, 11], [1, 2, 4, 5], [0, 0, 0, 0]]  # id 7 absent: sentinel row
    for i, inst in enumerate([2, 1]):
        assert tuple(boxes[i].tolist()) == box_2d_from_mask(mask == inst)
    with pytest.raises(ValueError, match="integer instance-id image"):
        boxes_from_instance_mask(mask.astype(np.float32), [1])
    with pytest.raises(ValueError, match=r"ids: expected shape \(K,\)"):
        boxes_from_instance_mask(mask, [[1]])
