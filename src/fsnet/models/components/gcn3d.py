"""3D graph convolution (3DGC, Lin et al. 2020) as FS-Net uses it, written for speed on CPU.

Building blocks:

- :func:`knn` (k nearest neighbours, the point itself excluded) and :func:`neighbor_directions`
  (unit vectors from a point to its neighbours), :func:`nearest_index` (for nearest upsampling),
  :func:`pool_sample_indices` (which points a pooling layer keeps).
- :class:`SurfaceConv`: per point and kernel, the sum over supports of the max over neighbours of
  ``ReLU(cos(direction, support))``.
- :class:`GraphConv`: one linear map gives a centre feature and S support features; output
  ``centre_i + sum_s max_j ReLU(cos(d_ij, k_s)) * support_{j,s}``. Every output channel has its own S
  support directions (as in the reference implementation).
- :class:`GraphPool`: max of features over the nearest neighbours, then keep ``N / rate`` points.
- :class:`GCN3DEncoder`: surface conv -> conv -> pool -> conv -> conv -> pool -> conv, returning a
  :class:`PointFeatures` (features at their own resolution plus the nearest-upsampling indices).

Speed. The neighbour max of a graph conv touches ``k * S * C`` values per point, which the
straightforward formulation materialises as (B, N, k, S*C) tensors (about 1.2 GB per tensor for the first
layer at batch 32 x 1028 points) and keeps several of them for autograd. :func:`support_max` never does:
on CPU it runs a fused kernel (:mod:`fsnet.ops.support_max`: one running max of S*C
values per point, vectorised, multi-threaded; the backward pass uses the saved arg-max neighbours); elsewhere,
or where the kernel cannot be built, it computes the same numbers in torch ops on cache-sized chunks of
points, visited along a Z-order curve (:func:`spatial_order`) so that the feature rows a chunk gathers are
few and cached, with preallocated buffers and in-place ops, inside a custom autograd function that stores
nothing but its inputs and recomputes each chunk in the backward pass (one-hot of the maxima from float
ops; exactly tied maxima, e.g. from duplicated points, share the gradient). Only the gradient w.r.t. the
point coordinates is not propagated: points are data, and the neighbour graph is not differentiable
anyway. The heads' first layers use :meth:`PointFeatures.project` (nearest upsampling commutes with a
linear map, so each resolution is projected on its own points).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.ops import (
    POOL_SAMPLING_MODES,
    check_backend,
    check_points,
    flat_index,
    gather_points,
    gather_sum_,
    knn,
    nearest_index,
    neighbor_directions,
    pool_sample_indices,
    spatial_order,
    support_max,
    unit_vectors,
    use_native,
)

# ---------------------------------------------------------------------------------------------- layers


class SurfaceConv(nn.Module):
    """3DGC surface convolution: no feature input, output >= 0.

    Args:
        kernels: K, output channels.
        supports: S, support directions per kernel.
        chunk_elems, backend: see :func:`support_max`.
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
        """Args: directions (B, N, k, 3) unit; neighbors (B, N, k); order: see :func:`support_max`.

        Returns:
            (B, N, K) >= 0.
        """
        return support_max(
            directions, self.unit_directions(), neighbors, self.supports, None, order, self.chunk_elems,
            self.backend,
        )  # fmt: skip


class GraphConv(nn.Module):
    """3DGC graph convolution (BatchNorm and ReLU are applied by the caller).

    Args:
        in_channels: C_in.
        out_channels: C_out.
        supports: S.
        chunk_elems, backend: see :func:`support_max`.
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
        :func:`support_max`.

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


# -------------------------------------------------------------------------------------------- encoder


def _stacked_projections(tabled: list, weight: Tensor, bias: Tensor | None) -> Tensor:
    """One table of rows ``x @ weight[:, cols]^T`` for every (x (B, N_l, C_l), first column, _) in ``tabled``,
    then the ``bias`` rows (B, C_out) if given: (sum of B * N_l [+ B], C_out).

    Without autograd the matmuls write into the table directly; with it they are concatenated (``out=``
    does not record gradients), which costs one more pass over the table.
    """
    blocks = [(x.reshape(-1, x.shape[-1]), weight[:, col : col + x.shape[-1]].t()) for x, col, _ in tabled]
    tail = [] if bias is None else [bias]
    needs_grad = weight.requires_grad or (bias is not None and bias.requires_grad)
    if torch.is_grad_enabled() and (needs_grad or any(x.requires_grad for x, _ in blocks)):
        return torch.cat([x @ w_t for x, w_t in blocks] + tail)
    rows = sum(x.shape[0] for x, _ in blocks) + sum(t.shape[0] for t in tail)
    table = weight.new_empty(rows, weight.shape[0])
    start = 0
    for x, w_t in blocks:
        torch.mm(x, w_t, out=table[start : start + x.shape[0]])
        start += x.shape[0]
    if tail:
        table[start:].copy_(bias)
    return table


@dataclass
class PointFeatures:
    """Per-layer features at their own resolution, plus what nearest upsampling needs.

    Attributes:
        features: per layer, (B, N_l, C_l) at the resolution of its level.
        levels: level of each layer (0 = the input points); layers of one level are adjacent.
        points: per level, (B, N_l, 3) (centred input frame).
        up_index: per level, (B, N_0) index of the nearest level-l point of every input point
            (None for level 0).
        global_feature: (B, C_last), max over points of the last layer.
        backend: how :meth:`project` gathers (one of :data:`KERNEL_BACKENDS`; speed only).
    """

    features: list[Tensor]
    levels: list[int]
    points: list[Tensor]
    up_index: list[Tensor | None]
    global_feature: Tensor
    backend: str = "auto"
    _concat: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def channels(self) -> int:
        """Width of the concatenated per-point feature."""
        return sum(f.shape[-1] for f in self.features)

    def _level_to_input(self, level: int, index: Tensor | None) -> Tensor | None:
        up = self.up_index[level]
        if up is None:
            return index
        return up if index is None else up.gather(1, index)

    def dense(self, index: Tensor | None = None) -> Tensor:
        """Straightforward per-point feature: every layer upsampled to the input points and concatenated.

        Args:
            index: optional (B, M) indices into the input points.

        Returns:
            (B, M or N_0, channels).
        """
        parts = []
        for f, lvl in zip(self.features, self.levels, strict=True):
            idx = self._level_to_input(lvl, index)
            parts.append(f if idx is None else gather_points(f, idx))
        return torch.cat(parts, dim=-1)

    def project(
        self,
        weights: Tensor | Sequence[Tensor],
        index: Tensor | None = None,
        biases: Tensor | Sequence[Tensor | None] | None = None,
        relu: bool = False,
        extra: Sequence[Sequence[tuple[Tensor, Tensor]]] | None = None,
    ) -> Tensor | list[Tensor]:
        """``dense(index) @ weight^T + bias`` computed per resolution: W . upsample(f) = upsample(W . f).

        Each encoder level's block of columns is applied on that level's points and gathered afterwards
        (all gathered terms and the bias in one ``embedding_bag`` sum); where ``index`` selects fewer
        points than a level has, that level is gathered first and projected afterwards. Several linear maps
        on the same points share the concatenation and index work. Without autograd and with the native
        kernels, the gathered sum and the ReLU are one pass over the output that the matmuls wrote
        (:func:`~fsnet.ops.gather_sum_`).

        Args:
            weights: (C_out, channels), or a sequence of such matrices (C_out may differ).
            index: optional (B, M) indices into the input points.
            biases: per weight, optional (B, C_out) per-object bias (e.g. the layer's bias plus its
                one-hot block times the one-hot).
            relu: apply ReLU to the result.
            extra: per weight, further per-point terms ``x @ w^T`` added before the ReLU, as
                (x (B, M or N_0, E), w (C_out, E)) pairs (e.g. the rotation decoders' coordinates input).

        Returns:
            (B, M or N_0, C_out), or a list of those when ``weights`` is a sequence.
        """
        single = isinstance(weights, Tensor)
        weights = [weights] if single else list(weights)
        if biases is None or isinstance(biases, Tensor):
            biases = [biases] * len(weights)
        extra = [[] for _ in weights] if extra is None else [list(terms) for terms in extra]
        for w in weights:
            if w.dim() != 2 or w.shape[1] != self.channels:
                raise ValueError(f"project: expected weight (C_out, {self.channels}), got {tuple(w.shape)}")
        b = self.features[0].shape[0]
        # Group the layers by level: (input, first column, index into the input points or None).
        groups, i = [], 0
        while i < len(self.features):
            j = i
            while j < len(self.features) and self.levels[j] == self.levels[i]:
                j += 1
            key = (i, j, torch.is_grad_enabled())  # a concatenation made without autograd has no graph
            if key not in self._concat:  # shared by the heads that project the same features
                self._concat[key] = self.features[i] if j == i + 1 else torch.cat(self.features[i:j], dim=-1)
            x = self._concat[key]
            col = sum(f.shape[-1] for f in self.features[:i])
            groups.append((x, col, self._level_to_input(self.levels[i], index)))
            i = j
        m = index.shape[1] if index is not None else self.up_index_size()
        direct = [g for g in groups if g[2] is None or g[2].shape[1] < g[0].shape[1]]
        tabled = [g for g in groups if not (g[2] is None or g[2].shape[1] < g[0].shape[1])]
        direct_rows = [x if idx is None else gather_points(x, idx) for x, _, idx in direct]
        bag, offset = [], 0
        for x, _, idx in tabled:
            bag.append(flat_index(idx, x.shape[1]).reshape(-1) + offset)
            offset += x.shape[0] * x.shape[1]
        bias_rows = (torch.arange(b, device=self.features[0].device) + offset).repeat_interleave(m)
        outs = []
        for w, bias, terms in zip(weights, biases, extra, strict=True):
            cols = list(bag)
            if bias is not None and tabled:
                cols.append(bias_rows)
            table = _stacked_projections(tabled, w, bias) if tabled else None
            direct_terms = [
                (rows.reshape(-1, x.shape[-1]), w[:, col : col + x.shape[-1]].t())
                for (x, col, _), rows in zip(direct, direct_rows, strict=True)
            ] + [(x.reshape(-1, x.shape[-1]), w_x.t()) for x, w_x in terms]
            inputs = [w, bias, table, *(x for term in direct_terms for x in term)]
            needs_grad = torch.is_grad_enabled() and any(x is not None and x.requires_grad for x in inputs)
            fused = bool(tabled and direct_terms) and not needs_grad and use_native(self.backend, table, w)
            out = None
            if tabled and not fused:
                # The gathered sum (with the bias) first; the direct levels' matmuls then accumulate into it
                # (addmm_: the GEMM adds to its output), which saves a pass over the (B * M, C_out) result.
                out = F.embedding_bag(torch.stack(cols, dim=1), table, mode="sum")
            elif not tabled and bias is not None:
                out = bias.repeat_interleave(m, dim=0)
            for rows, w_t in direct_terms:
                out = rows @ w_t if out is None else out.addmm_(rows, w_t)
            if fused:  # the matmuls wrote out; the gathered rows and the ReLU in one pass over it
                gather_sum_(out, table, torch.stack(cols, dim=1), relu)
            elif relu:
                out = F.relu(out, inplace=not needs_grad)
            outs.append(out.view(b, m, -1))
        return outs[0] if single else outs

    def up_index_size(self) -> int:
        """N_0, the number of input points."""
        for f, lvl in zip(self.features, self.levels, strict=True):
            if lvl == 0:
                return f.shape[1]
        return self.up_index[1].shape[1]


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
            :func:`support_max` (speed only; None where the native kernel runs, which needs none).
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
        train_sampling: pooling point choice in training mode, one of :data:`POOL_SAMPLING_MODES`
            (default ``random`` as the reference; ``fps`` then starts at a random point).
        eval_sampling: pooling point choice in eval mode: ``stride`` (default) or ``fps``; both deterministic.
        final_bn_relu: BatchNorm + ReLU after the last graph conv too (the reference leaves it raw).
        chunk_elems, backend: see :func:`support_max` (speed only).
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
