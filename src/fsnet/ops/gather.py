"""Gathering rows of batched point tensors by per-batch-element indices."""

from __future__ import annotations

import torch
from torch import Tensor


def flat_index(index: Tensor, n: int) -> Tensor:
    """Indices into N of each batch element -> indices into the flattened (B * N) rows.

    Args:
        index: (B, ...) long indices into N.
        n: N, the rows per batch element.

    Returns:
        (B, ...) long, ``index[b, ...] + b * n``.
    """
    offset = torch.arange(index.shape[0], device=index.device) * n
    return index + offset.view(-1, *([1] * (index.dim() - 1)))


def gather_points(x: Tensor, index: Tensor) -> Tensor:
    """Rows of a batched tensor: ``out[b, ...] = x[b, index[b, ...]]``.

    Args:
        x: (B, N, C).
        index: (B, ...) long indices into N.

    Returns:
        (B, ..., C).
    """
    b, n, c = x.shape
    rows = x.reshape(b * n, c).index_select(0, flat_index(index, n).reshape(-1))
    return rows.view(*index.shape, c)
