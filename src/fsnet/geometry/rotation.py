"""Rotations from FS-Net's two decoupled vectors, and the basic SO(3) helpers around them.

Conventions (``docs/conventions.md``): the "green" vector is the object's y axis in the camera frame,
``R[..., :, 1]``; the "red" vector is its x axis, ``R[..., :, 0]``. Every function takes any leading
batch dimensions ``(...)`` and works in float32 and float64 alike.

Two ways to turn a pair of predicted (non-orthogonal, unnormalised) vectors into a rotation:

- ``rotation_from_vectors_svd``: what the FS-Net reference does; the least-squares rotation (Kabsch,
  determinant-corrected) that maps the canonical axes e_y, e_x onto the two unit vectors.
- ``rotation_from_vectors_orthogonal``: the GPV-Pose way; both unit vectors are turned inside their
  common plane until they are perpendicular, the correction shared in proportion to the other vector's
  confidence, then R = [x, y, z] with y = green, x = red, z = x cross y.

With equal confidences the two agree (both split the correction evenly about the bisector). For
circularly symmetric objects only green counts: the result is the rotation closest to the identity whose
y column is green (the minimal rotation taking e_y to green), which is also what
``fsnet.geometry.symmetry.canonicalize_circular`` returns for a ground-truth rotation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from fsnet.geometry.checks import check_mask, check_matrices, check_vectors, require_float

_METHODS = ("svd", "orthogonal")


def normalize_vectors(v: torch.Tensor) -> torch.Tensor:
    """Unit vectors along the last dim; a zero vector is left at zero (no NaN).

    >>> normalize_vectors(torch.tensor([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]], dtype=torch.float64)).tolist()
    [[0.6, 0.0, 0.8], [0.0, 0.0, 0.0]]
    """
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return v / norm.clamp_min(torch.finfo(v.dtype).tiny)


def _any_perpendicular(v: torch.Tensor) -> torch.Tensor:
    """A unit vector perpendicular to each unit vector ``v`` (..., 3): Gram-Schmidt of the canonical
    axis least aligned with v, which is never closer than 54.7 degrees to it."""
    idx = v.abs().argmin(dim=-1, keepdim=True)
    e = torch.zeros_like(v).scatter_(-1, idx, 1.0)
    p = e - (e * v).sum(-1, keepdim=True) * v
    return normalize_vectors(p)


# ------------------------------------------------------------------------------------ basic rotations
def axis_angle_to_matrix(axis: torch.Tensor, angle: torch.Tensor | float) -> torch.Tensor:
    """Rotation matrices from axis and angle (Rodrigues' formula).

    Args:
        axis: (..., 3) rotation axes, need not be unit length but must not be zero.
        angle: (...) radians, right-handed about ``axis``; a python float applies to all.

    Returns:
        (..., 3, 3) rotations, over the broadcast batch shape of ``axis`` and ``angle``.

    Example:
        >>> R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64), math.pi / 2)
        >>> (R @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)).round(decimals=6).tolist()  # x turns into y
        [0.0, 1.0, 0.0]
    """
    axis = check_vectors(axis, "axis")
    norm = torch.linalg.vector_norm(axis, dim=-1)
    if bool((norm == 0).any()):
        raise ValueError("axis: got a zero vector; a rotation axis needs a direction")
    angle = torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)
    if not angle.is_floating_point():
        angle = angle.to(axis.dtype)
    try:
        batch = torch.broadcast_shapes(axis.shape[:-1], angle.shape)
    except RuntimeError:
        raise ValueError(
            f"axis (..., 3) batch shape {tuple(axis.shape[:-1])} and angle shape {tuple(angle.shape)}"
            " do not broadcast"
        ) from None
    k = (axis / norm.unsqueeze(-1)).expand(*batch, 3)
    angle = angle.expand(batch)
    kx, ky, kz = k.unbind(-1)
    zero = torch.zeros_like(kx)
    K = torch.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], dim=-1).reshape(*batch, 3, 3)
    s = torch.sin(angle)[..., None, None]
    c = torch.cos(angle)[..., None, None]
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device)
    return eye + s * K + (1.0 - c) * (K @ K)


def rotation_about_y(angle: torch.Tensor | float, dtype: torch.dtype | None = None,
                     device: torch.device | str | None = None) -> torch.Tensor:
    """Right-handed rotations about the y axis.

    Args:
        angle: (...) radians.
        dtype: used when ``angle`` is not already a floating tensor (default: torch's default dtype).
        device: used when ``angle`` is not already a tensor.

    Returns:
        (..., 3, 3) rotations [[c, 0, s], [0, 1, 0], [-s, 0, c]].

    Example:
        >>> rotation_about_y(torch.tensor(math.pi / 2, dtype=torch.float64)).round(decimals=6).tolist()
        [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]
        >>> rotation_about_y(torch.zeros(5)).shape
        torch.Size([5, 3, 3])
    """
    if isinstance(angle, torch.Tensor) and angle.is_floating_point():
        a = angle if dtype is None else angle.to(dtype)
    else:
        a = torch.as_tensor(angle, dtype=dtype or torch.get_default_dtype(), device=device)
    c, s = torch.cos(a), torch.sin(a)
    one, zero = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, zero, s, zero, one, zero, -s, zero, c], dim=-1).reshape(*a.shape, 3, 3)


def random_rotation(n: int | Sequence[int], generator: torch.Generator | None = None,
                    dtype: torch.dtype = torch.float32,
                    device: torch.device | str | None = None) -> torch.Tensor:
    """Rotations drawn uniformly (Haar measure) on SO(3).

    A normalised 4-D Gaussian is a uniform unit quaternion, and the quaternion-to-matrix map carries the
    uniform measure on S^3 to the Haar measure on SO(3).

    Args:
        n: number of rotations, or a batch shape.
        generator: optional ``torch.Generator`` (on ``device``) for reproducible draws.
        dtype: floating dtype of the result.
        device: device of the result (default: the generator's device, else CPU).

    Returns:
        (n, 3, 3) or (*n, 3, 3) rotations.

    Example:
        >>> R = random_rotation(4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        >>> R.shape, torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64))
        (torch.Size([4, 3, 3]), True)
        >>> torch.linalg.det(R).round(decimals=6).tolist()
        [1.0, 1.0, 1.0, 1.0]
    """
    shape = (n,) if isinstance(n, int) else tuple(n)
    if any((not isinstance(d, int)) or d < 0 for d in shape):
        raise ValueError(f"n: expected a non-negative int or a shape of them, got {n!r}")
    if not dtype.is_floating_point:
        raise ValueError(f"dtype: expected a floating dtype, got {dtype}")
    if device is None and generator is not None:
        device = generator.device
    # Draw in float64 so that a given generator state yields the same rotations in either dtype.
    q = torch.randn(*shape, 4, generator=generator, dtype=torch.float64, device=device)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    R = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*shape, 3, 3)
    return R.to(dtype)


def geodesic_angle(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Geodesic distance on SO(3): the angle of the relative rotation R1^T R2.

    The cosine is clamped to [-1, 1] before ``acos``, so identical matrices give exactly 0 (not NaN)
    even when rounding pushes the trace slightly above 3. Note that ``acos`` has an infinite derivative
    at 0 and pi; use a cosine or chordal loss for training.

    Args:
        R1: (..., 3, 3) rotations.
        R2: (..., 3, 3) rotations, broadcastable with R1.

    Returns:
        (...) radians in [0, pi].

    Example:
        >>> R = rotation_about_y(torch.tensor([0.0, 0.5, 3.0], dtype=torch.float64))
        >>> geodesic_angle(torch.eye(3, dtype=torch.float64), R).round(decimals=6).tolist()
        [0.0, 0.5, 3.0]
    """
    R1 = check_matrices(R1, "R1")
    R2 = check_matrices(R2, "R2")
    # trace(R1^T R2) = sum of the element-wise product; cheaper than a matmul.
    trace = (R1 * R2).sum(dim=(-2, -1))
    return torch.acos(((trace - 1.0) * 0.5).clamp(-1.0, 1.0))


def rotation_to_vectors(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two FS-Net vectors of a rotation.

    Args:
        R: (..., 3, 3) object-to-camera rotations.

    Returns:
        green (..., 3): the object's y axis in the camera frame, ``R[..., :, 1]``;
        red (..., 3): the object's x axis, ``R[..., :, 0]``.

    Example:
        >>> green, red = rotation_to_vectors(rotation_about_y(torch.tensor(math.pi / 2, dtype=torch.float64)))
        >>> green.tolist(), red.round(decimals=6).tolist()
        ([0.0, 1.0, 0.0], [0.0, 0.0, -1.0])
    """
    R = check_matrices(R, "R")
    return R[..., :, 1], R[..., :, 0]


# --------------------------------------------------------------------------- rotations from two vectors
def _rotation_from_green_only(green: torch.Tensor) -> torch.Tensor:
    """The minimal rotation taking e_y to the unit vector ``green`` (..., 3) -> (..., 3, 3).

    Of all rotations with y column ``green`` it is the one closest to the identity (no rotation moves
    a unit vector farther than its angle). Closed form of Rodrigues with axis e_y x g; near g = -e_y
    (all candidates are half turns there) x is taken by Gram-Schmidt of e_x instead, which is
    continuous at that point and gives the half turn about x at g = -e_y exactly.
    """
    gx, gy, gz = green.unbind(-1)
    one_plus = 1.0 + gy
    safe = one_plus > 1e-4  # below this, gx^2 / (1 + gy) loses most of its digits in float32
    denom = torch.where(safe, one_plus, torch.ones_like(one_plus))
    x_min = torch.stack([1.0 - gx * gx / denom, -gx, -gx * gz / denom], dim=-1)
    e_x = torch.zeros_like(green)
    e_x[..., 0] = 1.0
    x_gs = normalize_vectors(e_x - gx.unsqueeze(-1) * green)
    x = torch.where(safe.unsqueeze(-1), x_min, x_gs)
    # Re-orthogonalise: near the switch (1 + gy) carries few digits and x would drift off g's plane.
    x = normalize_vectors(x - (x * green).sum(-1, keepdim=True) * green)
    z = torch.linalg.cross(x, green, dim=-1)
    return torch.stack([x, green, z], dim=-1)


def _prepare_pair(green: torch.Tensor, red: torch.Tensor | None,
                  symmetric: torch.Tensor | bool | None) -> tuple[torch.Tensor, torch.Tensor | None,
                                                                  torch.Tensor | None]:
    green = check_vectors(green, "green")
    if red is not None:
        red = check_vectors(red, "red")
        if red.dtype != green.dtype:
            raise ValueError(f"green and red must share a dtype, got {green.dtype} and {red.dtype}")
        try:
            green, red = torch.broadcast_tensors(green, red)
        except RuntimeError:
            raise ValueError(
                f"green {tuple(green.shape)} and red {tuple(red.shape)} do not broadcast"
            ) from None
    mask = None
    if symmetric is not None:
        mask = check_mask(symmetric, "symmetric", green.shape[:-1], green.device)
    return green, red, mask


def _with_symmetric(R: torch.Tensor, g_unit: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return R
    return torch.where(mask[..., None, None], _rotation_from_green_only(g_unit), R)


def _confidences(green_confidence: torch.Tensor | None, red_confidence: torch.Tensor | None,
                 g: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Both confidences broadcast to the batch shape of ``g`` (..., 3), on its device in its dtype, or
    ``(None, None)``."""
    if (green_confidence is None) != (red_confidence is None):
        raise ValueError("give both green_confidence and red_confidence, or neither")
    if green_confidence is None:
        return None, None
    batch = g.shape[:-1]
    c_g = require_float(green_confidence, "green_confidence")
    c_r = require_float(red_confidence, "red_confidence")
    try:
        return tuple(torch.broadcast_to(c.to(device=g.device, dtype=g.dtype), batch) for c in (c_g, c_r))
    except RuntimeError:
        raise ValueError(
            f"confidences {tuple(green_confidence.shape)}, {tuple(red_confidence.shape)} do not"
            f" broadcast to the batch shape {tuple(batch)}"
        ) from None


def rotation_from_vectors_svd(green: torch.Tensor, red: torch.Tensor | None = None,
                              symmetric: torch.Tensor | bool | None = None,
                              green_confidence: torch.Tensor | None = None,
                              red_confidence: torch.Tensor | None = None) -> torch.Tensor:
    """Rotation fitted to the two vectors by SVD (Kabsch), as the FS-Net reference does.

    Both vectors are normalised, then the rotation R maximising c_g g.(R e_y) + c_r r.(R e_x) is found from
    the SVD of M = c_g g e_y^T + c_r r e_x^T = [c_r r, c_g g, 0], with the determinant correction that makes
    det R = +1 (equal confidences, the reference's fit, by default). For perpendicular unit inputs
    R = [r, g, r x g] exactly. The SVD backward pass is unstable here (singular values 1, 1, 0 repeat); use the
    orthogonal method where gradients are needed.

    Args:
        green: (..., 3) predicted object y axis in the camera frame, any length.
        red: (..., 3) predicted object x axis; None means "symmetric everywhere".
        symmetric: optional (...) bool; where True only green counts and the result is the minimal
            rotation taking e_y to green (y column = normalised green).
        green_confidence, red_confidence: optional (...) positive weights of the two vectors in the fit; give
            both or none (none = equal). Only their ratio matters.

    Returns:
        (..., 3, 3) proper rotations.

    Example:
        Perpendicular unit vectors give ``[red, green, red x green]``; other inputs the nearest rotation:

        >>> green, red = torch.tensor([0.0, 0.0, 1.0]), torch.tensor([1.0, 0.0, 0.0])
        >>> torch.allclose(rotation_from_vectors_svd(green, red), torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]))
        True
        >>> R = rotation_from_vectors_svd(torch.tensor([0.1, 2.0, 0.0]), torch.tensor([1.0, 0.3, 0.0]))
        >>> torch.allclose(R.T @ R, torch.eye(3), atol=1e-6), round(float(torch.linalg.det(R)), 6)
        (True, 1.0)
        >>> R = rotation_from_vectors_svd(torch.tensor([0.0, 2.0, 0.0]), torch.tensor([0.0, 0.0, 1.0]),
        ...                               symmetric=True)  # red ignored: the rotation closest to the identity
        >>> torch.equal(R, torch.eye(3))
        True
    """
    green, red, mask = _prepare_pair(green, red, symmetric)
    g = normalize_vectors(green)
    if red is None:
        return _rotation_from_green_only(g)
    r = normalize_vectors(red)
    c_g, c_r = _confidences(green_confidence, red_confidence, g)
    if c_g is not None:
        # Scaled so that the larger weight is 1: equal confidences give exactly the unweighted fit.
        top = torch.maximum(c_g, c_r).clamp_min(torch.finfo(g.dtype).tiny)
        g_w, r_w = g * (c_g / top).unsqueeze(-1), r * (c_r / top).unsqueeze(-1)
    else:
        g_w, r_w = g, r
    M = torch.stack([r_w, g_w, torch.zeros_like(g)], dim=-1)  # columns: targets of e_x, e_y, e_z
    U, _, Vh = torch.linalg.svd(M)
    d = torch.linalg.det(U @ Vh)
    D = torch.ones_like(g)
    D[..., 2] = torch.sign(d)
    R = U @ (D.unsqueeze(-1) * Vh)
    return _with_symmetric(R, g, mask)


def rotation_from_vectors_orthogonal(green: torch.Tensor, red: torch.Tensor | None = None,
                                     green_confidence: torch.Tensor | None = None,
                                     red_confidence: torch.Tensor | None = None,
                                     symmetric: torch.Tensor | bool | None = None) -> torch.Tensor:
    """Rotation from the two vectors made perpendicular in their plane (GPV-Pose style).

    With theta the angle between the unit vectors, each is turned inside their common plane towards
    (theta > 90 deg) or away from (theta < 90 deg) the other; green turns by
    (theta - 90 deg) * c_red / (c_green + c_red), red by the rest, so the vector with the higher
    confidence moves less. Then R = [x, y, z] with y = green, x = red and z = x cross y.
    Differentiable (no acos: the angle comes from atan2).

    Args:
        green: (..., 3) predicted object y axis in the camera frame, any length.
        red: (..., 3) predicted object x axis; None means "symmetric everywhere".
        green_confidence: optional (...) positive confidence of green; give both confidences or none
            (none = equal split).
        red_confidence: optional (...) positive confidence of red.
        symmetric: optional (...) bool; where True only green counts (see ``rotation_from_vectors_svd``).

    Returns:
        (..., 3, 3) proper rotations.

    Example:
        >>> g = torch.tensor([0.1, 1.0, 0.0], dtype=torch.float64)
        >>> r = torch.tensor([1.0, 0.2, 0.1], dtype=torch.float64)
        >>> torch.allclose(rotation_from_vectors_orthogonal(g, r), rotation_from_vectors_svd(g, r))  # equal confidences
        True
        >>> R = rotation_from_vectors_orthogonal(g, r, torch.tensor(1.0, dtype=torch.float64),
        ...                                      torch.tensor(0.0, dtype=torch.float64))  # green trusted fully
        >>> torch.allclose(R[:, 1], g / g.norm())
        True
    """
    green, red, mask = _prepare_pair(green, red, symmetric)
    g = normalize_vectors(green)
    if red is None:
        _confidences(green_confidence, red_confidence, g)
        return _rotation_from_green_only(g)
    r = normalize_vectors(red)
    c_g, c_r = _confidences(green_confidence, red_confidence, g)
    if c_g is None:
        w_g = torch.full(g.shape[:-1], 0.5, dtype=g.dtype, device=g.device)
    else:
        # green's share of the correction is the OTHER vector's share of the confidence.
        w_g = c_r / (c_g + c_r).clamp_min(torch.finfo(g.dtype).tiny)
    # In-plane orthonormal basis (u, w) with u = g and r = cos(theta) u + sin(theta) w.
    cos_t = (g * r).sum(-1)
    r_perp = r - cos_t.unsqueeze(-1) * g
    sin_t = torch.linalg.vector_norm(r_perp, dim=-1)
    degenerate = sin_t <= 1e-6  # parallel vectors: the plane is undefined, any perpendicular will do
    w = torch.where(degenerate.unsqueeze(-1), _any_perpendicular(g),
                    r_perp / sin_t.clamp_min(1e-6).unsqueeze(-1))
    theta = torch.atan2(sin_t, cos_t)
    a = (theta - 0.5 * math.pi) * w_g  # new green at angle a from u, new red at a + 90 deg
    ca, sa = torch.cos(a).unsqueeze(-1), torch.sin(a).unsqueeze(-1)
    y = ca * g + sa * w
    x = -sa * g + ca * w
    z = torch.linalg.cross(x, y, dim=-1)
    R = torch.stack([x, y, z], dim=-1)
    return _with_symmetric(R, g, mask)


def rotation_from_vectors(green: torch.Tensor, red: torch.Tensor | None = None, method: str = "svd",
                          symmetric: torch.Tensor | bool | None = None,
                          green_confidence: torch.Tensor | None = None,
                          red_confidence: torch.Tensor | None = None) -> torch.Tensor:
    """Rotation from FS-Net's green/red vectors by the chosen method.

    Args:
        green: (..., 3) predicted object y axis in the camera frame.
        red: (..., 3) predicted object x axis, or None (only green counts).
        method: "svd" (FS-Net reference, default) or "orthogonal" (GPV-Pose).
        symmetric: optional (...) bool; where True only green counts.
        green_confidence, red_confidence: optional (...) confidences of the two vectors (none: equal): the
            weights of the SVD fit, or the split of the orthogonal method's correction.

    Returns:
        (..., 3, 3) proper rotations.

    Example:
        >>> g, r = torch.tensor([0.0, 1.0, 0.1]), torch.tensor([1.0, 0.0, 0.0])
        >>> torch.allclose(rotation_from_vectors(g, r), rotation_from_vectors(g, r, method="orthogonal"), atol=1e-6)
        True
    """
    if method == "svd":
        return rotation_from_vectors_svd(green, red, symmetric, green_confidence, red_confidence)
    if method == "orthogonal":
        return rotation_from_vectors_orthogonal(green, red, green_confidence, red_confidence,
                                                symmetric=symmetric)
    raise ValueError(f"method: expected one of {_METHODS}, got {method!r}")
