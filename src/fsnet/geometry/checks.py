"""Input checks of the geometry functions, in one place (in the spirit of kornia's ``KORNIA_CHECK_*``).

Every public geometry function validates its arguments with these before computing anything, so a wrong
shape or dtype stops with a ``ValueError`` that names the argument, what was expected and what came,
instead of a broadcasting error deep inside the maths. The ``check_*`` functions that return a tensor
return their input (converted where the docstring says so), so they can be used inline:
``R = check_matrices(R, "R")``.

Example:
    >>> import torch
    >>> check_vectors(torch.zeros(2, 3), "t").shape
    torch.Size([2, 3])
    >>> check_vectors(torch.zeros(2, 4), "t")
    Traceback (most recent call last):
        ...
    ValueError: t: expected shape (..., 3), got (2, 4)
"""

from __future__ import annotations

import numpy as np
import torch


def require_tensor(x: object, name: str) -> torch.Tensor:
    """``x`` itself if it is a ``torch.Tensor``; raises ``ValueError`` otherwise."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    return x


def require_float(x: object, name: str) -> torch.Tensor:
    """``x`` itself if it is a floating-point tensor (float32/float64/...); raises ``ValueError`` otherwise."""
    x = require_tensor(x, name)
    if not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor (float32/float64), got {x.dtype}")
    return x


def check_vectors(x: object, name: str) -> torch.Tensor:
    """A floating tensor of shape (..., 3): 3D points or directions.

    >>> check_vectors(torch.ones(3, dtype=torch.int64), "v")
    Traceback (most recent call last):
        ...
    ValueError: v: expected a floating-point tensor (float32/float64), got torch.int64
    """
    x = require_float(x, name)
    if x.ndim < 1 or x.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), got {tuple(x.shape)}")
    return x


def check_matrices(x: object, name: str) -> torch.Tensor:
    """A floating tensor of shape (..., 3, 3): rotations or scaled rotations."""
    x = require_float(x, name)
    if x.ndim < 2 or tuple(x.shape[-2:]) != (3, 3):
        raise ValueError(f"{name}: expected shape (..., 3, 3), got {tuple(x.shape)}")
    return x


def check_mask(mask: object, name: str, batch_shape: torch.Size, device: torch.device) -> torch.Tensor:
    """A bool tensor (or python bool) broadcastable to ``batch_shape``; returned broadcast, on ``device``.

    >>> check_mask(True, "symmetric", torch.Size([2]), torch.device("cpu")).tolist()
    [True, True]
    """
    if isinstance(mask, bool):
        mask = torch.tensor(mask, device=device)
    mask = require_tensor(mask, name)
    if mask.dtype != torch.bool:
        raise ValueError(f"{name}: expected a bool tensor, got {mask.dtype}")
    try:
        return torch.broadcast_to(mask.to(device), batch_shape)
    except RuntimeError:
        raise ValueError(
            f"{name}: shape {tuple(mask.shape)} does not broadcast to the batch shape {tuple(batch_shape)}"
        ) from None


def check_intrinsics(K: object, name: str = "K") -> torch.Tensor:
    """Pinhole intrinsics (3, 3) or (..., 3, 3), floating, last row [0, 0, 1]; numpy arrays are converted.

    A transposed K (the principal point in the last row) is the usual mistake, hence the check of that row.

    >>> check_intrinsics(torch.tensor([[500.0, 0, 0], [0, 500.0, 0], [320.0, 240.0, 1]]))
    Traceback (most recent call last):
        ...
    ValueError: K: last row must be [0, 0, 1] (is K transposed?), got [320.0, 240.0, 1.0]
    """
    K = torch.as_tensor(K) if isinstance(K, np.ndarray) else K
    K = require_float(K, name)
    if K.ndim < 2 or tuple(K.shape[-2:]) != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3) or (..., 3, 3), got {tuple(K.shape)}")
    last = K[..., 2, :]
    if K.ndim == 2:  # torch.allclose's rule on three Python floats: a per-object call, where small ops add up
        values = last.tolist()
        close = all(abs(a - b) <= 1e-8 + 1e-5 * abs(b) for a, b in zip(values, (0.0, 0.0, 1.0), strict=True))
    else:
        close = torch.allclose(last, torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device).expand_as(last))
    if not close:
        raise ValueError(f"{name}: last row must be [0, 0, 1] (is K transposed?), got {last.tolist()}")
    return K


def check_pose(RT: object, name: str) -> torch.Tensor:
    """4x4 poses (..., 4, 4), floating, with the last row [0, 0, 0, 1] (``[s R | t; 0 0 0 1]``)."""
    RT = require_float(RT, name)
    if RT.ndim < 2 or tuple(RT.shape[-2:]) != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got {tuple(RT.shape)}")
    last = RT[..., 3, :]
    expected = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=RT.dtype, device=RT.device)
    if not torch.allclose(last, expected.expand_as(last)):
        # A transposed pose would put the translation here.
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1] (is the pose transposed?)")
    return RT


def as_float_tensor(x: object) -> torch.Tensor:
    """``x`` as a tensor (numpy arrays, lists, numbers), integers converted to torch's default float dtype.

    >>> as_float_tensor([1, 2]).dtype
    torch.float32
    """
    t = torch.as_tensor(x)
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    return t


def check_trailing_shape(x: torch.Tensor, trailing: tuple[int, ...], name: str,
                         expected: str | None = None) -> torch.Tensor:
    """``x`` if its last dimensions are ``trailing`` (any leading batch dimensions).

    Args:
        x: the tensor.
        trailing: the required last dimensions, e.g. ``(4, 4)``.
        name: argument name for the error.
        expected: how to write the expected shape in the error (default ``"(..., 4, 4)"`` from ``trailing``).

    >>> check_trailing_shape(torch.zeros(5, 3, 3), (4, 4), "RT")
    Traceback (most recent call last):
        ...
    ValueError: RT: expected shape (..., 4, 4), got (5, 3, 3)
    """
    n = len(trailing)
    if x.dim() < n or tuple(x.shape[x.dim() - n:]) != tuple(trailing):
        want = expected or "(..., " + ", ".join(map(str, trailing)) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(x.shape)}")
    return x


def check_boxes_2d(boxes: object, name: str, flat: bool = False) -> torch.Tensor:
    """2D boxes: a tensor of shape (..., 4), or exactly (N, 4) when ``flat``.

    >>> check_boxes_2d(torch.zeros(2, 5, 4), "boxes", flat=True)
    Traceback (most recent call last):
        ...
    ValueError: boxes: expected shape (N, 4), got (2, 5, 4)
    """
    if not isinstance(boxes, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor of shape (..., 4), got {type(boxes).__name__}")
    if boxes.dim() < 1 or boxes.shape[-1] != 4:
        raise ValueError(f"{name}: expected shape (..., 4), got {tuple(boxes.shape)}")
    if flat and boxes.dim() != 2:
        raise ValueError(f"{name}: expected shape (N, 4), got {tuple(boxes.shape)}")
    return boxes
