"""FS-Net's 3DGC encoder and the neighbour graphs of one forward pass (:class:`Topology`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.models.components.gcn3d.graph_conv import GraphConv
from fsnet.models.components.gcn3d.graph_pool import GraphPool
from fsnet.models.components.gcn3d.point_features import PointFeatures
from fsnet.models.components.gcn3d.surface_conv import SurfaceConv
from fsnet.ops import (
    POOL_SAMPLING_MODES,
    check_backend,
    check_points,
    gather_points,
    knn,
    nearest_index,
    neighbor_directions,
    pool_sample_indices,
    spatial_order,
    use_native,
)


@dataclass
class Topology:
    """Neighbour graphs and resampling of one forward pass (no learnable parts).

    Attributes:
        points: per level (B, N_l, 3), centred on the input's mean.
        neighbors: per level (B, N_l, k_l), nearest first, self excluded.
        directions: per level (B, N_l, k_l, 3) unit vectors.
        keep: per pooling step (B, N_{l+1}) indices into level l.
        up_index: per level (B, N_0) nearest level-l point of each input point (None for level 0).
        orders: per level (B, N_l) spatially coherent processing order of the torch formulation of
            :func:`~fsnet.ops.support_max` (speed only; None where the native kernel runs, which needs none).
    """

    points: list[Tensor]
    neighbors: list[Tensor]
    directions: list[Tensor]
    keep: list[Tensor]
    up_index: list[Tensor | None]
    orders: list[Tensor | None]


class GCN3DEncoder(nn.Module):
    """FS-Net's 3DGC encoder: surface conv w0 -> conv w1 -> pool -> conv w2 -> conv w3 -> pool -> conv w4.

    Args:
        widths: output channels of the 5 layers (paper: 128, 128, 256, 256, 512).
        supports: support directions per kernel (paper: 7).
        neighbors: k of the neighbour graph (paper: 10); after pooling ``min(k, N_l // 8)``.
        pool_rate: keep ``N // pool_rate`` points at each pooling (paper: 4).
        pool_neighbors: the pooling max runs over this many nearest neighbours (paper: 4).
        train_sampling: pooling point choice in training mode, one of :data:`~fsnet.ops.sampling.POOL_SAMPLING_MODES`
            (default ``random`` as the reference; ``fps`` then starts at a random point).
        eval_sampling: pooling point choice in eval mode: ``stride`` (default) or ``fps``; both deterministic.
        final_bn_relu: BatchNorm + ReLU after the last graph conv too (the reference leaves it raw).
        chunk_elems, backend: see :func:`~fsnet.ops.support_max` (speed only).
    """

    def __init__(
        self,
        widths: tuple[int, ...] | list[int] = (128, 128, 256, 256, 512),
        supports: int = 7,
        neighbors: int = 10,
        pool_rate: int = 4,
        pool_neighbors: int = 4,
        train_sampling: str = "random",
        eval_sampling: str = "stride",
        final_bn_relu: bool = True,
        chunk_elems: int | None = None,
        backend: str = "auto",
    ):
        super().__init__()
        widths = tuple(int(w) for w in widths)
        check_backend(backend)  # at construction, not at the first forward
        if len(widths) != 5 or min(widths) < 1:
            raise ValueError(f"GCN3DEncoder: expected 5 positive widths, got {widths}")
        if train_sampling not in POOL_SAMPLING_MODES:
            raise ValueError(f"train_sampling: expected one of {POOL_SAMPLING_MODES}, got {train_sampling!r}")
        if eval_sampling not in ("stride", "fps"):
            raise ValueError(
                f"eval_sampling: expected 'stride' or 'fps' (deterministic), got {eval_sampling!r}"
            )
        if neighbors < 1 or supports < 1 or pool_rate < 2:
            raise ValueError(
                f"GCN3DEncoder: bad neighbors={neighbors}, supports={supports}, pool_rate={pool_rate}"
            )
        self.widths, self.neighbors, self.pool_rate = widths, neighbors, pool_rate
        self.train_sampling, self.eval_sampling = train_sampling, eval_sampling
        self.final_bn_relu, self.backend = final_bn_relu, backend
        self.levels = [0, 0, 1, 1, 2]
        self.surface = SurfaceConv(widths[0], supports, chunk_elems, backend)
        self.convs = nn.ModuleList(
            [GraphConv(widths[i - 1], widths[i], supports, chunk_elems, backend) for i in range(1, 5)]
        )
        self.norms = nn.ModuleList([nn.BatchNorm1d(w) for w in widths[1:4]])
        if final_bn_relu:
            self.norms.append(nn.BatchNorm1d(widths[4]))
        self.pool = GraphPool(pool_rate, pool_neighbors)

    @property
    def channels(self) -> int:
        return sum(self.widths)

    def min_points(self) -> int:
        """Fewest input points the pooling and neighbour graphs allow."""
        return max(self.pool_rate**2 * 2, self.neighbors + 1, self.pool.neighbors + 1)

    def _conv_k(self, n: int, lvl: int) -> int:
        """k of the convolutions at a level of n points: k, then min(k, n // 8) after pooling."""
        k = self.neighbors if lvl == 0 else max(1, min(self.neighbors, n // 8))
        return min(k, n - 1)

    def topology(self, points: Tensor, generator: torch.Generator | None = None) -> Topology:
        """Neighbour graphs, pooled points and upsampling indices for ``points`` (B, N, 3) metres.

        Points are centred on their mean first: the layers are shift invariant, and centring keeps the
        float32 rounding of the matmul-based distances far below the point spacing. The pooling choice
        follows ``self.training`` (random parts draw from ``generator``, the global RNG when None).
        """
        check_points(points)
        if points.shape[1] < self.min_points():
            raise ValueError(
                f"GCN3DEncoder: expected at least {self.min_points()} points, got {points.shape[1]}"
            )
        pts = [points.detach() - points.detach().mean(dim=1, keepdim=True)]
        neighbors, directions, keep = [], [], []
        mode = self.train_sampling if self.training else self.eval_sampling
        for lvl in range(3):
            if lvl > 0:
                idx = pool_sample_indices(
                    pts[-1], pts[-1].shape[1] // self.pool_rate, mode, generator, random_start=self.training
                )
                keep.append(idx)
                pts.append(gather_points(pts[-1], idx))
            n = pts[lvl].shape[1]
            k = self._conv_k(n, lvl)
            if lvl < 2:  # the pooling after this level reuses the (sorted) neighbour list
                k = min(max(k, self.pool.neighbors), n - 1)
            nbr = knn(pts[lvl], k, self.backend)
            neighbors.append(nbr)
            directions.append(neighbor_directions(pts[lvl], nbr))
        up = [None] + [nearest_index(pts[0], pts[lvl], self.backend) for lvl in (1, 2)]
        native = use_native(self.backend, points)  # else support_max runs in torch ops, in these orders
        orders = [None if native else spatial_order(p) for p in pts]
        return Topology(pts, neighbors, directions, keep, up, orders)

    def conv_graph(self, topo: Topology, lvl: int) -> tuple[Tensor, Tensor]:
        """(directions, neighbors) of a level for the convolutions (the pool may have asked for more)."""
        k = self._conv_k(topo.points[lvl].shape[1], lvl)
        return topo.directions[lvl][:, :, :k], topo.neighbors[lvl][:, :, :k]

    @staticmethod
    def _bn_relu(bn: nn.BatchNorm1d, x: Tensor) -> Tensor:
        b, n, c = x.shape
        return F.relu(bn(x.reshape(b * n, c)), inplace=True).view(b, n, c)

    def forward(self, points: Tensor, generator: torch.Generator | None = None) -> PointFeatures:
        """Encode ``points`` (B, N, 3) metres (any frame: the layers are shift and scale invariant).

        Args:
            points: (B, N, 3).
            generator: random source of the training-mode pooling choice (global RNG when None).

        Returns:
            :class:`PointFeatures` with 5 layers at levels 0, 0, 1, 1, 2.
        """
        topo = self.topology(points, generator)
        return self.encode(topo)

    def encode(self, topo: Topology) -> PointFeatures:
        """The learnable part of :meth:`forward`, on a precomputed :class:`Topology`."""
        d0, n0 = self.conv_graph(topo, 0)
        d1, n1 = self.conv_graph(topo, 1)
        d2, n2 = self.conv_graph(topo, 2)
        o0, o1, o2 = topo.orders
        f0 = self.surface(d0, n0, o0)
        f1 = self._bn_relu(self.norms[0], self.convs[0](d0, n0, f0, o0))
        p1 = self.pool(f1, topo.neighbors[0], topo.keep[0])
        f2 = self._bn_relu(self.norms[1], self.convs[1](d1, n1, p1, o1))
        f3 = self._bn_relu(self.norms[2], self.convs[2](d1, n1, f2, o1))
        f4 = self.convs[3](d2, n2, self.pool(f3, topo.neighbors[1], topo.keep[1]), o2)
        if self.final_bn_relu:
            f4 = self._bn_relu(self.norms[3], f4)
        return PointFeatures(
            features=[f0, f1, f2, f3, f4],
            levels=list(self.levels),
            points=topo.points,
            up_index=topo.up_index,
            global_feature=f4.amax(dim=1),
            backend=self.backend,
        )
