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
on CPU it runs a fused kernel (:mod:`fsnet.models.components.gcn3d_native`: one running max of S*C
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
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.models.components.gcn3d_native import (
    NativeSupportMax,
    native_applicable,
    native_gather_sum_,
    native_kernel,
    native_kernel_error,
    native_knn,
    native_nearest,
)

POOL_SAMPLING_MODES = ("random", "fps", "stride")
"""How a pooling layer chooses the points it keeps: ``random`` (a uniformly random subset per batch element,
as the reference; needs training mode), ``fps`` (farthest-point sampling; in eval mode it starts at the point
farthest from the centroid, which makes it independent of the point order; in training mode at a random
point), ``stride`` (every ``N // m``-th point in input order; free, deterministic, and a uniformly random
subset whenever the input points come in random order)."""

KERNEL_BACKENDS = ("auto", "native", "torch")
"""How :func:`support_max`, :func:`knn` and :func:`nearest_index` compute: ``native`` (the fused CPU kernels of
:mod:`fsnet.models.components.gcn3d_native`, float32 CPU tensors only), ``torch`` (chunked torch ops,
any device), ``auto`` (native where it applies and builds, else torch). All give the same numbers."""

DEFAULT_CHUNK_ELEMS = 1 << 17
"""Values of the (points, k, S*C) neighbour tensor that :func:`support_max` processes at a time (512 KiB of
float32: the few buffers of a chunk stay in the L2 cache of the CPUs this was tuned on; smaller chunks lose
to the per-op overhead, larger ones to cache misses)."""


# ----------------------------------------------------------------------------------------------- geometry


def _check_points(points: Tensor, name: str = "points") -> None:
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (B, N, 3), got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise ValueError(f"{name}: expected a floating point tensor, got {points.dtype}")


def squared_distances(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise squared Euclidean distances by one batched matmul.

    Args:
        a: (B, N, 3) points; centre them first (e.g. on their mean) to keep float32 rounding small.
        b: (B, M, 3) points in the same frame.

    Returns:
        (B, N, M) squared distances (may be slightly negative from rounding for coincident points).
    """
    aa = (a * a).sum(-1)
    bb = (b * b).sum(-1)
    return torch.baddbmm(aa.unsqueeze(2), a, b.transpose(1, 2), alpha=-2.0).add_(bb.unsqueeze(1))


def knn(points: Tensor, k: int, backend: str = "auto") -> Tensor:
    """Indices of the k nearest neighbours of every point, the point itself excluded.

    Args:
        points: (B, N, 3) any length unit, ideally centred.
        k: number of neighbours, 1 <= k <= N - 1.
        backend: as :func:`support_max`'s: ``native`` (one pass per point keeping the k best; equal
            distances keep the lower index first), ``torch`` (distance matrix by matmul and ``topk``), or
            ``auto``. Neighbours at equal distance may come in another order.

    Returns:
        (B, N, k) long indices into N, nearest first.
    """
    _check_points(points)
    n = points.shape[1]
    if not 1 <= k <= n - 1:
        raise ValueError(f"knn: expected 1 <= k <= N - 1 = {n - 1}, got k={k}")
    if _use_native(backend, points):
        return native_knn(points, k)
    d = squared_distances(points, points)
    # Exclude the point itself explicitly: rounding may leave its distance above a very close neighbour's.
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    return d.topk(k, dim=2, largest=False, sorted=True).indices


def _flat_index(index: Tensor, n: int) -> Tensor:
    """(B, ...) indices into N -> indices into the flattened (B * N) rows."""
    offset = torch.arange(index.shape[0], device=index.device) * n
    return index + offset.view(-1, *([1] * (index.dim() - 1)))


def gather_points(x: Tensor, index: Tensor) -> Tensor:
    """Rows of a batched tensor: ``out[b, ...] = x[b, index[b, ...]]``.

    Args:
        x: (B, N, C).
        index: (B, ...) long indices into N.

    Returns:
        (B, ..., C).
    """
    b, n, c = x.shape
    rows = x.reshape(b * n, c).index_select(0, _flat_index(index, n).reshape(-1))
    return rows.view(*index.shape, c)


def unit_vectors(x: Tensor, dim: int = -1, eps: float = 1e-12) -> Tensor:
    """``x / max(|x|, eps)`` along ``dim`` (as ``F.normalize``, several times faster along a short dim)."""
    return x * (x * x).sum(dim, keepdim=True).clamp_min(eps * eps).rsqrt()


def neighbor_directions(points: Tensor, neighbors: Tensor) -> Tensor:
    """Unit vectors from each point to its neighbours (zero vector for a coincident neighbour).

    Args:
        points: (B, N, 3).
        neighbors: (B, N, k) indices into N.

    Returns:
        (B, N, k, 3) unit vectors, no gradient w.r.t. ``points``.
    """
    points = points.detach()
    return unit_vectors(gather_points(points, neighbors) - points.unsqueeze(2))


def nearest_index(query: Tensor, reference: Tensor, backend: str = "auto") -> Tensor:
    """Index of the nearest reference point of every query point (for nearest upsampling).

    Args:
        query: (B, N, 3).
        reference: (B, M, 3), same frame.
        backend: as :func:`knn`'s: ``native`` (exact differences, one pass per query point), ``torch``
            (distance matrix by matmul and ``argmin``) or ``auto``. Equal distances give the lower index.

    Returns:
        (B, N) long indices into M.
    """
    if _use_native(backend, query, reference):
        return native_nearest(query, reference)
    return squared_distances(query, reference).argmin(dim=2)


def farthest_point_sample(points: Tensor, m: int, start: Tensor | None = None) -> Tensor:
    """Farthest-point sampling.

    Args:
        points: (B, N, 3).
        m: number of points to keep, 1 <= m <= N.
        start: (B,) index of the first point; default: the point farthest from the centroid, which makes
            the chosen set independent of the input order (up to exact distance ties).

    Returns:
        (B, m) long indices into N, in the order they were chosen.
    """
    b, n, _ = points.shape
    if start is None:
        centred = points - points.mean(dim=1, keepdim=True)
        start = (centred * centred).sum(-1).argmax(dim=1)
    chosen = torch.empty(b, m, dtype=torch.long, device=points.device)
    chosen[:, 0] = start
    min_d = torch.full((b, n), float("inf"), dtype=points.dtype, device=points.device)
    last = start
    for i in range(1, m):
        diff = points - gather_points(points, last.view(b, 1))
        torch.minimum(min_d, (diff * diff).sum(-1), out=min_d)
        last = min_d.argmax(dim=1)
        chosen[:, i] = last
    return chosen


def _spread_bits(x: Tensor) -> Tensor:
    """Insert two zero bits after each of the 10 low bits of x (for 3D Morton codes)."""
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


def spatial_order(points: Tensor) -> Tensor:
    """A permutation that visits the points along a Z-order (Morton) curve, so that consecutive points are
    close in space. Used only to order work; it does not change any result.

    Args:
        points: (B, N, 3).

    Returns:
        (B, N) long permutation per batch element.
    """
    lo = points.amin(dim=1, keepdim=True)
    span = (points.amax(dim=1, keepdim=True) - lo).clamp_min(1e-12)
    q = ((points - lo) / span * 1023.0).long().clamp_(0, 1023)
    code = _spread_bits(q[..., 0]) | (_spread_bits(q[..., 1]) << 1) | (_spread_bits(q[..., 2]) << 2)
    return code.argsort(dim=1)


def pool_sample_indices(
    points: Tensor, m: int, mode: str, generator: torch.Generator | None = None, random_start: bool = False
) -> Tensor:
    """Which points a pooling layer keeps.

    Args:
        points: (B, N, 3).
        m: number of points to keep, 1 <= m <= N.
        mode: one of :data:`POOL_SAMPLING_MODES`.
        generator: random source of ``random`` and of a random ``fps`` start (global RNG when None).
        random_start: ``fps`` only: start at a random point instead of the one farthest from the centroid.

    Returns:
        (B, m) long indices into N.
    """
    b, n, _ = points.shape
    if not 1 <= m <= n:
        raise ValueError(f"pool_sample_indices: expected 1 <= m <= N = {n}, got m={m}")
    if mode == "stride":
        idx = torch.arange(m, device=points.device) * n // m
        return idx.unsqueeze(0).expand(b, m).contiguous()
    if mode == "random":
        keys = torch.rand(b, n, generator=generator, device=points.device)
        return keys.argsort(dim=1)[:, :m]
    if mode == "fps":
        start = torch.randint(0, n, (b,), generator=generator, device=points.device) if random_start else None
        return farthest_point_sample(points, m, start=start)
    raise ValueError(f"pool sampling: expected one of {POOL_SAMPLING_MODES}, got {mode!r}")


# ------------------------------------------------------------------------------------ neighbour max op


@contextmanager
def _single_threaded():
    """Run the enclosed torch ops on one intra-op thread (restored afterwards).

    The chunk loops issue thousands of small ops; split over threads they gain little (about 10 % on two
    cores), and when the cores are shared (data-loader workers, other jobs) every parallel region waits for a
    descheduled thread, which made them up to 10 times slower.
    """
    threads = torch.get_num_threads()
    if threads == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class _SupportMax(torch.autograd.Function):
    """Chunked ``sum_s max_j ReLU(theta_ijs) * f_js`` (or ``sum_s ReLU(max_j theta_ijs)`` without features).

    Inputs are flattened over the batch: rows R = B * N, ``neighbors`` holds global row indices. Each chunk
    works in preallocated buffers (``out=`` and in-place ops) so that no memory is allocated per chunk.
    """

    @staticmethod
    def forward(ctx, dirs, kernel, feats, neighbors, num_supports, chunk_elems):
        r, k, _ = dirs.shape
        sc = kernel.shape[1]
        c = sc // num_supports
        out = dirs.new_empty(r, c)
        step = min(r, max(1, chunk_elems // (k * sc)))
        theta_buf = dirs.new_empty(step * k, sc)
        feat_buf = dirs.new_empty(step * k, sc) if feats is not None else None
        vals_buf = dirs.new_empty(step, sc)
        with _single_threaded():
            for r0 in range(0, r, step):
                p = min(r, r0 + step) - r0
                theta = torch.mm(dirs[r0 : r0 + p].view(p * k, 3), kernel, out=theta_buf[: p * k])
                vals = vals_buf[:p]
                if feats is None:
                    # ReLU is monotonic: max_j ReLU(theta) = ReLU(max_j theta).
                    torch.amax(theta.view(p, k, sc), dim=1, out=vals).clamp_(min=0)
                else:
                    theta.clamp_(min=0)
                    rows = neighbors[r0 : r0 + p].view(-1)
                    fg = torch.index_select(feats, 0, rows, out=feat_buf[: p * k])
                    torch.amax(theta.mul_(fg).view(p, k, sc), dim=1, out=vals)
                torch.sum(vals.view(p, num_supports, c), dim=1, out=out[r0 : r0 + p])
        ctx.save_for_backward(dirs, kernel, feats, neighbors)
        ctx.num_supports = num_supports
        ctx.step = step
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        dirs, kernel, feats, neighbors = ctx.saved_tensors
        s, step = ctx.num_supports, ctx.step
        r, k, _ = dirs.shape
        sc = kernel.shape[1]
        need_kernel = ctx.needs_input_grad[1]
        need_feats = feats is not None and ctx.needs_input_grad[2]
        grad_kernel = torch.zeros_like(kernel) if need_kernel else None
        grad_feats = torch.zeros_like(feats) if need_feats else None
        grad_rep = grad_out.repeat(1, s)  # (R, S*C), support-major columns like the kernel
        theta_buf = dirs.new_empty(step * k, sc)
        feat_buf = dirs.new_empty(step * k, sc) if feats is not None else None
        prod_buf = dirs.new_empty(step * k, sc) if feats is not None else None
        vals_buf = dirs.new_empty(step, 1, sc)
        cnt_buf = dirs.new_empty(step, 1, sc)
        with _single_threaded():
            for r0 in range(0, r, step):
                p = min(r, r0 + step) - r0
                d = dirs[r0 : r0 + p].view(p * k, 3)
                theta = torch.mm(d, kernel, out=theta_buf[: p * k])
                vals, cnt = vals_buf[:p], cnt_buf[:p]
                g = grad_rep[r0 : r0 + p].view(p, 1, sc)
                # sign(x - max) is 0 at the maxima and -1 elsewhere, so sign + 1 is a float one-hot of the
                # maxima without bool ops (slow on CPU); tied maxima share the gradient (count = k + sum).
                if feats is None:
                    torch.amax(theta.view(p, k, sc), dim=1, keepdim=True, out=vals)
                    sgn = theta.view(p, k, sc).sub_(vals).sign_()
                    g = g * vals.sign_().clamp_(min=0) / torch.sum(sgn, dim=1, keepdim=True, out=cnt).add_(k)
                    grad_theta = torch.addcmul(g, sgn, g, out=sgn)  # (sign + 1) * g
                else:
                    theta.clamp_(min=0)
                    fg = torch.index_select(feats, 0, neighbors[r0 : r0 + p].view(-1), out=feat_buf[: p * k])
                    prod = torch.mul(theta, fg, out=prod_buf[: p * k]).view(p, k, sc)
                    torch.amax(prod, dim=1, keepdim=True, out=vals)
                    sgn = prod.sub_(vals).sign_()
                    # A non-zero maximum comes from a neighbour with theta > 0 (ReLU derivative 1); a zero one
                    # carries no gradient (ReLU(theta) = 0 there, up to measure-zero exact zeros of f).
                    g = g * vals.sign_().abs_() / torch.sum(sgn, dim=1, keepdim=True, out=cnt).add_(k)
                    w = torch.addcmul(g, sgn, g, out=sgn)  # (sign + 1) * g: gradient w.r.t. the product
                    grad_theta = fg.mul_(w.view(p * k, sc)) if need_kernel else None
                    if need_feats:
                        grad_feats.index_add_(
                            0, neighbors[r0 : r0 + p].view(-1), w.view(p * k, sc).mul_(theta)
                        )
                if need_kernel:
                    grad_kernel.addmm_(d.t(), grad_theta.view(p * k, sc))
        return None, grad_kernel, grad_feats, None, None, None


def check_backend(backend: str) -> None:
    """ValueError unless ``backend`` is one of :data:`KERNEL_BACKENDS`."""
    if backend not in KERNEL_BACKENDS:
        raise ValueError(f"3DGC kernel backend: expected one of {KERNEL_BACKENDS}, got {backend!r}")


def _use_native(backend: str, *tensors: Tensor | None) -> bool:
    check_backend(backend)
    if backend == "torch":
        return False
    if not native_applicable(*tensors):
        if backend == "native":
            raise ValueError("3DGC kernel backend 'native' takes float32 CPU tensors only; use 'auto' or 'torch'")
        return False
    if backend == "native":
        native_kernel()  # raises with the build error
        return True
    return native_kernel_error() is None


def support_max(
    directions: Tensor,
    kernel: Tensor,
    neighbors: Tensor,
    num_supports: int,
    support_features: Tensor | None = None,
    order: Tensor | None = None,
    chunk_elems: int | None = None,
    backend: str = "auto",
    centre: Tensor | None = None,
) -> Tensor:
    """Neighbour-max term of a 3DGC layer, without materialising (B, N, k, S*C).

    With ``support_features`` f (graph conv; ``centre`` 0 when not given):
    ``out[b,i,c] = centre[b,i,c] + sum_s max_j ReLU(<d_bij, kernel[:, s*C+c]>) * f[b, nbr_bij, s*C+c]``;
    without (surface conv): ``out[b,i,c] = sum_s max_j ReLU(<d_bij, kernel[:, s*C+c]>)``.

    Args:
        directions: (B, N, k, 3) unit neighbour directions (no gradient is returned for them).
        kernel: (3, S*C) unit support directions, support-major columns.
        neighbors: (B, N, k) long indices into N.
        num_supports: S.
        support_features: optional (B, N, S*C) per-point support features (before gathering).
        order: optional (B, N) permutation in which to process the points; a spatially coherent one
            (:func:`spatial_order`) keeps the gathered feature rows of a chunk in cache. Speed only.
        chunk_elems: values of the neighbour tensor processed at a time (default
            :data:`DEFAULT_CHUNK_ELEMS`). Speed only, ``torch`` backend only.
        backend: one of :data:`KERNEL_BACKENDS`. Speed only.
        centre: optional (B, N, C) added to the output (the graph conv's centre term; the native kernel
            adds it on the fly, which saves a pass over the output).

    Returns:
        (B, N, C).
    """
    b, n, k, _ = directions.shape
    sc = kernel.shape[-1]
    if kernel.shape != (3, sc) or sc % num_supports:
        raise ValueError(
            f"support_max: expected kernel (3, S*C) with S={num_supports}, got {tuple(kernel.shape)}"
        )
    if neighbors.shape != (b, n, k):
        raise ValueError(f"support_max: expected neighbors {(b, n, k)}, got {tuple(neighbors.shape)}")
    feats = None
    if support_features is not None:
        if support_features.shape != (b, n, sc):
            raise ValueError(
                f"support_max: expected support_features {(b, n, sc)}, got {tuple(support_features.shape)}"
            )
        feats = support_features.reshape(b * n, sc)
    if centre is not None and centre.shape != (b, n, sc // num_supports):
        raise ValueError(
            f"support_max: expected centre {(b, n, sc // num_supports)}, got {tuple(centre.shape)}"
        )
    flat_nbr = _flat_index(neighbors, n).reshape(b * n, k)
    dirs = directions.detach().reshape(b * n, k, 3)
    flat_centre = None if centre is None else centre.reshape(b * n, -1)
    if _use_native(backend, dirs, kernel, feats, flat_centre):
        # The kernel works on one column block of an object at a time, which stays in cache whatever the
        # point order, so ``order`` is not needed.
        out = NativeSupportMax.apply(dirs, kernel, feats, flat_centre, flat_nbr, num_supports, n)
        return out.view(b, n, -1)
    if order is not None:
        if order.shape != (b, n):
            raise ValueError(f"support_max: expected order {(b, n)}, got {tuple(order.shape)}")
        flat_order = _flat_index(order, n).reshape(-1)
        dirs, flat_nbr = dirs.index_select(0, flat_order), flat_nbr.index_select(0, flat_order)
    if chunk_elems is None:
        chunk_elems = DEFAULT_CHUNK_ELEMS
    out = _SupportMax.apply(dirs, kernel, feats, flat_nbr, num_supports, chunk_elems)
    if order is not None:
        inverse = torch.empty_like(flat_order)
        inverse[flat_order] = torch.arange(b * n, device=flat_order.device)
        out = out.index_select(0, inverse)
    out = out.view(b, n, sc // num_supports)
    return out if centre is None else out + centre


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
        (:func:`~fsnet.models.components.gcn3d_native.native_gather_sum_`).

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
            bag.append(_flat_index(idx, x.shape[1]).reshape(-1) + offset)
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
            fused = bool(tabled and direct_terms) and not needs_grad and _use_native(self.backend, table, w)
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
                native_gather_sum_(out, table, torch.stack(cols, dim=1), relu)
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
        _check_points(points)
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
        native = _use_native(self.backend, points)  # else support_max runs in torch ops, in these orders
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
