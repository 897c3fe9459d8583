"""Checks of the point tensors the ops take at their public entry points."""

from __future__ import annotations

from torch import Tensor


def check_points(points: Tensor, name: str = "points") -> None:
    """ValueError unless ``points`` is a floating point (B, N, 3) tensor; ``name`` goes into the message."""
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (B, N, 3), got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise ValueError(f"{name}: expected a floating point tensor, got {points.dtype}")
