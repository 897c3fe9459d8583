"""Letterbox resizing and 2D affine maps between original image pixels and detector input pixels.

Coordinates are CONTINUOUS pixel coordinates: pixel ``(row i, column j)`` covers ``[j, j + 1) x [i, i + 1)``,
so a box ``[x1, y1, x2, y2]`` with exclusive integer ends (NOCS ``bboxes``) covers exactly its pixels and an
image of width W spans ``[0, W]``. An affine ``A`` is a (2, 3) matrix with ``[x', y'] = A[:, :2] @ [x, y] +
A[:, 2]`` in those coordinates. :func:`warp_image` converts it to OpenCV's pixel-centre convention (pixel
centres at integers), so a box mapped with :func:`transform_boxes` lands on the warped image's pixels.

The letterbox keeps the aspect ratio: ``s = min(th / h, tw / w)``; the scaled image, ``round(w s) x round(h s)``
pixels, sits in the middle of the target with ``pad = floor((target - scaled) / 2)`` on the left / top and
the rest filled with grey 114 (YOLOv5's value).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

FILL_VALUE: int = 114
"""Grey value of the letterbox border (YOLOv5)."""


def check_hw(hw: Sequence[int], name: str) -> tuple[int, int]:
    """``(H, W)`` as positive ints; ValueError naming the argument ``name`` otherwise."""
    try:
        h, w = (int(v) for v in hw)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected (H, W) positive ints, got {hw!r}") from None
    if h < 1 or w < 1 or (h, w) != tuple(float(v) for v in hw):
        raise ValueError(f"{name}: expected (H, W) positive ints, got {hw!r}")
    return h, w


def _check_affine(affine: np.ndarray) -> np.ndarray:
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (2, 3) or not np.isfinite(affine).all():
        raise ValueError(f"affine: expected a finite (2, 3) matrix, got shape {affine.shape}")
    return affine


def _check_boxes(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes: expected an (N, 4) xyxy array, got shape {boxes.shape}")
    return boxes


def to_homogeneous(affine: np.ndarray) -> np.ndarray:
    """(2, 3) affine -> (3, 3) matrix with last row ``[0, 0, 1]`` (for composing maps with ``@``)."""
    out = np.eye(3)
    out[:2] = _check_affine(affine)
    return out


def letterbox_affine(orig_hw: Sequence[int], target_hw: Sequence[int]) -> np.ndarray:
    """The aspect-keeping resize of an image into the middle of a target canvas.

    Args:
        orig_hw: (H, W) of the original image, pixels.
        target_hw: (H, W) of the target canvas, pixels.

    Returns:
        (2, 3) float64 affine, original -> target continuous pixel coordinates:
        ``[[s, 0, pad_x], [0, s, pad_y]]``.
    """
    h, w = check_hw(orig_hw, "orig_hw")
    th, tw = check_hw(target_hw, "target_hw")
    s = min(th / h, tw / w)
    new_w, new_h = round(w * s), round(h * s)
    pad_x, pad_y = (tw - new_w) // 2, (th - new_h) // 2
    return np.array([[s, 0.0, float(pad_x)], [0.0, s, float(pad_y)]])


def warp_image(image: np.ndarray, affine: np.ndarray, target_hw: Sequence[int],
               fill: int | float = FILL_VALUE) -> np.ndarray:
    """Resample an image through an affine map (bilinear, constant border).

    Args:
        image: (H, W) or (H, W, C) array (any dtype OpenCV warps, e.g. uint8).
        affine: (2, 3) original -> target continuous pixel coordinates.
        target_hw: (H, W) of the output.
        fill: border value (every channel).

    Returns:
        (th, tw[, C]) array of the image's dtype.
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"image: expected an (H, W) or (H, W, C) array, got shape {image.shape}")
    th, tw = check_hw(target_hw, "target_hw")
    a = _check_affine(affine)
    # Continuous u = pixel index + 0.5 on both sides: i' = A (i + 0.5) + t - 0.5.
    m = a.copy()
    m[:, 2] = a[:, 2] + 0.5 * a[:, :2].sum(axis=1) - 0.5
    channels = 1 if image.ndim == 2 else image.shape[2]
    out = cv2.warpAffine(image, m, (tw, th), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(fill,) * min(channels, 4))
    if image.ndim == 3 and out.ndim == 2:  # OpenCV drops a single channel axis
        out = out[..., None]
    return out


def letterbox_input(color: np.ndarray, target_hw: Sequence[int]) -> tuple[torch.Tensor, np.ndarray]:
    """The detector's input of a colour image: letterboxed to ``target_hw``, channels first, in [0, 1].

    Args:
        color: (H, W, 3) uint8 RGB.
        target_hw: (H, W) network input.

    Returns:
        image: (3, th, tw) float32; affine: (2, 3) float64 original -> input pixels.
    """
    affine = letterbox_affine(np.asarray(color).shape[:2], target_hw)
    return input_tensor(warp_image(color, affine, target_hw)), affine


def input_tensor(image: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32 in [0, 1], the detector's input layout."""
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)


def transform_boxes(boxes: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Map boxes through an affine: the axis-aligned box of the 4 mapped corners.

    Exact for scale / translate / flip maps (which keep boxes axis-aligned).

    Args:
        boxes: (N, 4) xyxy continuous pixels.
        affine: (2, 3) map.

    Returns:
        (N, 4) float64 xyxy in the mapped coordinates, ``x1 <= x2`` and ``y1 <= y2``.
    """
    boxes = _check_boxes(boxes)
    a = _check_affine(affine)
    x1, y1, x2, y2 = boxes.T
    corners = np.stack([np.stack([x1, y1], -1), np.stack([x2, y1], -1),
                        np.stack([x1, y2], -1), np.stack([x2, y2], -1)], axis=1)  # (N, 4, 2)
    mapped = corners @ a[:, :2].T + a[:, 2]
    return np.concatenate([mapped.min(axis=1), mapped.max(axis=1)], axis=1).reshape(-1, 4)


def invert_affine(affine: np.ndarray) -> np.ndarray:
    """The inverse of an invertible (2, 3) affine, as a (2, 3) float64 matrix."""
    a = _check_affine(affine)
    det = np.linalg.det(a[:, :2])
    if not abs(det) > 1e-12:
        raise ValueError(f"affine: not invertible (det of the linear part {det:g})")
    inv_lin = np.linalg.inv(a[:, :2])
    return np.concatenate([inv_lin, -(inv_lin @ a[:, 2])[:, None]], axis=1)


def boxes_to_original(boxes: np.ndarray, affine: np.ndarray, orig_hw: Sequence[int]) -> np.ndarray:
    """Boxes in input pixels back to the original image, clipped to it.

    Args:
        boxes: (N, 4) xyxy input (target) pixels.
        affine: (2, 3) original -> input map the image went through.
        orig_hw: (H, W) of the original image.

    Returns:
        (N, 4) float64 xyxy original pixels inside ``[0, W] x [0, H]``.
    """
    h, w = check_hw(orig_hw, "orig_hw")
    out = transform_boxes(boxes, invert_affine(affine))
    out[:, 0::2] = out[:, 0::2].clip(0.0, w)
    out[:, 1::2] = out[:, 1::2].clip(0.0, h)
    return out


def boxes_to_original_torch(boxes: torch.Tensor, affine: torch.Tensor, orig_hw: Sequence[int] | torch.Tensor
                            ) -> torch.Tensor:
    """Torch version of :func:`boxes_to_original` (one image's detections, on their device).

    Args:
        boxes: (N, 4) float xyxy input pixels.
        affine: (2, 3) original -> input map (e.g. ``batch["affine"][b]``).
        orig_hw: (H, W) of the original image (sequence or (2,) tensor, e.g. ``batch["orig_size"][b]``).

    Returns:
        (N, 4) xyxy original pixels, clipped to the image, of ``boxes``' dtype and device.
    """
    if not isinstance(boxes, torch.Tensor) or boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes: expected an (N, 4) tensor, got {getattr(boxes, 'shape', type(boxes))}")
    if not isinstance(affine, torch.Tensor) or affine.shape != (2, 3):
        raise ValueError(f"affine: expected a (2, 3) tensor, got {getattr(affine, 'shape', type(affine))}")
    if isinstance(orig_hw, torch.Tensor):
        orig_hw = orig_hw.tolist()
    h, w = check_hw(orig_hw, "orig_hw")
    work = torch.float32 if boxes.device.type == "mps" else torch.float64
    a = affine.to(device=boxes.device, dtype=work)
    p, q, r, s = a[0, 0], a[0, 1], a[1, 0], a[1, 1]
    det = p * s - q * r
    inv = torch.stack([torch.stack([s, -q]), torch.stack([-r, p])]) / det  # (2, 2)
    shift = -(inv @ a[:, 2])
    b = boxes.to(work)
    corners = torch.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [0, 3]], b[:, [2, 3]]], dim=1)  # (N, 4, 2)
    mapped = corners @ inv.T + shift
    lo, hi = mapped.min(dim=1).values, mapped.max(dim=1).values
    out = torch.cat([lo, hi], dim=1)
    limit = torch.tensor([w, h, w, h], dtype=work, device=boxes.device)
    out = torch.minimum(out.clamp_min(0.0), limit)
    return out.to(boxes.dtype)


__all__ = [
    "FILL_VALUE", "boxes_to_original", "boxes_to_original_torch", "check_hw", "input_tensor", "invert_affine",
    "letterbox_affine", "letterbox_input", "to_homogeneous", "transform_boxes", "warp_image",
]
