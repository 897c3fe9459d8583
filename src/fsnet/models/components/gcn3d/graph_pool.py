"""3DGC pooling: the max of features over the nearest neighbours at the points a pooling step keeps."""

from __future__ import annotations

from torch import Tensor, nn

from fsnet.ops import gather_points


class GraphPool(nn.Module):
    """3DGC pooling: max of features over the ``neighbors`` nearest points (self excluded, as the reference's
    neighbour search), then keep the sampled points.

    Args:
        rate: keep ``N // rate`` points.
        neighbors: how many nearest neighbours the max runs over.
    """

    def __init__(self, rate: int = 4, neighbors: int = 4):
        super().__init__()
        if rate < 1 or neighbors < 1:
            raise ValueError(f"GraphPool: expected rate >= 1 and neighbors >= 1, got {rate}, {neighbors}")
        self.rate, self.neighbors = rate, neighbors

    def forward(self, features: Tensor, neighbors: Tensor, keep: Tensor) -> Tensor:
        """Args: features (B, N, C); neighbors (B, N, >= self.neighbors) nearest first; keep (B, M).

        Returns:
            (B, M, C) pooled features of the kept points (the max is only evaluated where it is kept).
        """
        if neighbors.shape[-1] < self.neighbors:
            raise ValueError(f"GraphPool: need {self.neighbors} neighbours, got {neighbors.shape[-1]}")
        kept_nbr = gather_points(neighbors[..., : self.neighbors], keep)  # (B, M, n)
        return gather_points(features, kept_nbr).amax(dim=2)
