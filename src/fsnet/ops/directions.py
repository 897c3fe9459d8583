"""Unit vectors, and the unit directions from each point to its neighbours (the 3DGC layers' input)."""

from __future__ import annotations

from torch import Tensor

from fsnet.ops.gather import gather_points


def unit_vectors(x: Tensor, dim: int = -1, eps: float = 1e-12) -> Tensor:
    """``x / max(|x|, eps)`` along ``dim`` (as ``F.normalize``, several times faster along a short dim).

    Args:
        x: any shape, any length unit.
        dim: the vectors' dimension.
        eps: smallest norm divided by (a zero vector stays zero).

    Returns:
        ``x``'s shape, unitless.
    """
    return x * (x * x).sum(dim, keepdim=True).clamp_min(eps * eps).rsqrt()


def neighbor_directions(points: Tensor, neighbors: Tensor) -> Tensor:
    """Unit vectors from each point to its neighbours (zero vector for a coincident neighbour).

    Args:
        points: (B, N, 3) any length unit.
        neighbors: (B, N, k) indices into N.

    Returns:
        (B, N, k, 3) unit vectors, no gradient w.r.t. ``points``.
    """
    points = points.detach()
    return unit_vectors(gather_points(points, neighbors) - points.unsqueeze(2))
