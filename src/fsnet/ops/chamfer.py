"""Batched Chamfer distance in pure torch, with per-point weights for variable valid counts.

``L(X, Y) = sum_i w_i min_{j valid} |x_i - y_j|^2 + sum_j v_j min_{i valid} |x_i - y_j|^2``, as FS-Net's
reconstruction loss (paper: plain sums over the points); ``reduction='mean'`` divides each term by its
weight sum instead. A point is valid (may be a nearest neighbour) when its weight is positive.

The nearest neighbours are found with one matmul-based distance matrix without autograd; the distances
of the chosen pairs are then recomputed from the coordinate differences, so values are not hit by the
cancellation of ``|x|^2 + |y|^2 - 2 x.y`` and gradients are exact (``2 (x_i - y_j*)``).
"""

from __future__ import annotations

import torch
from torch import Tensor

REDUCTIONS = ("mean", "sum")


def _check(x: Tensor, name: str) -> None:
    if x.dim() != 3 or not x.is_floating_point():
        raise ValueError(f"{name}: expected a float tensor (B, N, D), got {tuple(x.shape)} {x.dtype}")


def _weights(w: Tensor | None, x: Tensor, name: str) -> Tensor:
    if w is None:
        return torch.ones(x.shape[:2], dtype=x.dtype, device=x.device)
    if w.shape != x.shape[:2]:
        raise ValueError(f"{name}: expected shape {tuple(x.shape[:2])}, got {tuple(w.shape)}")
    w = w.to(x.dtype)
    if (w < 0).any():
        raise ValueError(f"{name}: expected non-negative weights")
    return w


def nearest_neighbors(x: Tensor, y: Tensor, y_valid: Tensor | None = None) -> Tensor:
    """Index of the nearest valid point of y for every point of x (no gradient).

    Args:
        x: (B, N, D).
        y: (B, M, D).
        y_valid: optional (B, M) bool; invalid points are never chosen.

    Returns:
        (B, N) long indices into M (0 where a row of y has no valid point).
    """
    with torch.no_grad():
        # Centre both sets on y's mean: keeps the float32 rounding of the expansion small.
        c = y.mean(dim=1, keepdim=True)
        xc, yc = x - c, y - c
        d = torch.baddbmm((yc * yc).sum(-1).unsqueeze(1), xc, yc.transpose(1, 2), alpha=-2.0)
        if y_valid is not None:
            d = d.masked_fill(~y_valid.unsqueeze(1), float("inf"))
        return d.argmin(dim=2)


def _directed(x: Tensor, y: Tensor, w: Tensor, v: Tensor) -> Tensor:
    """Per batch sum_i w_i min_{j: v_j > 0} |x_i - y_j|^2, 0 where y has no valid point. (B,)"""
    valid = v > 0
    idx = nearest_neighbors(x, y, valid)
    nearest = torch.gather(y, 1, idx.unsqueeze(-1).expand(-1, -1, y.shape[-1]))
    d = ((x - nearest) ** 2).sum(-1)
    return (w * d).sum(dim=1) * valid.any(dim=1).to(x.dtype)


def chamfer_distance(
    x: Tensor,
    y: Tensor,
    x_weights: Tensor | None = None,
    y_weights: Tensor | None = None,
    reduction: str = "mean",
) -> Tensor:
    """Symmetric squared Chamfer distance per batch element.

    Args:
        x: (B, N, D) e.g. reconstructed points, metres.
        y: (B, M, D) e.g. observed object points minus T, metres.
        x_weights: optional (B, N) non-negative weights (bool masks allowed); weight 0 removes a point
            from both terms (it is neither summed nor anyone's nearest neighbour).
        y_weights: optional (B, M), likewise.
        reduction: ``mean`` (each term divided by its weight sum) or ``sum`` (the paper's formula).

    Returns:
        (B,) distances in squared units; a term whose set has no valid point contributes 0.
    """
    _check(x, "x")
    _check(y, "y")
    if x.shape[0] != y.shape[0] or x.shape[2] != y.shape[2]:
        raise ValueError(
            f"chamfer_distance: expected matching batch and point dims, got {tuple(x.shape)}, "
            f"{tuple(y.shape)}"
        )
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction: expected one of {REDUCTIONS}, got {reduction!r}")
    w = _weights(x_weights, x, "x_weights")
    v = _weights(y_weights, y, "y_weights")
    xy = _directed(x, y, w, v)
    yx = _directed(y, x, v, w)
    if reduction == "mean":
        xy = xy / w.sum(dim=1).clamp_min(torch.finfo(x.dtype).tiny)
        yx = yx / v.sum(dim=1).clamp_min(torch.finfo(x.dtype).tiny)
    return xy + yx
