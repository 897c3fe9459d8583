"""The nearest reference point of every query point (for nearest upsampling)."""

from __future__ import annotations

from torch import Tensor

from fsnet.ops.backend import use_native
from fsnet.ops.knn import squared_distances
from fsnet.ops.native import native_kernel


def nearest_index(query: Tensor, reference: Tensor, backend: str = "auto") -> Tensor:
    """Index of the nearest reference point of every query point.

    Args:
        query: (B, N, 3) any length unit.
        reference: (B, M, 3), same frame.
        backend: as :func:`~fsnet.ops.knn`'s: ``native`` (exact differences, one pass per query point;
            float32 CPU), ``torch`` (distance matrix by matmul and ``argmin``) or ``auto``. Equal distances give
            the lower index.

    Returns:
        (B, N) long indices into M. Not differentiable (indices).
    """
    if use_native(backend, query, reference):
        return native_kernel().nearest(query.detach().contiguous(), reference.detach().contiguous())
    return squared_distances(query, reference).argmin(dim=2)
