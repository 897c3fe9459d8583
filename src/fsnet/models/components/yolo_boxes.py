"""YOLOv3 box encoding and decoding.

A raw prediction at cell (i, j) of a scale with stride ``s`` and anchor (a_w, a_h) holds
``(t_x, t_y, t_w, t_h, objectness, classes...)``; the box (centre, size, input pixels) is

    c_x = (sigmoid(t_x) + j) * s,   c_y = (sigmoid(t_y) + i) * s,   w = a_w * exp(t_w),   h = a_h * exp(t_h).

:func:`encode_boxes` is the inverse for a box assigned to a cell (the offsets' sigmoid targets and the
log-size targets of the original YOLOv3 loss).
"""

from __future__ import annotations

import torch

MAX_LOG_SIZE = 8.0
"""Clamp of t_w, t_h before exp: an untrained network must not overflow (e^8 ~ 3000 anchors)."""


def cell_grid(h: int, w: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32
              ) -> torch.Tensor:
    """(h, w, 2) cell indices (column j, row i)."""
    rows, cols = torch.meshgrid(torch.arange(h, device=device, dtype=dtype),
                                torch.arange(w, device=device, dtype=dtype), indexing="ij")
    return torch.stack([cols, rows], dim=-1)


def decode_boxes(raw: torch.Tensor, anchors: torch.Tensor, stride: int) -> torch.Tensor:
    """Boxes of one scale's raw output.

    Args:
        raw: (B, A, H, W, 5 + C) raw network output (only the first 4 channels are used).
        anchors: (A, 2) anchor width and height, input pixels.
        stride: pixels per cell.

    Returns:
        (B, A, H, W, 4) boxes ``(c_x, c_y, w, h)``, input pixels.
    """
    if raw.dim() != 5 or raw.shape[-1] < 4 or anchors.shape != (raw.shape[1], 2):
        raise ValueError(f"raw (B, A, H, W, 5 + C) and anchors (A, 2) expected, got {tuple(raw.shape)} and "
                         f"{tuple(anchors.shape)}")
    grid = cell_grid(raw.shape[2], raw.shape[3], raw.device, raw.dtype)
    xy = (torch.sigmoid(raw[..., :2]) + grid) * stride
    wh = torch.exp(raw[..., 2:4].clamp(max=MAX_LOG_SIZE)) * anchors.to(raw.dtype)[None, :, None, None, :]
    return torch.cat([xy, wh], dim=-1)


def encode_boxes(boxes: torch.Tensor, cells: torch.Tensor, anchors: torch.Tensor, stride: int,
                 eps: float = 1e-6) -> torch.Tensor:
    """Targets of boxes assigned to cells: ``(sigmoid(t_x), sigmoid(t_y), t_w, t_h)``.

    Args:
        boxes: (N, 4) ``(c_x, c_y, w, h)`` input pixels.
        cells: (N, 2) cell (column j, row i) each box is assigned to.
        anchors: (N, 2) the anchor each box is assigned to.
        stride: pixels per cell.

    Returns:
        (N, 4): the centre offsets inside the cell in [0, 1] (the sigmoid of t_x, t_y) and log(w / a_w),
        log(h / a_h).
    """
    offsets = boxes[:, :2] / stride - cells.to(boxes.dtype)
    log_size = torch.log(boxes[:, 2:4].clamp(min=eps) / anchors.to(boxes.dtype))
    return torch.cat([offsets, log_size], dim=1)
