"""Pinhole camera: intrinsics, back-projection of depth maps and projection of points.

Pixel conventions: ``depth_to_points`` returns pixel indices as (row, col) (array indexing), while
``project_points`` returns image coordinates (u, v) = (col, row), both with the centre of pixel
(row, col) at integer coordinates, as the NOCS code does. So projecting the points of pixel (r, c) gives
(u, v) = (c, r).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from fsnet.constants import DEPTH_UNIT_M, INTRINSICS_KEYS, NOCS_REAL_INTRINSICS
from fsnet.geometry.checks import check_intrinsics, check_vectors

ArrayLike = np.ndarray | torch.Tensor
_NUMPY_FLOATS = {torch.float16: np.float16, torch.float32: np.float32, torch.float64: np.float64}


def intrinsics_matrix(fx: float | torch.Tensor, fy: float | torch.Tensor, cx: float | torch.Tensor,
                      cy: float | torch.Tensor, dtype: torch.dtype | None = None,
                      device: torch.device | str | None = None) -> torch.Tensor:
    """The pinhole intrinsics matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].

    Args:
        fx, fy: focal lengths in pixels (> 0); floats or (...) tensors for a batch of cameras.
        cx, cy: principal point in pixels (u = column, v = row).
        dtype: floating dtype (default: torch's default dtype).
        device: device of the result.

    Returns:
        (3, 3), or (..., 3, 3) for tensor arguments.

    Example:
        >>> intrinsics_matrix(500.0, 500.0, 320.0, 240.0).tolist()
        [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
    """
    dtype = dtype or torch.get_default_dtype()
    vals = [torch.as_tensor(v, dtype=dtype, device=device) for v in (fx, fy, cx, cy)]
    try:
        fx_t, fy_t, cx_t, cy_t = torch.broadcast_tensors(*vals)
    except RuntimeError:
        raise ValueError(f"fx, fy, cx, cy shapes {[tuple(v.shape) for v in vals]} do not broadcast") from None
    if bool((fx_t <= 0).any()) or bool((fy_t <= 0).any()):
        raise ValueError(f"focal lengths must be > 0, got fx={fx}, fy={fy}")
    zero, one = torch.zeros_like(fx_t), torch.ones_like(fx_t)
    return torch.stack([fx_t, zero, cx_t, zero, fy_t, cy_t, zero, zero, one], dim=-1).reshape(
        *fx_t.shape, 3, 3)


def intrinsics_from_dict(params: Mapping[str, float], dtype: torch.dtype | None = None,
                         device: torch.device | str | None = None) -> torch.Tensor:
    """Intrinsics matrix from a mapping with keys fx, fy, cx, cy (e.g. ``NOCS_REAL_INTRINSICS``).

    Extra keys (width, height) are ignored.

    Returns:
        (3, 3) intrinsics.

    Example:
        >>> intrinsics_from_dict({"fx": 500.0, "fy": 400.0, "cx": 320.0, "cy": 240.0})[1].tolist()
        [0.0, 400.0, 240.0]
    """
    missing = [k for k in INTRINSICS_KEYS if k not in params]
    if missing:
        raise ValueError(f"intrinsics dict: missing keys {missing}; got keys {sorted(params)}")
    return intrinsics_matrix(params["fx"], params["fy"], params["cx"], params["cy"], dtype=dtype,
                             device=device)


def nocs_real_intrinsics(dtype: torch.dtype | None = None,
                         device: torch.device | str | None = None) -> torch.Tensor:
    """The (3, 3) intrinsics of the NOCS-REAL camera (640x480), from ``fsnet.constants``.

    Example:
        >>> nocs_real_intrinsics(torch.float64).diagonal().tolist()
        [591.0125, 590.16775, 1.0]
    """
    return intrinsics_from_dict(NOCS_REAL_INTRINSICS, dtype=dtype, device=device)


def depth_to_points(depth: ArrayLike, K: ArrayLike, mask: ArrayLike | None = None,
                    depth_scale: float = DEPTH_UNIT_M, dtype: torch.dtype | None = None,
                    with_pixels: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Back-project a depth map to 3D points in the camera frame.

    A pixel (row, col) with depth z (metres) gives X = z K^-1 [col, row, 1]^T. Depth 0 (and negative or
    non-finite values of a float map) means "missing" and is skipped.

    Args:
        depth: (H, W) depth map, numpy or torch; NOCS PNGs are uint16 millimetres.
        K: (3, 3) intrinsics (pixels), numpy or torch.
        mask: optional (H, W) bool; only pixels where it is True are used.
        depth_scale: metres per depth unit (0.001 for millimetre PNGs; 1.0 for a map in metres).
        dtype: floating dtype of ``points`` (default: K's dtype when K is a float tensor, else torch's
            default dtype).
        with_pixels: also return the pixels (False: None in their place, for callers that do not need them).

    Returns:
        points: (N, 3) metres, camera frame (x right, y down, z forward), in row-major pixel order.
        pixels: (N, 2) int64 (row, col) of each point, or None.

    Example:
        >>> K = intrinsics_matrix(100.0, 100.0, 1.0, 0.5, dtype=torch.float64)
        >>> depth = np.array([[1000, 0], [2000, 1000]], dtype=np.uint16)  # millimetres, 0 = no measurement
        >>> points, pixels = depth_to_points(depth, K)
        >>> pixels.tolist()
        [[0, 0], [1, 0], [1, 1]]
        >>> points.round(decimals=6).tolist()
        [[-0.01, -0.005, 1.0], [-0.02, 0.01, 2.0], [0.0, 0.005, 1.0]]
    """
    # numpy throughout: a crop of a frame is a few thousand pixels, where torch's per-op overhead and its
    # advanced indexing cost more than the arithmetic (the point extraction runs once per object).
    if isinstance(depth, torch.Tensor):
        device = depth.device
        depth_np = depth.detach().cpu().numpy()
    elif isinstance(depth, np.ndarray):
        device, depth_np = torch.device("cpu"), depth
    else:
        raise ValueError(f"depth: expected a numpy array or torch tensor, got {type(depth).__name__}")
    if depth_np.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), got {tuple(depth_np.shape)}")
    if not (np.issubdtype(depth_np.dtype, np.integer) or np.issubdtype(depth_np.dtype, np.floating)):
        raise ValueError(f"depth: expected an integer or floating depth map, got dtype {depth_np.dtype}")
    K_in = K
    K = check_intrinsics(torch.as_tensor(K) if isinstance(K, np.ndarray) else K)
    if K.ndim != 2:
        raise ValueError(f"K: expected shape (3, 3), got {tuple(K.shape)}")
    if dtype is None:
        dtype = K.dtype if isinstance(K_in, torch.Tensor) else torch.get_default_dtype()
    if not dtype.is_floating_point:
        raise ValueError(f"dtype: expected a floating dtype, got {dtype}")
    if not depth_scale > 0:
        raise ValueError(f"depth_scale: expected > 0 metres per unit, got {depth_scale}")
    valid = depth_np > 0
    if np.issubdtype(depth_np.dtype, np.floating):
        valid &= np.isfinite(depth_np)
    if mask is not None:
        mask_np = mask.detach().cpu().numpy() if isinstance(mask, torch.Tensor) else mask
        if not isinstance(mask_np, np.ndarray) or mask_np.dtype != np.bool_:
            got = mask_np.dtype if isinstance(mask_np, np.ndarray) else type(mask).__name__
            raise ValueError(f"mask: expected a bool (H, W) array, got {got}")
        if mask_np.shape != depth_np.shape:
            raise ValueError(
                f"mask: expected shape {tuple(depth_np.shape)} like depth, got {tuple(mask_np.shape)}")
        valid &= mask_np
    # Row-major flat indices, the rows from the per-row counts: a 2D nonzero (or a divmod) costs several times more.
    flat = np.flatnonzero(valid)
    per_row = np.count_nonzero(valid, axis=1)
    rows = np.repeat(np.arange(valid.shape[0]), per_row)
    cols = flat - rows * valid.shape[1]
    z = depth_np.ravel()[flat].astype(np.float64) * depth_scale
    # X = z K^-1 (u, v, 1) with (u, v) = (col, row), in float64 for accuracy, then cast.
    K_inv = np.linalg.inv(K.detach().cpu().numpy().astype(np.float64))
    points = np.empty((rows.shape[0], 3), dtype=np.float64)
    if K_inv[0, 1] == 0.0 and K_inv[1, 0] == 0.0 and K_inv[2].tolist() == [0.0, 0.0, 1.0]:
        # No skew: x depends on the column only and y on the row only, so their factors are computed once per
        # column and row. The terms left out are exact zeros, which change no bit of the full product's sums.
        x_of_col = np.arange(valid.shape[1], dtype=np.float64) * K_inv[0, 0] + K_inv[0, 2]
        y_of_row = np.arange(valid.shape[0], dtype=np.float64) * K_inv[1, 1] + K_inv[1, 2]
        np.multiply(x_of_col[cols], z, out=points[:, 0])
        np.multiply(np.repeat(y_of_row, per_row), z, out=points[:, 1])
        points[:, 2] = z
    else:
        u, v = cols.astype(np.float64), rows.astype(np.float64)
        for axis in range(3):
            points[:, axis] = (u * K_inv[axis, 0] + v * K_inv[axis, 1] + K_inv[axis, 2]) * z
    # numpy's cast is several times faster than torch's float64 -> float32 copy on CPU.
    np_dtype = _NUMPY_FLOATS.get(dtype)
    points_t = torch.from_numpy(points.astype(np_dtype, copy=False)) if np_dtype else torch.from_numpy(points)
    if not with_pixels:
        return points_t.to(device=device, dtype=dtype), None
    pixels = np.stack([rows, cols], axis=1).astype(np.int64, copy=False)
    return points_t.to(device=device, dtype=dtype), torch.from_numpy(pixels).to(device)


def project_points(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Project camera-frame points to pixel coordinates.

    Points must lie in front of the camera (z > 0); z = 0 gives inf, which is left to the caller.

    Args:
        points: (..., N, 3) metres, camera frame.
        K: (3, 3) or (..., 3, 3) intrinsics (pixels), broadcastable with the batch dims of points.

    Returns:
        (..., N, 2) pixel coordinates (u, v) = (column, row), in points' dtype.

    Example:
        Projection inverts ``depth_to_points``: the point of pixel (row, col) lands at (u, v) = (col, row).

        >>> K = intrinsics_matrix(100.0, 100.0, 1.0, 0.5, dtype=torch.float64)
        >>> points = torch.tensor([[-0.01, -0.005, 1.0], [-0.02, 0.01, 2.0]], dtype=torch.float64)
        >>> project_points(points, K).round(decimals=6).tolist()
        [[0.0, 0.0], [0.0, 1.0]]
    """
    points = check_vectors(points, "points")
    if points.ndim < 2:
        raise ValueError(f"points: expected shape (..., N, 3), got {tuple(points.shape)}")
    K = check_intrinsics(K).to(dtype=points.dtype, device=points.device)
    try:
        p = points @ K.transpose(-1, -2)
    except RuntimeError:
        raise ValueError(
            f"K {tuple(K.shape)} does not broadcast with points {tuple(points.shape)}"
        ) from None
    return p[..., :2] / p[..., 2:3]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: focal lengths and principal point in pixels, and optionally the image size.

    Attributes:
        fx, fy: focal lengths (pixels, > 0).
        cx, cy: principal point (pixels; cx along columns, cy along rows).
        width, height: image size in pixels, or None when unknown.

    Example:
        >>> cam = Camera(500.0, 500.0, 320.0, 240.0, width=640, height=480)
        >>> cam.matrix().tolist()
        [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
        >>> Camera.from_matrix(cam.matrix()) == Camera(500.0, 500.0, 320.0, 240.0)
        True
        >>> Camera.nocs_real().width
        640
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                    or not np.isfinite(value):
                raise ValueError(f"camera: {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"camera: focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or int(value) != value or int(value) < 1:
                raise ValueError(f"camera: {name} must be a positive integer or None, got {value!r}")
            object.__setattr__(self, name, int(value))

    @classmethod
    def from_mapping(cls, params: Mapping[str, float]) -> Camera:
        """From a mapping with fx, fy, cx, cy (and optionally width, height), e.g. ``NOCS_REAL_INTRINSICS``."""
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in params]
        if missing:
            raise ValueError(f"camera: missing keys {missing}; got keys {sorted(params)}")
        return cls(params["fx"], params["fy"], params["cx"], params["cy"], params.get("width"),
                   params.get("height"))

    @classmethod
    def from_matrix(cls, K: ArrayLike, width: int | None = None, height: int | None = None) -> Camera:
        """From a (3, 3) intrinsics matrix (numpy or torch; no skew)."""
        K = torch.as_tensor(np.asarray(K, dtype=np.float64) if not isinstance(K, torch.Tensor) else K)
        if K.shape != (3, 3):
            raise ValueError(f"camera: expected a (3, 3) intrinsics matrix, got shape {tuple(K.shape)}")
        K = check_intrinsics(K.to(torch.float64))
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height)

    @classmethod
    def nocs_real(cls) -> Camera:
        """The NOCS-REAL camera (640x480), from ``fsnet.constants``."""
        return cls.from_mapping(NOCS_REAL_INTRINSICS)

    def matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """(3, 3) intrinsics matrix."""
        return intrinsics_matrix(self.fx, self.fy, self.cx, self.cy, dtype=dtype)

    def to_dict(self) -> dict[str, float | int]:
        """``{fx, fy, cx, cy[, width, height]}`` (plain JSON values)."""
        out: dict[str, float | int] = {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
        if self.width is not None:
            out["width"] = self.width
        if self.height is not None:
            out["height"] = self.height
        return out
