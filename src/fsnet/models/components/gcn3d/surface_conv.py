"""3DGC surface convolution: the first layer, on the neighbour directions alone (no feature input)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from fsnet.ops import support_max, unit_vectors


class SurfaceConv(nn.Module):
    """3DGC surface convolution: no feature input, output >= 0.

    Args:
        kernels: K, output channels.
        supports: S, support directions per kernel.
        chunk_elems, backend: see :func:`~fsnet.ops.support_max`.
    """

    def __init__(self, kernels: int, supports: int, chunk_elems: int | None = None, backend: str = "auto"):
        super().__init__()
        self.kernels, self.supports, self.chunk_elems, self.backend = kernels, supports, chunk_elems, backend
        self.directions = nn.Parameter(torch.empty(3, supports * kernels))
        bound = 1.0 / math.sqrt(supports * kernels)
        nn.init.uniform_(self.directions, -bound, bound)

    def unit_directions(self) -> Tensor:
        """(3, S*K) support directions normalised to unit length."""
        return unit_vectors(self.directions, dim=0)

    def forward(self, directions: Tensor, neighbors: Tensor, order: Tensor | None = None) -> Tensor:
        """Args: directions (B, N, k, 3) unit; neighbors (B, N, k); order: see :func:`~fsnet.ops.support_max`.

        Returns:
            (B, N, K) >= 0.
        """
        return support_max(
            directions, self.unit_directions(), neighbors, self.supports, None, order, self.chunk_elems,
            self.backend,
        )  # fmt: skip
