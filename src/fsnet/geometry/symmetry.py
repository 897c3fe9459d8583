"""Unique rotation targets for symmetric objects (paper appendix "Rotation Representation for Symmetry
Object").

An object whose appearance is unchanged by the rotations g of a symmetry group G (in its canonical
frame) looks the same under every R g. The paper picks one representative,
R* = argmin_{R' in {R g}} D(R', I), with D the geodesic distance, and trains on V = R* [v1, v2] with v1
along the symmetry axis and v2 a fixed orthogonal canonical axis. Minimising the geodesic distance to I
is the same as maximising trace(R'), which is what the code does.

Finite groups (n-fold about an axis, two perpendicular 2-fold axes, or any (G, 3, 3) stack) go through
``canonicalize_rotation``; the continuous circular symmetry of bottle, bowl, can (and a mug whose handle is
hidden) has the closed form ``canonicalize_circular``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from fsnet.constants import CATEGORIES, category_id, symmetric_by_category
from fsnet.geometry.checks import check_matrices
from fsnet.geometry.rotation import axis_angle_to_matrix, normalize_vectors

_AXES = {"x": 0, "y": 1, "z": 2}
# Fixed orthogonal canonical axis v2 paired with each named symmetry axis v1.
_ORTHO_AXIS = {"x": "y", "y": "x", "z": "x"}

AxisLike = str | Sequence[float] | torch.Tensor


def axis_vector(axis: AxisLike, dtype: torch.dtype | None = None,
                device: torch.device | str | None = None) -> torch.Tensor:
    """Unit 3-vector of an axis given as 'x', 'y', 'z' or as a (3,) vector.

    Args:
        axis: axis name or a non-zero (3,) vector (normalised here).
        dtype: floating dtype of the result (default: the tensor's own floating dtype, else torch's default).
        device: device of the result.

    Returns:
        (3,) unit vector.

    Example:
        >>> axis_vector("y").tolist(), axis_vector([0.0, 0.0, 2.0]).tolist()
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    """
    if isinstance(axis, str):
        if axis not in _AXES:
            raise ValueError(f"axis: expected 'x', 'y', 'z' or a 3-vector, got {axis!r}")
        v = torch.zeros(3, dtype=dtype or torch.get_default_dtype(), device=device)
        v[_AXES[axis]] = 1.0
        return v
    if dtype is None:
        dtype = axis.dtype if isinstance(axis, torch.Tensor) and axis.is_floating_point() \
            else torch.get_default_dtype()
    v = torch.as_tensor(axis, dtype=dtype, device=device)
    if v.shape != (3,):
        raise ValueError(f"axis: expected 'x', 'y', 'z' or a (3,) vector, got shape {tuple(v.shape)}")
    n = torch.linalg.vector_norm(v)
    if not bool(n > 0):
        raise ValueError("axis: got a zero vector")
    return v / n


def _ortho_axis_vector(axis: AxisLike, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The fixed canonical v2 for a symmetry axis: x for y, y for x, x for z; for a general vector the
    canonical axis least aligned with it, made orthogonal by Gram-Schmidt."""
    if isinstance(axis, str):
        return axis_vector(_ORTHO_AXIS[axis] if axis in _ORTHO_AXIS else axis, dtype, device)
    a = axis_vector(axis, dtype, device)
    e = torch.zeros_like(a)
    e[int(a.abs().argmin())] = 1.0
    return normalize_vectors(e - (e @ a) * a)


# ------------------------------------------------------------------------------------------------ groups
def n_fold_group(axis: AxisLike, n: int, dtype: torch.dtype | None = None,
                 device: torch.device | str | None = None) -> torch.Tensor:
    """The cyclic group of turns by k * 360 / n degrees (k = 0..n-1) about an axis.

    Args:
        axis: 'x', 'y', 'z' or a (3,) vector.
        n: order of the symmetry (>= 1; 1 gives the identity alone).
        dtype, device: of the result (default dtype: torch's default).

    Returns:
        (n, 3, 3) rotations, the identity first.

    Example:
        >>> G = n_fold_group("z", 4, dtype=torch.float64)
        >>> half_turn = torch.tensor([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]], dtype=torch.float64)
        >>> G.shape, torch.allclose(G[2], half_turn)
        (torch.Size([4, 3, 3]), True)
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    a = axis_vector(axis, dtype, device)
    angles = torch.arange(n, dtype=a.dtype, device=a.device) * (2.0 * math.pi / n)
    G = axis_angle_to_matrix(a.expand(n, 3), angles)
    G[0] = torch.eye(3, dtype=a.dtype, device=a.device)  # exact identity (cos 0 is exact anyway)
    return G


def two_axis_group(axis_a: AxisLike, axis_b: AxisLike, dtype: torch.dtype | None = None,
                   device: torch.device | str | None = None) -> torch.Tensor:
    """Symmetry of an object with two perpendicular 2-fold axes (paper: "Symmetry with two Axes").

    Args:
        axis_a, axis_b: perpendicular axes ('x', 'y', 'z' or (3,) vectors).
        dtype, device: of the result.

    Returns:
        (4, 3, 3): identity, half turn about a, half turn about b, and their product (the half turn
        about a x b).

    Example:
        >>> two_axis_group("x", "y")[3].tolist()  # half turn about x, then about y: the half turn about z
        [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    a = axis_vector(axis_a, dtype, device)
    b = axis_vector(axis_b, a.dtype, a.device)
    if abs(float(a @ b)) > 1e-6:
        raise ValueError(f"two_axis_group: axes must be perpendicular, got cos = {float(a @ b):.3g}")
    # A half turn about unit u is 2 u u^T - I: exact, no trig round-off.
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    Ra = 2.0 * torch.outer(a, a) - eye
    Rb = 2.0 * torch.outer(b, b) - eye
    return torch.stack([eye, Ra, Rb, Ra @ Rb])


def _check_group(group: object, like: torch.Tensor) -> torch.Tensor:
    group = check_matrices(group, "group")
    if group.ndim != 3 or group.shape[0] < 1:
        raise ValueError(f"group: expected shape (G, 3, 3) with G >= 1, got {tuple(group.shape)}")
    return group.to(dtype=like.dtype, device=like.device)


# ------------------------------------------------------------------------------------- canonicalisation
def canonicalize_rotation(R: torch.Tensor, group: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The representative R* = argmin over g in the group of D(R g, I), for a finite symmetry group.

    Args:
        R: (..., 3, 3) object-to-camera rotations.
        group: (G, 3, 3) symmetry rotations in the object's canonical frame (e.g. ``n_fold_group``).

    Returns:
        R_star: (..., 3, 3) = R @ group[index].
        index: (...) int64 index of the chosen group element (the first one on ties).

    Example:
        A box (two 2-fold axes) seen after a half turn about x is the box in its canonical pose:

        >>> G = two_axis_group("x", "y", dtype=torch.float64)
        >>> R_star, index = canonicalize_rotation(G[1], G)
        >>> torch.allclose(R_star, torch.eye(3, dtype=torch.float64)), index.item()
        (True, 1)
    """
    R = check_matrices(R, "R")
    G = _check_group(group, R)
    # trace(R g) = sum_ij R_ij g_ji; the largest trace is the smallest geodesic angle to I.
    traces = torch.einsum("...ij,gji->...g", R, G)
    index = traces.argmax(dim=-1)
    return R @ G[index], index


def canonicalize_circular(R: torch.Tensor, axis: AxisLike = "y") -> torch.Tensor:
    """The rotation R Rot_axis(theta) closest to the identity, over all theta (continuous symmetry).

    trace(R Rot_a(theta)) = cos(theta) (tr R - a^T R a) + sin(theta) tr(R [a]_x) + a^T R a, which is
    largest at theta* = atan2(tr(R [a]_x), tr R - a^T R a). The column R a (for 'y' the green vector)
    is unchanged. For axis 'y' the result is the minimal rotation taking e_y to R e_y.

    Args:
        R: (..., 3, 3) object-to-camera rotations.
        axis: the symmetry axis in the object frame ('x', 'y', 'z' or a (3,) vector).

    Returns:
        (..., 3, 3) canonical rotations.

    Example:
        Any turn about the symmetry axis alone is the same as none:

        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> R = canonicalize_circular(rotation_about_y(torch.tensor(2.0, dtype=torch.float64)))
        >>> torch.allclose(R, torch.eye(3, dtype=torch.float64))
        True
    """
    R = check_matrices(R, "R")
    a = axis_vector(axis, R.dtype, R.device)
    ax, ay, az = a.unbind()
    zero = torch.zeros_like(ax)
    K = torch.stack([zero, -az, ay, az, zero, -ax, -ay, ax, zero]).reshape(3, 3)
    Ra = R @ a
    aRa = Ra @ a
    tr = R.diagonal(dim1=-2, dim2=-1).sum(-1)
    tr_K = (R * K.transpose(0, 1)).sum(dim=(-2, -1))  # trace(R K) = sum_ij R_ij K_ji
    theta = torch.atan2(tr_K, tr - aRa)
    return R @ axis_angle_to_matrix(a.expand(*theta.shape, 3), theta)


def symmetry_vector_targets(R: torch.Tensor, group: torch.Tensor | None = None, circular: bool = False,
                            axis: AxisLike = "y") -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's decoupled targets V = R* [v1, v2] for a symmetric object.

    Args:
        R: (..., 3, 3) ground-truth object-to-camera rotations.
        group: optional (G, 3, 3) finite symmetry group (``n_fold_group``, ``two_axis_group``, ...).
        circular: True for a continuous symmetry about ``axis`` (closed form). Not with ``group``.
            With neither, R* = R.
        axis: the symmetry axis v1 in the object frame. v2 is a fixed perpendicular canonical axis:
            x for 'y', y for 'x', x for 'z'.

    Returns:
        v_sym: (..., 3) R* v1 (for axis 'y': the green vector);
        v_ortho: (..., 3) R* v2 (for axis 'y': the red vector). For circular symmetry v_ortho is the
        red vector of the canonical rotation and carries no information the network can learn; FS-Net
        gives it zero loss weight.

    Example:
        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> R = rotation_about_y(torch.tensor(1.0, dtype=torch.float64))
        >>> green, red = symmetry_vector_targets(R, circular=True)
        >>> green.tolist(), torch.allclose(red, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
        ([0.0, 1.0, 0.0], True)
    """
    R = check_matrices(R, "R")
    if group is not None and circular:
        raise ValueError("symmetry_vector_targets: give either a finite group or circular=True, not both")
    if circular:
        R_star = canonicalize_circular(R, axis)
    elif group is not None:
        R_star, _ = canonicalize_rotation(R, group)
    else:
        R_star = R
    v1 = axis_vector(axis, R.dtype, R.device)
    v2 = _ortho_axis_vector(axis, R.dtype, R.device)
    return R_star @ v1, R_star @ v2


# ------------------------------------------------------------------------------------------- NOCS rules
def _class_ids_tensor(categories: object, device: torch.device | None) -> torch.Tensor:
    """Category names (str or nested sequences of str) or integer class ids -> int64 tensor of ids."""
    if isinstance(categories, str):
        return torch.tensor(category_id(categories), device=device)
    if isinstance(categories, torch.Tensor):
        ids = categories
    else:
        arr = np.asarray(categories)
        if arr.dtype.kind in "US":
            flat = [category_id(str(name)) for name in arr.reshape(-1)]
            ids = torch.tensor(flat, dtype=torch.int64).reshape(arr.shape)
        elif arr.dtype.kind in "iu":
            ids = torch.from_numpy(arr.astype(np.int64))
        else:
            raise ValueError(
                f"categories: expected category names or integer class ids, got dtype {arr.dtype}"
            )
    if ids.is_floating_point() or ids.is_complex() or ids.dtype == torch.bool:
        raise ValueError(f"class ids: expected an integer tensor, got {ids.dtype}")
    ids = ids.to(device=device, dtype=torch.int64)
    if ids.numel() and bool(((ids < 1) | (ids > len(CATEGORIES))).any()):
        raise ValueError(f"class ids: expected values in 1..{len(CATEGORIES)}, got {ids.unique().tolist()}")
    return ids


def symmetric_about_y_mask(categories: object, handle_visible: object = None,
                           device: torch.device | str | None = None) -> torch.Tensor:
    """Which instances count as circularly symmetric about y under the NOCS rules.

    bottle, bowl and can always; a mug only where its handle is not visible.

    Args:
        categories: (...) category names (str or nested lists) or integer class ids 1..6.
        handle_visible: optional (...) bool/int (``handle_visibility`` of the NOCS labels); None means
            visible everywhere (a mug is then never symmetric).
        device: device of the result (default: that of a tensor ``categories``).

    Returns:
        (...) bool tensor, over the broadcast shape of categories and handle_visible.

    Example:
        >>> symmetric_about_y_mask(["bottle", "camera", "mug", "mug"], handle_visible=[1, 1, 1, 0]).tolist()
        [True, False, False, True]
        >>> symmetric_about_y_mask(torch.tensor([1, 2, 3, 4, 5, 6])).tolist()  # class ids, handles visible
        [True, True, False, True, False, False]
    """
    if device is None and isinstance(categories, torch.Tensor):
        device = categories.device
    ids = _class_ids_tensor(categories, torch.device(device) if device is not None else None)
    mask = torch.tensor(symmetric_by_category(handle_visible=True), device=ids.device)[ids - 1]
    if handle_visible is not None:
        hv = handle_visible if isinstance(handle_visible, torch.Tensor) else torch.as_tensor(
            np.asarray(handle_visible))
        if hv.is_floating_point() or hv.is_complex():
            raise ValueError(f"handle_visible: expected bool or integer values, got {hv.dtype}")
        hv = hv.to(ids.device) != 0
        hidden = torch.tensor(symmetric_by_category(handle_visible=False), device=ids.device)[ids - 1]
        try:
            mask = torch.where(hv, mask, hidden)
        except RuntimeError:
            raise ValueError(
                f"handle_visible shape {tuple(hv.shape)} does not broadcast with categories"
                f" {tuple(ids.shape)}"
            ) from None
    return mask


def canonical_rotation_for_category(R: torch.Tensor, categories: object,
                                    handle_visible: object = None) -> torch.Tensor:
    """Ground-truth rotations made unique under the NOCS symmetry rules.

    Instances that are symmetric about y (bottle, bowl, can; mug with hidden handle) get
    ``canonicalize_circular(R, 'y')``; all others keep R.

    Args:
        R: (..., 3, 3) object-to-camera rotations.
        categories: (...) category names or class ids 1..6 (see ``symmetric_about_y_mask``).
        handle_visible: optional (...) bool/int; None means visible.

    Returns:
        (..., 3, 3) rotations.

    Example:
        >>> from fsnet.geometry.rotation import rotation_about_y
        >>> R = rotation_about_y(torch.tensor([0.5, 0.5], dtype=torch.float64))
        >>> out = canonical_rotation_for_category(R, ["can", "laptop"])
        >>> torch.allclose(out[0], torch.eye(3, dtype=torch.float64)), torch.equal(out[1], R[1])
        (True, True)
    """
    R = check_matrices(R, "R")
    mask = symmetric_about_y_mask(categories, handle_visible, device=R.device)
    try:
        mask = torch.broadcast_to(mask, R.shape[:-2])
    except RuntimeError:
        raise ValueError(
            f"categories/handle_visible shape {tuple(mask.shape)} does not broadcast to R's batch shape"
            f" {tuple(R.shape[:-2])}"
        ) from None
    return torch.where(mask[..., None, None], canonicalize_circular(R, "y"), R)

