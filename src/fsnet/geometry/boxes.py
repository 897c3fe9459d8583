"""3D boxes (NOCS corner order), rigid/similarity transforms, and 2D boxes from masks.

A 3D box is described as in the NOCS code: a size (x, y, z extents, metres, canonical frame) and a 4x4
transform ``RT`` whose rotation block may carry a scale (``RT[:3, :3] = s R``). The box is always
``RT`` applied to ``box_corners(size)``.

2D boxes are ``(y1, x1, y2, x2)`` pixel indices with ``y2``/``x2`` exclusive (last index + 1), the
convention of the NOCS ``*_label.pkl`` files.
"""

from __future__ import annotations

import numpy as np
import torch

from fsnet.geometry.camera import project_points
from fsnet.geometry.checks import as_float_tensor, check_trailing_shape

# Sign of (x, y, z) of each corner, in the order of the NOCS ``get_3d_bbox``. The order matters: the
# legacy NOCS IoU compares corner k of one box with corner k of the other.
_CORNER_SIGNS: tuple[tuple[float, float, float], ...] = (
    (+1.0, +1.0, +1.0),
    (+1.0, +1.0, -1.0),
    (-1.0, +1.0, +1.0),
    (-1.0, +1.0, -1.0),
    (+1.0, -1.0, +1.0),
    (+1.0, -1.0, -1.0),
    (-1.0, -1.0, +1.0),
    (-1.0, -1.0, -1.0),
)

# Pairs of corner indices that differ in exactly one sign: 4 edges along z, 4 along x, 4 along y.
_EDGES: tuple[tuple[int, int], ...] = (
    (0, 1), (2, 3), (4, 5), (6, 7),
    (0, 2), (1, 3), (4, 6), (5, 7),
    (0, 4), (1, 5), (2, 6), (3, 7),
)


def corner_signs(dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """Signs of the 8 box corners in NOCS order.

    Returns:
        (8, 3) tensor of +-1; corner k of a box of size ``s`` is ``corner_signs()[k] * s / 2``.

    Example:
        >>> corner_signs()[[0, 1, 7]].tolist()
        [[1.0, 1.0, 1.0], [1.0, 1.0, -1.0], [-1.0, -1.0, -1.0]]
    """
    return torch.tensor(_CORNER_SIGNS, dtype=dtype, device=device)


def box_corners(size) -> torch.Tensor:
    """Corners of boxes centred at the origin, in NOCS order.

    With ``(a, b, c) = size / 2`` the corners are (+a,+b,+c), (+a,+b,-c), (-a,+b,+c), (-a,+b,-c),
    (+a,-b,+c), (+a,-b,-c), (-a,-b,+c), (-a,-b,-c).

    Args:
        size: (..., 3) box extents along x, y, z (any length unit; metres in fsnet).

    Returns:
        (..., 8, 3) corners, same unit and dtype as ``size``.

    Example:
        >>> box_corners(torch.tensor([0.2, 0.4, 0.6], dtype=torch.float64))[[0, 7]].tolist()
        [[0.1, 0.2, 0.3], [-0.1, -0.2, -0.3]]
    """
    size = as_float_tensor(size)
    check_trailing_shape(size, (3,), "size")
    signs = corner_signs(size.dtype, size.device)
    return signs * (0.5 * size).unsqueeze(-2)


def box_edges() -> torch.Tensor:
    """The 12 edges of a box as pairs of indices into ``box_corners`` (for drawing).

    Returns:
        (12, 2) int64 tensor.

    Example:
        >>> box_edges()[:4].tolist()  # the four edges along z
        [[0, 1], [2, 3], [4, 5], [6, 7]]
    """
    return torch.tensor(_EDGES, dtype=torch.int64)


def transform_points(points, RT) -> torch.Tensor:
    """Apply homogeneous 4x4 transforms to 3D points, dividing by w like the NOCS code.

    Args:
        points: (..., N, 3) points.
        RT: (..., 4, 4) transforms; leading dims broadcast with those of ``points``.

    Returns:
        (..., N, 3) transformed points ``(RT @ [p; 1])[:3] / (RT @ [p; 1])[3]``.

    Example:
        >>> RT = make_rt(torch.eye(3), torch.tensor([0.0, 0.0, 1.0]), scale=torch.tensor(2.0))
        >>> transform_points(torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.25, 0.0]]), RT).tolist()
        [[1.0, 0.0, 1.0], [0.0, 0.5, 1.0]]
    """
    points = as_float_tensor(points)
    RT = as_float_tensor(RT)
    check_trailing_shape(points, (3,), "points", "(..., N, 3)")
    if points.dim() < 2:
        raise ValueError(f"points: expected shape (..., N, 3), got {tuple(points.shape)}")
    check_trailing_shape(RT, (4, 4), "RT")
    dtype = torch.promote_types(points.dtype, RT.dtype)
    points, RT = points.to(dtype), RT.to(dtype)
    hom = points @ RT[..., :3, :3].transpose(-1, -2) + RT[..., None, :3, 3]
    w = points @ RT[..., 3, :3].unsqueeze(-1) + RT[..., 3, 3, None, None]
    return hom / w


def make_rt(R, t, scale=None) -> torch.Tensor:
    """Build 4x4 similarity transforms ``[[s R, t], [0, 1]]``.

    Args:
        R: (..., 3, 3) rotations.
        t: (..., 3) translations (metres).
        scale: (...) scale factors, or None for 1.

    Returns:
        (..., 4, 4) transforms; leading dims are the broadcast of those of the inputs.

    Example:
        >>> make_rt(torch.eye(3), torch.tensor([1.0, 2.0, 3.0]), scale=torch.tensor(0.5)).tolist()
        [[0.5, 0.0, 0.0, 1.0], [0.0, 0.5, 0.0, 2.0], [0.0, 0.0, 0.5, 3.0], [0.0, 0.0, 0.0, 1.0]]
        >>> make_rt(torch.eye(3), torch.zeros(5, 3)).shape  # leading dims broadcast
        torch.Size([5, 4, 4])
    """
    R = as_float_tensor(R)
    t = as_float_tensor(t)
    check_trailing_shape(R, (3, 3), "R")
    check_trailing_shape(t, (3,), "t")
    dtype = torch.promote_types(R.dtype, t.dtype)
    lead = [R.shape[:-2], t.shape[:-1]]
    if scale is not None:
        scale = as_float_tensor(scale)
        dtype = torch.promote_types(dtype, scale.dtype)
        lead.append(scale.shape)
    batch = torch.broadcast_shapes(*lead)
    M = R.to(dtype).expand(*batch, 3, 3)
    if scale is not None:
        M = M * scale.to(dtype).expand(batch)[..., None, None]
    RT = torch.zeros(*batch, 4, 4, dtype=dtype, device=R.device)
    RT[..., :3, :3] = M
    RT[..., :3, 3] = t.to(dtype).expand(*batch, 3)
    RT[..., 3, 3] = 1.0
    return RT


def box_corners_in_camera(RT, size) -> torch.Tensor:
    """Corners of boxes placed by ``RT``.

    Args:
        RT: (..., 4, 4) object-to-camera transforms (rotation block may include a scale).
        size: (..., 3) box extents in the object frame (before the scale in ``RT``).

    Returns:
        (..., 8, 3) corners in the camera frame, NOCS order.

    Example:
        >>> RT = make_rt(torch.eye(3, dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        >>> box_corners_in_camera(RT, torch.tensor([0.2, 0.2, 0.2], dtype=torch.float64))[0].tolist()
        [0.1, 0.1, 1.1]
    """
    return transform_points(box_corners(size), RT)


def project_box(RT, size, K) -> torch.Tensor:
    """Project the corners of boxes into the image.

    Args:
        RT: (..., 4, 4) object-to-camera transforms (metres).
        size: (..., 3) box extents in the object frame.
        K: (3, 3) or (..., 3, 3) camera intrinsics (pixels).

    Returns:
        (..., 8, 2) pixel coordinates (u, v) of the corners, NOCS order; draw with ``box_edges()``.

    Example:
        >>> K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        >>> RT = make_rt(torch.eye(3, dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        >>> uv = project_box(RT, torch.tensor([0.2, 0.2, 0.2], dtype=torch.float64), K)
        >>> uv.shape, uv[1].round(decimals=6).tolist()  # corner (+x, +y, -z) at depth 0.9
        (torch.Size([8, 2]), [61.111111, 51.111111])
    """
    return project_points(box_corners_in_camera(RT, size), K)


def _as_2d_mask(mask, name: str) -> torch.Tensor:
    if isinstance(mask, np.ndarray):
        mask = np.ascontiguousarray(mask)  # torch refuses negative strides (flipped views)
    m = torch.as_tensor(mask)
    if m.dim() != 2:
        raise ValueError(f"{name}: expected a (H, W) image, got shape {tuple(m.shape)}")
    return m


def _first_last(any_along: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """First index and last index + 1 of True along the last dim of a (K, L) bool tensor."""
    L = any_along.shape[-1]
    idx = torch.arange(L, device=any_along.device)
    first = torch.where(any_along, idx, L).amin(-1)
    last = torch.where(any_along, idx, -1).amax(-1) + 1
    return first, last


def box_2d_from_mask(mask) -> tuple[int, int, int, int]:
    """Tight 2D box of a binary mask, NOCS style.

    Args:
        mask: (H, W) bool (or 0/1) mask, torch or numpy.

    Returns:
        ``(y1, x1, y2, x2)`` ints with ``y2``, ``x2`` exclusive (last row/column index + 1).

    Raises:
        ValueError: if the mask is not 2D or has no True pixel.

    Example:
        >>> mask = torch.zeros(4, 6, dtype=torch.bool)
        >>> mask[1:3, 2:5] = True
        >>> box_2d_from_mask(mask)
        (1, 2, 3, 5)
    """
    # numpy: the result is Python ints anyway, and numpy is ~20x faster than torch on one image (the synthetic
    # data generator and the NOCS writer box every instance of every frame)
    m = np.asarray(mask.detach().cpu() if isinstance(mask, torch.Tensor) else mask)
    if m.ndim != 2:
        raise ValueError(f"mask: expected a (H, W) image, got shape {tuple(m.shape)}")
    if m.dtype != np.bool_:
        m = m != 0
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    if not rows.size:
        raise ValueError("mask: empty (no True pixel), it has no 2D box")
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def boxes_from_instance_mask(mask, ids) -> torch.Tensor:
    """Tight 2D boxes of several instances of an instance-id image.

    Args:
        mask: (H, W) integer image of instance ids (NOCS: 255 is background).
        ids: (K,) instance ids to box.

    Returns:
        (K, 4) int64 boxes ``(y1, x1, y2, x2)``, ``y2``/``x2`` exclusive. An id with no pixel gets the
        sentinel row ``(0, 0, 0, 0)`` (zero area), as the NOCS ``extract_bboxes`` does.

    Example:
        >>> mask = torch.full((4, 6), 255, dtype=torch.uint8)
        >>> mask[1:3, 2:5] = 3
        >>> boxes_from_instance_mask(mask, [3, 7]).tolist()  # id 7 has no pixel
        [[1, 2, 3, 5], [0, 0, 0, 0]]
    """
    m = _as_2d_mask(mask, "mask")
    if m.is_floating_point() or m.dtype == torch.bool:
        raise ValueError(f"mask: expected an integer instance-id image, got dtype {m.dtype}")
    ids_t = torch.as_tensor(ids, device=m.device)
    if ids_t.dim() != 1:
        raise ValueError(f"ids: expected shape (K,), got {tuple(ids_t.shape)}")
    hit = m.to(torch.int64).unsqueeze(0) == ids_t.to(torch.int64)[:, None, None]  # (K, H, W)
    rows, cols = hit.any(2), hit.any(1)
    y1, y2 = _first_last(rows)
    x1, x2 = _first_last(cols)
    boxes = torch.stack([y1, x1, y2, x2], dim=-1).to(torch.int64)
    empty = ~rows.any(1)
    return torch.where(empty[:, None], torch.zeros_like(boxes), boxes)
