"""Tests of fsnet.geometry.pose_error: rotation/translation errors, NOCS rules, ADD and ADD-S."""

from __future__ import annotations

import math

import pytest
import torch
from scipy.spatial import cKDTree

from fsnet.geometry.pose_error import (
    add,
    add_s,
    nocs_pose_errors,
    remove_scale,
    rotation_error_deg,
    translation_error_cm,
)
from fsnet.geometry.rotation import axis_angle_to_matrix, geodesic_angle, random_rotation, rotation_about_y

F64 = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _rt(R: torch.Tensor, t: torch.Tensor, s: torch.Tensor | float = 1.0) -> torch.Tensor:
    s = torch.as_tensor(s, dtype=R.dtype)
    RT = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype)
    RT[..., :3, :3] = s[..., None, None] * R
    RT[..., :3, 3] = t
    RT[..., 3, 3] = 1.0
    return RT


# ------------------------------------------------------------------------------------------ rotation error
def test_rotation_error_hand_values():
    eye = torch.eye(3, dtype=F64)
    R = rotation_about_y(torch.tensor([0.0, math.pi / 2, math.pi, -math.pi / 6], dtype=F64))
    assert torch.allclose(rotation_error_deg(R, eye), torch.tensor([0.0, 90.0, 180.0, 30.0], dtype=F64),
                          atol=1e-6)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotation_error_removes_scale(dtype):
    R1 = random_rotation(30, _gen(1), dtype=dtype)
    R2 = random_rotation(30, _gen(2), dtype=dtype)
    s1 = torch.rand(30, generator=_gen(3), dtype=dtype) * 3 + 0.05
    s2 = torch.rand(30, generator=_gen(4), dtype=dtype) * 3 + 0.05
    pure = rotation_error_deg(R1, R2)
    assert torch.allclose(pure, torch.rad2deg(geodesic_angle(R1, R2)))
    scaled = rotation_error_deg(s1[:, None, None] * R1, s2[:, None, None] * R2)
    assert torch.allclose(scaled, pure, atol=1e-2 if dtype == torch.float32 else 1e-9)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    assert torch.allclose(remove_scale(s1[:, None, None] * R1), R1, atol=tol)


def test_rotation_error_identical_float32_is_zero_not_nan():
    R = random_rotation(100, _gen(5), dtype=torch.float32)
    err = rotation_error_deg(R * 0.37, R)
    assert not torch.isnan(err).any() and (err < 0.1).all()


def test_symmetric_error_ignores_rotation_about_y():
    R_gt = random_rotation(20, _gen(6), dtype=F64)
    alpha = torch.linspace(-3.0, 3.0, 20, dtype=F64)
    R_pred = R_gt @ rotation_about_y(alpha)
    sym = torch.ones(20, dtype=torch.bool)
    zeros = torch.zeros(20, dtype=F64)
    assert torch.allclose(rotation_error_deg(R_pred, R_gt, symmetric=sym), zeros, atol=1e-5)
    assert torch.allclose(rotation_error_deg(R_pred, R_gt, symmetric=False), torch.rad2deg(alpha.abs()),
                          atol=1e-6)
    # A tilt of the y axis by 20 degrees costs 20 degrees, whatever the spin about y on top.
    tilt = axis_angle_to_matrix(torch.tensor([1.0, 0.0, 0.0], dtype=F64), math.radians(20.0))
    err = rotation_error_deg(R_gt @ tilt @ rotation_about_y(alpha), R_gt, symmetric=True)
    assert torch.allclose(err, torch.full((20,), 20.0, dtype=F64), atol=1e-6)


def test_degenerate_rotation_gives_nan():
    err = rotation_error_deg(torch.zeros(2, 3, 3, dtype=F64), torch.eye(3, dtype=F64))
    assert torch.isnan(err).all()
    assert torch.isnan(remove_scale(-torch.eye(3, dtype=F64))).all()  # det < 0: not a scaled rotation


def test_translation_error_cm():
    t1 = torch.tensor([[0.03, 0.04, 0.0], [1.0, 1.0, 1.0]], dtype=F64)
    t2 = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], dtype=F64)
    assert torch.allclose(translation_error_cm(t1, t2), torch.tensor([5.0, 0.0], dtype=F64))


# ---------------------------------------------------------------------------------------------- NOCS rules
def test_nocs_pose_errors_rules():
    # bottle, camera, mug (handle hidden), mug (visible), can: all spun 30 degrees about y and shifted
    R_gt = random_rotation(5, _gen(7), dtype=F64)
    R_pred = R_gt @ rotation_about_y(torch.tensor(math.radians(30.0), dtype=F64))
    t_gt = torch.rand(5, 3, generator=_gen(8), dtype=F64)
    t_pred = t_gt + torch.tensor([0.0, 0.03, 0.04], dtype=F64)
    scale_pred = torch.tensor([0.2, 0.5, 1.0, 2.0, 0.1], dtype=F64)
    RT_pred = _rt(R_pred, t_pred, scale_pred)
    RT_gt = _rt(R_gt, t_gt, 0.3)
    class_ids = torch.tensor([1, 3, 6, 6, 4])
    handle = torch.tensor([1, 1, 0, 1, 1])
    deg, cm = nocs_pose_errors(RT_pred, RT_gt, class_ids, handle)
    assert torch.allclose(deg, torch.tensor([0.0, 30.0, 0.0, 30.0, 0.0], dtype=F64), atol=1e-5)
    assert torch.allclose(cm, torch.full((5,), 5.0, dtype=F64))
    # Names work too; without handle information a mug counts as visible.
    deg_n, _ = nocs_pose_errors(RT_pred, RT_gt, ["bottle", "camera", "mug", "mug", "can"])
    assert torch.allclose(deg_n, torch.tensor([0.0, 30.0, 30.0, 30.0, 0.0], dtype=F64), atol=1e-5)


def test_nocs_pose_errors_rejects_transposed_and_bad_shapes():
    RT = _rt(torch.eye(3, dtype=F64), torch.tensor([0.1, 0.2, 0.5], dtype=F64))
    with pytest.raises(ValueError, match="is the pose transposed"):
        nocs_pose_errors(RT.T, RT, torch.tensor(1))
    with pytest.raises(ValueError, match=r"RT_gt: expected shape \(\.\.\., 4, 4\)"):
        nocs_pose_errors(RT, RT[:3], torch.tensor(1))
    with pytest.raises(ValueError, match=r"values in 1\.\.6"):
        nocs_pose_errors(RT, RT, torch.tensor(0))


# --------------------------------------------------------------------------------------------- ADD, ADD-S
def _model(seed: int = 9, m: int = 300) -> torch.Tensor:
    return torch.randn(m, 3, generator=_gen(seed), dtype=F64) * torch.tensor([0.05, 0.1, 0.03], dtype=F64)


def test_add_hand_values_and_naive():
    pts = _model()
    R = random_rotation(4, _gen(10), dtype=F64)
    t = torch.rand(4, 3, generator=_gen(11), dtype=F64)
    assert torch.equal(add(pts, R, t, R, t), torch.zeros(4, dtype=F64))
    shift = torch.tensor([0.0, 0.0, 0.02], dtype=F64)
    assert torch.allclose(add(pts, R, t + shift, R, t), torch.full((4,), 0.02, dtype=F64))
    R2 = random_rotation(4, _gen(12), dtype=F64)
    got = add(pts, R2, t, R, t)
    naive = torch.stack([torch.stack([((R2[b] @ p + t[b]) - (R[b] @ p + t[b])).norm() for p in pts]).mean()
                         for b in range(4)])
    assert torch.allclose(got, naive, atol=1e-12)


def test_add_s_matches_kdtree_reference_and_chunking():
    pts = _model()
    R_gt, R_pred = random_rotation(3, _gen(13), dtype=F64), random_rotation(3, _gen(14), dtype=F64)
    t_gt = torch.rand(3, 3, generator=_gen(15), dtype=F64)
    t_pred = t_gt + 0.01
    got = add_s(pts, R_pred, t_pred, R_gt, t_gt)
    for b in range(3):  # bop_toolkit's adi: kd-tree on predicted points, queried with true points
        p_pred = (pts @ R_pred[b].T + t_pred[b]).numpy()
        p_gt = (pts @ R_gt[b].T + t_gt[b]).numpy()
        ref = cKDTree(p_pred).query(p_gt, k=1)[0].mean()
        assert abs(got[b].item() - ref) < 1e-12
    tiny_chunks = add_s(pts, R_pred, t_pred, R_gt, t_gt, max_chunk_elements=7)
    assert torch.allclose(tiny_chunks, got, atol=1e-15)
    assert (got <= add(pts, R_pred, t_pred, R_gt, t_gt) + 1e-12).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_add_s_identical_is_exactly_zero(dtype):
    pts = (_model() * 1000).to(dtype)  # millimetres: large coordinates would expose the mm-expansion
    R = random_rotation(2, _gen(16), dtype=dtype)
    t = torch.tensor([[10.0, -20.0, 700.0], [0.0, 0.0, 1000.0]], dtype=dtype)
    assert torch.equal(add_s(pts, R, t, R, t), torch.zeros(2, dtype=dtype))


def test_add_s_invariant_to_model_symmetry():
    # An 8-fold symmetric model (rings of 8 points about y): turning the prediction by 45 degrees about
    # the model's y axis leaves ADD-S at 0 while ADD sees the turn.
    ang = torch.arange(8, dtype=F64) * (2 * math.pi / 8)
    rings = [torch.stack([r * torch.cos(ang), torch.full((8,), h, dtype=F64), r * torch.sin(ang)], dim=-1)
             for r, h in ((0.05, -0.05), (0.03, 0.0), (0.06, 0.07))]
    pts = torch.cat(rings)
    R_gt = random_rotation(1, _gen(17), dtype=F64)[0]
    t = torch.tensor([0.1, 0.0, 0.8], dtype=F64)
    R_pred = R_gt @ rotation_about_y(torch.tensor(math.pi / 4, dtype=F64))
    assert add_s(pts, R_pred, t, R_gt, t).item() < 1e-12
    assert add(pts, R_pred, t, R_gt, t).item() > 0.01
    R_wrong = R_gt @ rotation_about_y(torch.tensor(math.pi / 8, dtype=F64))
    assert add_s(pts, R_wrong, t, R_gt, t).item() > 1e-3


def test_add_errors():
    R, t = torch.eye(3, dtype=F64), torch.zeros(3, dtype=F64)
    with pytest.raises(ValueError, match=r"model_points: expected shape \(M, 3\)"):
        add(torch.zeros(3, dtype=F64), R, t, R, t)
    with pytest.raises(ValueError, match=r"R_gt: expected shape \(\.\.\., 3, 3\)"):
        add_s(_model(), R, t, R[:2], t)
    with pytest.raises(ValueError, match="max_chunk_elements"):
        add_s(_model(), R, t, R, t, max_chunk_elements=0)
