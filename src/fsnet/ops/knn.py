"""k nearest neighbours of every point of a batch of clouds, the point itself excluded."""

from __future__ import annotations

import torch
from torch import Tensor

from fsnet.ops.backend import use_native
from fsnet.ops.native import native_kernel
from fsnet.ops.validation import check_points


def squared_distances(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise squared Euclidean distances by one batched matmul.

    Args:
        a: (B, N, 3) points; centre them first (e.g. on their mean) to keep float32 rounding small.
        b: (B, M, 3) points in the same frame.

    Returns:
        (B, N, M) squared distances in the points' unit squared (may be slightly negative from rounding for
        coincident points).
    """
    aa = (a * a).sum(-1)
    bb = (b * b).sum(-1)
    return torch.baddbmm(aa.unsqueeze(2), a, b.transpose(1, 2), alpha=-2.0).add_(bb.unsqueeze(1))


def knn(points: Tensor, k: int, backend: str = "auto") -> Tensor:
    """Indices of the k nearest neighbours of every point, the point itself excluded.

    Args:
        points: (B, N, 3) any length unit, ideally centred.
        k: number of neighbours, 1 <= k <= N - 1.
        backend: one of :data:`~fsnet.ops.backend.KERNEL_BACKENDS`: ``native`` (one pass per point keeping
            the k best; float32 CPU points; equal distances keep the lower index first), ``torch`` (distance
            matrix by matmul and ``topk``), or ``auto``. Neighbours at equal distance may come in another order.

    Returns:
        (B, N, k) long indices into N, nearest first. Not differentiable (indices).
    """
    check_points(points)
    n = points.shape[1]
    if not 1 <= k <= n - 1:
        raise ValueError(f"knn: expected 1 <= k <= N - 1 = {n - 1}, got k={k}")
    if use_native(backend, points):
        return native_kernel().knn(points.detach().contiguous(), int(k))
    d = squared_distances(points, points)
    # Exclude the point itself explicitly: rounding may leave its distance above a very close neighbour's.
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    return d.topk(k, dim=2, largest=False, sorted=True).indices
