"""3DGC graph convolution: a centre feature plus the neighbour max of S support features per channel."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.ops import support_max, unit_vectors


class GraphConv(nn.Module):
    """3DGC graph convolution (BatchNorm and ReLU are applied by the caller).

    Args:
        in_channels: C_in.
        out_channels: C_out.
        supports: S.
        chunk_elems, backend: see :func:`~fsnet.ops.support_max`.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        supports: int,
        chunk_elems: int | None = None,
        backend: str = "auto",
    ):
        super().__init__()
        self.in_channels, self.out_channels, self.supports = in_channels, out_channels, supports
        self.chunk_elems, self.backend = chunk_elems, backend
        # One linear map: rows [0, C_out) give the centre feature, rows C_out + s*C_out + c support s.
        self.weight = nn.Parameter(torch.empty((supports + 1) * out_channels, in_channels))
        self.bias = nn.Parameter(torch.empty((supports + 1) * out_channels))
        self.directions = nn.Parameter(torch.empty(3, supports * out_channels))
        bound = 1.0 / math.sqrt(out_channels * (supports + 1))
        for p in (self.weight, self.bias):
            nn.init.uniform_(p, -bound, bound)
        nn.init.uniform_(
            self.directions,
            -1.0 / math.sqrt(supports * out_channels),
            1.0 / math.sqrt(supports * out_channels),
        )

    def unit_directions(self) -> Tensor:
        """(3, S*C_out) support directions normalised to unit length."""
        return unit_vectors(self.directions, dim=0)

    def forward(
        self, directions: Tensor, neighbors: Tensor, features: Tensor, order: Tensor | None = None
    ) -> Tensor:
        """Args: directions (B, N, k, 3) unit; neighbors (B, N, k); features (B, N, C_in); order: see
        :func:`~fsnet.ops.support_max`.

        Returns:
            (B, N, C_out) before BatchNorm/ReLU.
        """
        if features.dim() != 3 or features.shape[-1] != self.in_channels:
            raise ValueError(
                f"GraphConv: expected features (B, N, {self.in_channels}), got {tuple(features.shape)}"
            )
        c = self.out_channels
        # Two matmuls on row blocks of the one weight: both outputs come out contiguous. support_max adds the
        # centre term (the native kernel on the fly).
        centre = F.linear(features, self.weight[:c], self.bias[:c])
        support = F.linear(features, self.weight[c:], self.bias[c:])
        return support_max(
            directions, self.unit_directions(), neighbors, self.supports, support, order, self.chunk_elems,
            self.backend, centre=centre,
        )  # fmt: skip
