"""Tests of fsnet.geometry.rotation: vectors -> rotation (SVD and orthogonal), SO(3) helpers."""

from __future__ import annotations

import math

import pytest
import torch
from scipy.spatial.transform import Rotation as SciRotation

from fsnet.geometry.rotation import (
    axis_angle_to_matrix,
    geodesic_angle,
    random_rotation,
    rotation_about_y,
    rotation_from_vectors,
    rotation_from_vectors_orthogonal,
    rotation_from_vectors_svd,
    rotation_to_vectors,
)

DTYPES = [torch.float32, torch.float64]
METHODS = ["svd", "orthogonal"]


def _tol(dtype: torch.dtype) -> float:
    return 1e-5 if dtype == torch.float32 else 1e-12


def _assert_proper(R: torch.Tensor, atol: float) -> None:
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=atol)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=atol)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ------------------------------------------------------------------------------------------ random_rotation
@pytest.mark.parametrize("dtype", DTYPES)
def test_random_rotation_is_proper_and_reproducible(dtype):
    R = random_rotation(64, _gen(1), dtype=dtype)
    assert R.shape == (64, 3, 3) and R.dtype == dtype
    _assert_proper(R, 10 * _tol(dtype))
    assert torch.equal(R, random_rotation(64, _gen(1), dtype=dtype))
    assert not torch.equal(R, random_rotation(64, _gen(2), dtype=dtype))
    assert random_rotation((2, 5), _gen(1), dtype=dtype).shape == (2, 5, 3, 3)


def test_random_rotation_is_haar_uniform():
    # Haar measure on SO(3): E[tr R] = 0, E[tr(R)^2] = 1, angle density (1 - cos t) / pi, so that
    # P(angle < 90 deg) = (pi/2 - 1) / pi = 0.1817. Uniform Euler angles would fail all three.
    R = random_rotation(20000, _gen(3), dtype=torch.float64)
    tr = R.diagonal(dim1=-2, dim2=-1).sum(-1)
    assert abs(tr.mean().item()) < 0.03
    assert abs((tr**2).mean().item() - 1.0) < 0.05
    angles = geodesic_angle(R, torch.eye(3, dtype=torch.float64))
    assert abs((angles < math.pi / 2).double().mean().item() - (math.pi / 2 - 1) / math.pi) < 0.01


def test_random_rotation_rejects_bad_arguments():
    with pytest.raises(ValueError, match="non-negative int"):
        random_rotation(-1)
    with pytest.raises(ValueError, match="floating dtype"):
        random_rotation(3, dtype=torch.int64)


# ------------------------------------------------------------------------------------ axis-angle, about y
@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_matches_scipy(dtype):
    g = _gen(4)
    axis = torch.randn(10, 3, generator=g, dtype=torch.float64)
    angle = (torch.rand(10, generator=g, dtype=torch.float64) - 0.5) * 2 * math.pi
    rotvec = axis / axis.norm(dim=-1, keepdim=True) * angle[:, None]
    expected = torch.from_numpy(SciRotation.from_rotvec(rotvec.numpy()).as_matrix()).to(dtype)
    R = axis_angle_to_matrix(axis.to(dtype), angle.to(dtype))
    assert R.dtype == dtype
    assert torch.allclose(R, expected, atol=10 * _tol(dtype))


def test_axis_angle_hand_values_and_broadcast():
    ez = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)  # not unit on purpose
    R = axis_angle_to_matrix(ez, math.pi / 2)
    # A quarter turn about z takes x to y and y to -x.
    assert torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64),
                          torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), atol=1e-15)
    assert torch.allclose(R @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
                          torch.tensor([-1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-15)
    angles = torch.linspace(-3, 3, 7, dtype=torch.float64)
    Rs = axis_angle_to_matrix(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), angles)
    assert Rs.shape == (7, 3, 3)
    assert torch.allclose(Rs, rotation_about_y(angles), atol=1e-15)


def test_rotation_about_y_hand_value():
    R = rotation_about_y(math.pi / 2, dtype=torch.float64)
    # Right-handed about y: z goes to x.
    assert torch.allclose(R @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64),
                          torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-15)


def test_axis_angle_errors():
    with pytest.raises(ValueError, match="zero vector"):
        axis_angle_to_matrix(torch.zeros(3), 1.0)
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 3\)"):
        axis_angle_to_matrix(torch.ones(4), 1.0)
    with pytest.raises(ValueError, match="do not broadcast"):
        axis_angle_to_matrix(torch.ones(2, 3), torch.ones(5))


# ------------------------------------------------------------------------------------------ geodesic angle
@pytest.mark.parametrize("dtype", DTYPES)
def test_geodesic_angle_hand_values(dtype):
    eye = torch.eye(3, dtype=dtype)
    angles = torch.tensor([0.0, math.pi / 2, math.pi], dtype=dtype)
    R = rotation_about_y(angles)
    got = geodesic_angle(eye, R)
    assert torch.allclose(got, angles, atol=1e-3 if dtype == torch.float32 else 1e-7)


def test_geodesic_angle_identical_float32_is_zero_not_nan():
    R = random_rotation(200, _gen(5), dtype=torch.float32)
    ang = geodesic_angle(R, R)
    assert not torch.isnan(ang).any()
    assert (ang < 1e-3).all()
    # Rounding can push the trace above 3 (cosine > 1): clamped, so exactly 0.
    assert geodesic_angle(torch.eye(3) * (1 + 1e-6), torch.eye(3)).item() == 0.0


def test_geodesic_angle_matches_scipy_relative_rotation():
    R1 = random_rotation(50, _gen(6), dtype=torch.float64)
    R2 = random_rotation(50, _gen(7), dtype=torch.float64)
    rel = (R1.transpose(-1, -2) @ R2).numpy()
    expected = torch.from_numpy(SciRotation.from_matrix(rel).magnitude())
    assert torch.allclose(geodesic_angle(R1, R2), expected, atol=1e-7)


# ----------------------------------------------------------------------------------- vectors <-> rotation
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", METHODS)
def test_round_trip_recovers_rotation(dtype, method):
    R = random_rotation((4, 5), _gen(8), dtype=dtype)
    green, red = rotation_to_vectors(R)
    assert torch.equal(green, R[..., :, 1]) and torch.equal(red, R[..., :, 0])
    R_back = rotation_from_vectors(green, red, method=method)
    assert R_back.dtype == dtype and R_back.shape == (4, 5, 3, 3)
    assert torch.allclose(R_back, R, atol=10 * _tol(dtype))
    # Scaling the vectors changes nothing (both are normalised first).
    R_scaled = rotation_from_vectors(3 * green, 0.2 * red, method=method)
    assert torch.allclose(R_scaled, R, atol=10 * _tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", METHODS)
def test_noisy_vectors_give_proper_rotations(dtype, method):
    g = _gen(9)
    green = torch.randn(500, 3, generator=g, dtype=dtype)
    red = torch.randn(500, 3, generator=g, dtype=dtype)  # arbitrary angles, incl. obtuse ones
    R = rotation_from_vectors(green, red, method=method)
    _assert_proper(R, 1e-5 if dtype == torch.float32 else 1e-12)


def _objective(R: torch.Tensor, green: torch.Tensor, red: torch.Tensor) -> torch.Tensor:
    g = green / green.norm(dim=-1, keepdim=True)
    r = red / red.norm(dim=-1, keepdim=True)
    return (R[..., :, 1] * g).sum(-1) + (R[..., :, 0] * r).sum(-1)


def test_svd_fit_is_the_least_squares_optimum():
    # Kabsch maximises g.(R e_y) + r.(R e_x); no nearby rotation may do better.
    g = _gen(10)
    R_true = random_rotation(20, g, dtype=torch.float64)
    green = R_true[..., 1] + 0.3 * torch.randn(20, 3, generator=g, dtype=torch.float64)
    red = R_true[..., 0] + 0.3 * torch.randn(20, 3, generator=g, dtype=torch.float64)
    R = rotation_from_vectors_svd(green, red)
    best = _objective(R, green, red)
    for _ in range(20):
        axis = torch.randn(20, 3, generator=g, dtype=torch.float64)
        dR = axis_angle_to_matrix(axis, torch.full((20,), 0.05, dtype=torch.float64))
        assert (_objective(dR @ R, green, red) <= best + 1e-12).all()


def test_svd_determinant_correction_matters():
    # Perpendicular inputs whose plain U V^T would be a reflection in about half of the cases.
    g = _gen(11)
    green = torch.randn(200, 3, generator=g, dtype=torch.float64)
    red = torch.randn(200, 3, generator=g, dtype=torch.float64)
    R = rotation_from_vectors_svd(green, red)
    M = torch.stack([red / red.norm(dim=-1, keepdim=True), green / green.norm(dim=-1, keepdim=True),
                     torch.zeros_like(red)], dim=-1)
    U, _, Vh = torch.linalg.svd(M)
    uncorrected = torch.linalg.det(U @ Vh)
    assert (uncorrected < 0).any()  # the test would be vacuous otherwise
    assert torch.allclose(torch.linalg.det(R), torch.ones(200, dtype=torch.float64), atol=1e-12)


def _plane_pair(theta_deg: float, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """green = e_y, red in the xy plane at theta_deg from green (towards +x)."""
    t = math.radians(theta_deg)
    return (torch.tensor([0.0, 1.0, 0.0], dtype=dtype),
            torch.tensor([math.sin(t), math.cos(t), 0.0], dtype=dtype))


@pytest.mark.parametrize("method", METHODS)
def test_equal_split_hand_values(method):
    # 60 degrees apart: each vector turns 15 degrees away from the other.
    green, red = _plane_pair(60.0)
    R = rotation_from_vectors(green, red, method=method)
    s, c = math.sin(math.radians(15)), math.cos(math.radians(15))
    assert torch.allclose(R[:, 1], torch.tensor([-s, c, 0.0], dtype=torch.float64), atol=1e-12)
    assert torch.allclose(R[:, 0], torch.tensor([c, s, 0.0], dtype=torch.float64), atol=1e-12)
    assert torch.allclose(R[:, 2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-12)


def test_orthogonal_equals_svd_for_equal_confidence():
    g = _gen(12)
    green = torch.randn(100, 3, generator=g, dtype=torch.float64)
    red = torch.randn(100, 3, generator=g, dtype=torch.float64)
    conf = torch.full((100,), 0.7, dtype=torch.float64)
    R_svd = rotation_from_vectors_svd(green, red)
    assert torch.allclose(rotation_from_vectors_orthogonal(green, red), R_svd, atol=1e-10)
    assert torch.allclose(rotation_from_vectors_orthogonal(green, red, conf, conf), R_svd, atol=1e-10)


def test_svd_confidences_weight_the_fit():
    g = _gen(14)
    green = torch.randn(60, 3, generator=g, dtype=torch.float64)
    red = torch.randn(60, 3, generator=g, dtype=torch.float64)
    R_plain = rotation_from_vectors_svd(green, red)
    half = torch.tensor(0.5, dtype=torch.float64)
    assert torch.equal(rotation_from_vectors_svd(green, red, None, half, half), R_plain)  # equal: exactly the reference
    # The weighted fit maximises c_g g.y + c_r r.x: no rotation scores higher (random proper rotations).
    c_g, c_r = torch.tensor(0.8, dtype=torch.float64), torch.tensor(0.2, dtype=torch.float64)
    R_w = rotation_from_vectors_svd(green, red, None, c_g, c_r)
    _assert_proper(R_w, 1e-12)
    gn, rn = green / green.norm(dim=-1, keepdim=True), red / red.norm(dim=-1, keepdim=True)

    def score(R: torch.Tensor) -> torch.Tensor:
        return c_g * (gn * R[..., 1]).sum(-1) + c_r * (rn * R[..., 0]).sum(-1)

    for _ in range(20):
        q = torch.randn(60, 3, 3, generator=g, dtype=torch.float64)
        R_rand, _ = torch.linalg.qr(q)
        R_rand = R_rand * torch.linalg.det(R_rand)[:, None, None]
        assert (score(R_w) >= score(R_rand) - 1e-12).all()
    assert (score(R_w) >= score(R_plain) - 1e-12).all()

    def angle(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return torch.acos((u * v).sum(-1).clamp(-1, 1))

    # The more trusted vector moves less than under the equal fit.
    assert (angle(R_w[..., 1], gn) <= angle(R_plain[..., 1], gn) + 1e-12).all()
    assert (angle(R_w[..., 0], rn) >= angle(R_plain[..., 0], rn) - 1e-12).all()


@pytest.mark.parametrize("method", METHODS)
def test_confidences_follow_the_vectors_device(method):
    # Confidences made on the CPU (as predict_pose makes them) with vectors elsewhere: the meta device stands in
    # for a GPU, which this machine lacks; only shapes and devices are computed there.
    green, red = torch.randn(4, 3, device="meta"), torch.randn(4, 3, device="meta")
    R = rotation_from_vectors(green, red, method=method, green_confidence=torch.tensor(0.75),
                              red_confidence=torch.tensor(0.25))
    assert R.device.type == "meta" and R.shape == (4, 3, 3)


def test_orthogonal_confidence_split_hand_values():
    # 120 degrees apart (30 too far): green with confidence 3 vs red 1 moves 30 * 1/4 = 7.5 degrees
    # towards red; red moves the other 22.5 degrees.
    green, red = _plane_pair(120.0)
    R = rotation_from_vectors_orthogonal(green, red, torch.tensor(3.0, dtype=torch.float64),
                                         torch.tensor(1.0, dtype=torch.float64))
    a = math.radians(7.5)
    assert torch.allclose(R[:, 1], torch.tensor([math.sin(a), math.cos(a), 0.0], dtype=torch.float64),
                          atol=1e-12)
    b = math.radians(120.0 - 22.5)
    assert torch.allclose(R[:, 0], torch.tensor([math.sin(b), math.cos(b), 0.0], dtype=torch.float64),
                          atol=1e-12)


def test_orthogonal_higher_confidence_moves_less():
    g = _gen(13)
    green = torch.randn(50, 3, generator=g, dtype=torch.float64)
    red = torch.randn(50, 3, generator=g, dtype=torch.float64)
    def angle(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return torch.acos(((u * v).sum(-1) / (u.norm(dim=-1) * v.norm(dim=-1))).clamp(-1, 1))

    def moves(cg: float, cr: float) -> tuple[torch.Tensor, torch.Tensor]:
        R = rotation_from_vectors_orthogonal(green, red, torch.full((50,), cg, dtype=torch.float64),
                                             torch.full((50,), cr, dtype=torch.float64))
        return angle(R[:, :, 1], green), angle(R[:, :, 0], red)

    move_g, move_r = moves(0.9, 0.1)
    assert (move_g < move_r).all()
    assert torch.allclose(move_g * 0.9, move_r * 0.1, atol=1e-10)  # shares in ratio 0.1 : 0.9
    move_g2, _ = moves(0.99, 0.01)
    assert (move_g2 < move_g).all()
    # An (almost) certain green does not move at all.
    move_g3, _ = moves(1.0, 0.0)
    assert torch.allclose(move_g3, torch.zeros(50, dtype=torch.float64), atol=1e-7)


def test_orthogonal_keeps_the_plane():
    # Both corrected vectors stay in span(green, red): z is along green x red (up to sign).
    g = _gen(14)
    green = torch.randn(30, 3, generator=g, dtype=torch.float64)
    red = torch.randn(30, 3, generator=g, dtype=torch.float64)
    R = rotation_from_vectors_orthogonal(green, red, torch.rand(30, generator=g, dtype=torch.float64),
                                         torch.rand(30, generator=g, dtype=torch.float64))
    n = torch.linalg.cross(red, green, dim=-1)
    n = n / n.norm(dim=-1, keepdim=True)
    assert torch.allclose(R[..., 2], n, atol=1e-10)


def test_orthogonal_is_differentiable():
    g = _gen(15)
    green = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    red = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    cg = torch.rand(4, generator=g, dtype=torch.float64).add(0.1).requires_grad_()
    cr = torch.rand(4, generator=g, dtype=torch.float64).add(0.1).requires_grad_()
    assert torch.autograd.gradcheck(rotation_from_vectors_orthogonal, (green, red, cg, cr))


def test_parallel_vectors_still_give_rotations():
    green = torch.tensor([[0.0, 1.0, 0.0], [0.3, 0.4, 0.5], [1.0, 0.0, 0.0]], dtype=torch.float64)
    red = torch.stack([green[0], -green[1], 2 * green[2]])
    for method in METHODS:
        R = rotation_from_vectors(green, red, method=method)
        assert torch.isfinite(R).all()
        _assert_proper(R, 1e-10)


# -------------------------------------------------------------------------------------------- symmetric
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", METHODS)
def test_symmetric_y_column_is_green_and_red_ignored(dtype, method):
    g = _gen(16)
    green = torch.randn(40, 3, generator=g, dtype=dtype)
    red = torch.randn(40, 3, generator=g, dtype=dtype)
    sym = torch.arange(40) % 2 == 0
    R = rotation_from_vectors(green, red, method=method, symmetric=sym)
    _assert_proper(R, 1e-5 if dtype == torch.float32 else 1e-12)
    g_unit = green / green.norm(dim=-1, keepdim=True)
    assert torch.allclose(R[sym][:, :, 1], g_unit[sym], atol=_tol(dtype))
    other_red = torch.randn(40, 3, generator=g, dtype=dtype)
    R2 = rotation_from_vectors(green, other_red, method=method, symmetric=sym)
    assert torch.equal(R[sym], R2[sym])
    assert torch.allclose(R[~sym], rotation_from_vectors(green, red, method=method)[~sym])
    # red=None means symmetric everywhere.
    assert torch.allclose(rotation_from_vectors(green, None, method=method)[sym], R[sym])


def test_symmetric_is_closest_to_identity():
    # Among all rotations with the given y column (R0 Ry(theta)), the chosen one is nearest to I.
    g = _gen(17)
    green = torch.randn(20, 3, generator=g, dtype=torch.float64)
    R = rotation_from_vectors_svd(green)
    thetas = torch.linspace(-math.pi, math.pi, 3601, dtype=torch.float64)
    sweep = R[:, None] @ rotation_about_y(thetas)[None]
    best = geodesic_angle(sweep, torch.eye(3, dtype=torch.float64)).amin(dim=1)
    assert (geodesic_angle(R, torch.eye(3, dtype=torch.float64)) <= best + 1e-9).all()
    # It is the identity for green = e_y.
    assert torch.allclose(rotation_from_vectors_svd(torch.tensor([0.0, 2.0, 0.0])), torch.eye(3))


@pytest.mark.parametrize("dtype", DTYPES)
def test_symmetric_green_near_minus_y(dtype):
    eps = [0.0, 1e-9, 1e-6, 1e-4, 1e-3]
    green = torch.stack([torch.tensor([e, -1.0, 0.5 * e], dtype=dtype) for e in eps])
    R = rotation_from_vectors_svd(green)
    assert torch.isfinite(R).all()
    _assert_proper(R, 1e-5 if dtype == torch.float32 else 1e-12)
    g_unit = green / green.norm(dim=-1, keepdim=True)
    assert torch.allclose(R[..., 1], g_unit, atol=_tol(dtype))
    # Exactly -e_y: the half turn about x.
    assert torch.allclose(R[0], torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=dtype)))


# ----------------------------------------------------------------------------------------------- errors
def test_rotation_from_vectors_errors():
    v = torch.randn(5, 3)
    with pytest.raises(ValueError, match="method: expected one of"):
        rotation_from_vectors(v, v, method="quaternion")
    for method in ("svd", "orthogonal"):
        with pytest.raises(ValueError, match="both green_confidence and red_confidence"):
            rotation_from_vectors(v, v, method=method, green_confidence=torch.ones(5))
        with pytest.raises(ValueError, match="do not broadcast to the batch shape"):
            rotation_from_vectors(v, v, method=method, green_confidence=torch.ones(4), red_confidence=torch.ones(4))
    with pytest.raises(ValueError, match=r"green: expected shape \(\.\.\., 3\)"):
        rotation_from_vectors_svd(torch.randn(5, 4), v)
    with pytest.raises(ValueError, match="floating-point"):
        rotation_from_vectors_svd(torch.ones(5, 3, dtype=torch.int64), v)
    with pytest.raises(ValueError, match="share a dtype"):
        rotation_from_vectors_svd(v, v.double())
    with pytest.raises(ValueError, match="do not broadcast"):
        rotation_from_vectors_svd(v, torch.randn(4, 3))
    with pytest.raises(ValueError, match="symmetric: expected a bool tensor"):
        rotation_from_vectors_svd(v, v, symmetric=torch.ones(5))
    with pytest.raises(ValueError, match="does not broadcast to the batch shape"):
        rotation_from_vectors_svd(v, v, symmetric=torch.ones(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="torch.Tensor"):
        rotation_to_vectors([[1, 0, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match=r"R2: expected shape \(\.\.\., 3, 3\)"):
        geodesic_angle(torch.eye(3), torch.eye(4))
