"""Tests of fsnet.geometry.symmetry: symmetry groups, canonical rotations, vector targets, NOCS rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fsnet.constants import CATEGORIES
from fsnet.geometry.rotation import (
    axis_angle_to_matrix,
    geodesic_angle,
    random_rotation,
    rotation_about_y,
    rotation_from_vectors_svd,
)
from fsnet.geometry.symmetry import (
    axis_vector,
    canonical_rotation_for_category,
    canonicalize_circular,
    canonicalize_rotation,
    n_fold_group,
    symmetric_about_y_mask,
    symmetry_vector_targets,
    two_axis_group,
)

F64 = torch.float64
DTYPES = [torch.float32, torch.float64]


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _contains(group: torch.Tensor, R: torch.Tensor, atol: float = 1e-9) -> bool:
    return bool(((group - R).abs().amax(dim=(-2, -1)) < atol).any())


# ----------------------------------------------------------------------------------------------- groups
@pytest.mark.parametrize("axis", ["x", "y", "z", [1.0, 2.0, -0.5]])
@pytest.mark.parametrize("n", [1, 2, 4, 6])
def test_n_fold_group_properties(axis, n):
    G = n_fold_group(axis, n, dtype=F64)
    assert G.shape == (n, 3, 3)
    assert torch.equal(G[0], torch.eye(3, dtype=F64))
    eye = torch.eye(3, dtype=F64).expand(n, 3, 3)
    assert torch.allclose(G.transpose(-1, -2) @ G, eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(G), torch.ones(n, dtype=F64), atol=1e-12)
    a = axis_vector(axis, F64)
    assert torch.allclose(G @ a, a.expand(n, 3), atol=1e-12)  # all about the axis
    assert torch.allclose(torch.linalg.matrix_power(G, n), eye, atol=1e-12)  # g^n = I
    if n > 1:  # the generator turns by 360/n degrees
        assert abs(geodesic_angle(G[0], G[1]).item() - 2 * math.pi / n) < 1e-7
    for i in range(n):  # closure
        for j in range(n):
            assert _contains(G, G[i] @ G[j])


def test_two_axis_group_properties():
    G = two_axis_group("x", "z", dtype=F64)
    assert G.shape == (4, 3, 3)
    assert torch.equal(G[0], torch.eye(3, dtype=F64))
    expected = [torch.diag(torch.tensor(d, dtype=F64)) for d in ([1, 1, 1], [1, -1, -1], [-1, -1, 1],
                                                                [-1, 1, -1])]
    for g, e in zip(G, expected, strict=True):
        assert torch.allclose(g, e, atol=1e-15)
    for i in range(4):
        for j in range(4):
            assert _contains(G, G[i] @ G[j])
    # Vector axes work too and give a group of half turns.
    a = torch.tensor([1.0, 1.0, 0.0], dtype=F64)
    b = torch.tensor([0.0, 0.0, 3.0], dtype=F64)
    Gv = two_axis_group(a, b)
    assert torch.allclose(geodesic_angle(Gv[1:], torch.eye(3, dtype=F64)),
                          torch.full((3,), math.pi, dtype=F64), atol=1e-7)


def test_group_errors():
    with pytest.raises(ValueError, match="perpendicular"):
        two_axis_group("x", [1.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="n: expected an int >= 1"):
        n_fold_group("z", 0)
    with pytest.raises(ValueError, match="axis: expected 'x', 'y', 'z'"):
        n_fold_group("w", 2)
    with pytest.raises(ValueError, match="zero vector"):
        n_fold_group([0.0, 0.0, 0.0], 2)
    with pytest.raises(ValueError, match=r"group: expected shape \(G, 3, 3\)"):
        canonicalize_rotation(torch.eye(3), torch.eye(3))


# ------------------------------------------------------------------------------------ finite canonicalise
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("group_name", ["4fold_z", "two_axis", "3fold_vec"])
def test_canonicalize_rotation_matches_brute_force_and_is_invariant(dtype, group_name):
    group = {"4fold_z": lambda: n_fold_group("z", 4, dtype=dtype),
             "two_axis": lambda: two_axis_group("x", "y", dtype=dtype),
             "3fold_vec": lambda: n_fold_group([0.3, -1.0, 0.2], 3, dtype=dtype)}[group_name]()
    R = random_rotation(50, _gen(1), dtype=dtype)
    R_star, idx = canonicalize_rotation(R, group)
    assert R_star.shape == R.shape and idx.shape == (50,) and idx.dtype == torch.int64
    # Brute force: geodesic angle of every candidate to the identity.
    cand = R[:, None] @ group[None]
    ang = geodesic_angle(cand, torch.eye(3, dtype=dtype))
    assert torch.equal(idx, ang.argmin(dim=1))
    assert torch.allclose(R_star, cand[torch.arange(50), idx])
    for g in group:  # the same representative from every member of the orbit
        R_star_g, _ = canonicalize_rotation(R @ g, group)
        assert torch.allclose(R_star_g, R_star, atol=1e-5 if dtype == torch.float32 else 1e-12)


def test_canonicalize_rotation_batch_dims():
    R = random_rotation((2, 3), _gen(2), dtype=F64)
    R_star, idx = canonicalize_rotation(R, n_fold_group("y", 2, dtype=F64))
    assert R_star.shape == (2, 3, 3, 3) and idx.shape == (2, 3)


# ------------------------------------------------------------------------------------ circular canonicalise
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("axis", ["y", "x", "z", [0.2, 0.5, -1.0]])
def test_canonicalize_circular_against_dense_sweep(dtype, axis):
    R = random_rotation(40, _gen(3), dtype=F64)
    a = axis_vector(axis, F64)
    thetas = torch.linspace(-math.pi, math.pi, 7201, dtype=F64)  # 0.05 degree steps
    sweep = R[:, None] @ axis_angle_to_matrix(a.expand(7201, 3), thetas)[None]
    best = geodesic_angle(sweep, torch.eye(3, dtype=F64)).amin(dim=1)
    R_star = canonicalize_circular(R.to(dtype), axis)
    assert R_star.dtype == dtype
    got = geodesic_angle(R_star.double(), torch.eye(3, dtype=F64))
    tol = 1e-3 if dtype == torch.float32 else 1e-9
    assert (got <= best + tol).all()
    assert (best - got < math.radians(0.05)).all()  # the sweep is never much better or worse
    # The symmetry axis column R a is unchanged, and R* is in the orbit (R^T R* fixes a).
    assert torch.allclose(R_star.double() @ a, R @ a, atol=10 * tol)
    assert torch.allclose((R.transpose(-1, -2) @ R_star.double()) @ a, a.expand(40, 3), atol=10 * tol)


def test_canonicalize_circular_is_orbit_invariant_and_the_minimal_rotation():
    R = random_rotation(30, _gen(4), dtype=F64)
    alpha = torch.rand(30, generator=_gen(5), dtype=F64) * 2 * math.pi
    R_star = canonicalize_circular(R)
    assert torch.allclose(canonicalize_circular(R @ rotation_about_y(alpha)), R_star, atol=1e-12)
    # For the y axis it agrees with the symmetric branch of the vector-to-rotation fit.
    assert torch.allclose(R_star, rotation_from_vectors_svd(R[..., 1]), atol=1e-12)
    assert torch.allclose(canonicalize_circular(torch.eye(3, dtype=F64)), torch.eye(3, dtype=F64))


# ------------------------------------------------------------------------------------------ vector targets
def test_vector_targets_identical_over_the_group():
    R = random_rotation(25, _gen(6), dtype=F64)
    for group, axis in ((n_fold_group("z", 4, dtype=F64), "z"), (two_axis_group("x", "z", dtype=F64), "z"),
                        (n_fold_group("y", 3, dtype=F64), "y")):
        v1, v2 = symmetry_vector_targets(R, group=group, axis=axis)
        assert torch.allclose((v1 * v2).sum(-1), torch.zeros(25, dtype=F64), atol=1e-12)
        for g in group:
            w1, w2 = symmetry_vector_targets(R @ g, group=group, axis=axis)
            assert torch.allclose(w1, v1, atol=1e-12) and torch.allclose(w2, v2, atol=1e-12)
    # Without canonicalisation R and R g differ (so the check above is not vacuous).
    g = n_fold_group("z", 4, dtype=F64)[1]
    plain_g, plain = symmetry_vector_targets(R @ g, axis="z"), symmetry_vector_targets(R, axis="z")
    assert not torch.allclose(plain_g[1], plain[1])


def test_vector_targets_circular_and_plain():
    R = random_rotation(25, _gen(7), dtype=F64)
    alpha = torch.rand(25, generator=_gen(8), dtype=F64) * 2 * math.pi
    v1, v2 = symmetry_vector_targets(R, circular=True)
    w1, w2 = symmetry_vector_targets(R @ rotation_about_y(alpha), circular=True)
    assert torch.allclose(v1, R[..., 1], atol=1e-12)  # green = the symmetry axis, unchanged
    assert torch.allclose(w1, v1, atol=1e-12) and torch.allclose(w2, v2, atol=1e-12)
    p1, p2 = symmetry_vector_targets(R)
    assert torch.equal(p1, R @ torch.tensor([0.0, 1.0, 0.0], dtype=F64))
    assert torch.equal(p2, R @ torch.tensor([1.0, 0.0, 0.0], dtype=F64))
    # For 'z', v2 is x; for a general axis v2 is a unit vector perpendicular to it.
    q1, q2 = symmetry_vector_targets(torch.eye(3, dtype=F64), axis=[0.0, 1.0, 1.0])
    assert torch.allclose(q1.norm(), torch.tensor(1.0, dtype=F64)) and abs(float(q1 @ q2)) < 1e-12
    with pytest.raises(ValueError, match="not both"):
        symmetry_vector_targets(R, group=n_fold_group("y", 2, dtype=F64), circular=True)


# ------------------------------------------------------------------------------------------- NOCS rules
def test_symmetric_mask_nocs_rules():
    names = list(CATEGORIES)  # bottle, bowl, camera, can, laptop, mug
    visible = torch.tensor([1, 1, 1, 1, 1, 1])
    assert symmetric_about_y_mask(names, visible).tolist() == [True, True, False, True, False, False]
    hidden = torch.zeros(6, dtype=torch.int64)
    assert symmetric_about_y_mask(names, hidden).tolist() == [True, True, False, True, False, True]
    ids = torch.arange(1, 7)
    assert torch.equal(symmetric_about_y_mask(ids, hidden), symmetric_about_y_mask(names, hidden))
    # No handle information: a mug counts as visible (not symmetric).
    assert symmetric_about_y_mask(ids).tolist() == [True, True, False, True, False, False]
    assert symmetric_about_y_mask("mug", False).item() is True
    assert symmetric_about_y_mask(np.array([6, 6]), np.array([True, False])).tolist() == [False, True]


def test_canonical_rotation_for_category():
    R = random_rotation(4, _gen(9), dtype=F64)
    cats = ["bottle", "camera", "mug", "mug"]
    hv = torch.tensor([True, True, True, False])
    out = canonical_rotation_for_category(R, cats, hv)
    assert torch.allclose(out[0], canonicalize_circular(R[0]))
    assert not torch.allclose(out[0], R[0])
    assert torch.equal(out[1], R[1]) and torch.equal(out[2], R[2])
    assert torch.allclose(out[3], canonicalize_circular(R[3]))
    out_ids = canonical_rotation_for_category(R, torch.tensor([1, 3, 6, 6]), hv)
    assert torch.equal(out_ids, out)


def test_nocs_rule_errors():
    R = random_rotation(2, _gen(10), dtype=F64)
    with pytest.raises(ValueError, match="unknown category 'cup'"):
        canonical_rotation_for_category(R, ["cup", "mug"])
    with pytest.raises(ValueError, match=r"values in 1\.\.6"):
        canonical_rotation_for_category(R, torch.tensor([0, 7]))
    with pytest.raises(ValueError, match="integer tensor"):
        canonical_rotation_for_category(R, torch.tensor([1.0, 2.0]))
    with pytest.raises(ValueError, match="does not broadcast to R's batch shape"):
        canonical_rotation_for_category(R, [1, 2, 3])
    with pytest.raises(ValueError, match="handle_visible: expected bool or integer"):
        symmetric_about_y_mask([6], torch.tensor([0.5]))
