"""Neighbour-max term of a 3DGC layer (Lin et al. 2020), without materialising the (B, N, k, S*C) tensor.

The neighbour max of a graph conv touches ``k * S * C`` values per point, which the straightforward
formulation materialises as (B, N, k, S*C) tensors (about 1.2 GB per tensor for the first layer at batch 32 x
1028 points) and keeps several of them for autograd. :func:`support_max` never does: on float32 CPU tensors it
runs a fused kernel (:class:`NativeSupportMax`: one running max of S*C values per point, vectorised,
multi-threaded; training saves the arg-max neighbour, one byte per output value and support, so the backward
pass reads S*C values per point instead of recomputing k*S*C); elsewhere, or where the kernel cannot be built,
:class:`ChunkedSupportMax` computes the same numbers in torch ops on cache-sized chunks of points, visited
along a Z-order curve (:func:`~fsnet.ops.spatial_order`) so that the feature rows a chunk gathers are few and
cached, with preallocated buffers and in-place ops, storing nothing but its inputs and recomputing each chunk
in the backward pass (one-hot of the maxima from float ops; exactly tied maxima, e.g. from duplicated points,
share the gradient). Only the gradient w.r.t. the point directions is not propagated: points are data, and
the neighbour graph is not differentiable anyway.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from torch import Tensor

from fsnet.ops.backend import use_native
from fsnet.ops.gather import flat_index
from fsnet.ops.native import native_kernel

DEFAULT_CHUNK_ELEMS = 1 << 17
"""Values of the (points, k, S*C) neighbour tensor that :func:`support_max` processes at a time on the CPU (512 KiB
of float32: the few buffers of a chunk stay in the L2 cache of the CPUs this was tuned on; smaller chunks lose
to the per-op overhead, larger ones to cache misses)."""
ACCELERATOR_CHUNK_ELEMS = 1 << 25
"""The same on any other device (a GPU): each chunk costs a handful of kernel launches whatever its size, so the
chunks are as large as memory allows (128 MiB of float32 per buffer, at most four buffers in the backward pass):
the paper-width network's forward on 5 objects of 1028 points takes 7 chunks in all instead of 1184 (each of a
few launches)."""


def _as_float32_if_reduced(x: Tensor) -> Tensor:
    """``x`` as float32 if it is of a reduced-precision type (bfloat16, float16), else as it is."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x


def chunk_elements(device: torch.device) -> int:
    """The default chunk size of :func:`support_max` on ``device``."""
    return DEFAULT_CHUNK_ELEMS if device.type == "cpu" else ACCELERATOR_CHUNK_ELEMS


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


class ChunkedSupportMax(torch.autograd.Function):
    """Chunked ``sum_s max_j ReLU(theta_ijs) * f_js`` (or ``sum_s ReLU(max_j theta_ijs)`` without features)
    in torch ops, any device and dtype.

    Inputs are flattened over the batch: ``dirs`` (R, k, 3) with rows R = B * N, ``kernel`` (3, S*C),
    ``feats`` (R, S*C) or None, ``neighbors`` (R, k) global row indices; output (R, C). Each chunk works in
    preallocated buffers (``out=`` and in-place ops) so that no memory is allocated per chunk.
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


class NativeSupportMax(torch.autograd.Function):
    """Autograd wrapper of the native kernel (float32 CPU).

    Inputs are flattened over the batch as :class:`ChunkedSupportMax`'s (rows R = B * N, ``neighbors``
    (R, k) global row indices within each row's own object of ``rows_per_object`` rows); no gradient for the
    directions. ``centre`` (R, C) is added to the output inside the kernel (None: nothing). Output (R, C).
    """

    @staticmethod
    def forward(ctx, dirs, kernel, feats, centre, neighbors, num_supports, rows_per_object):
        module = native_kernel()
        empty = dirs.new_empty(0)
        save = ctx.needs_input_grad[1] or ctx.needs_input_grad[2]  # keep the arg-max only for a backward
        out, argmax = module.support_max_forward(
            dirs.contiguous(),
            kernel.contiguous(),
            empty if feats is None else feats.contiguous(),
            empty if centre is None else centre.contiguous(),
            neighbors.contiguous(),
            num_supports,
            save,
            rows_per_object,
        )
        ctx.save_for_backward(dirs, kernel, feats, neighbors, argmax)
        ctx.num_supports, ctx.rows_per_object = num_supports, rows_per_object
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        dirs, kernel, feats, neighbors, argmax = ctx.saved_tensors
        need_kernel = ctx.needs_input_grad[1]
        need_feats = feats is not None and ctx.needs_input_grad[2]
        grad_kernel, grad_feats = native_kernel().support_max_backward(
            grad_out.contiguous(),
            dirs.contiguous(),
            kernel.contiguous(),
            dirs.new_empty(0) if feats is None else feats.contiguous(),
            neighbors.contiguous(),
            argmax,
            ctx.num_supports,
            ctx.rows_per_object,
            need_kernel,
            need_feats,
        )
        grad_centre = grad_out if ctx.needs_input_grad[3] else None
        return None, grad_kernel, grad_feats if need_feats else None, grad_centre, None, None, None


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
            (:func:`~fsnet.ops.spatial_order`) keeps the gathered feature rows of a chunk in cache. Speed only.
        chunk_elems: values of the neighbour tensor processed at a time (default: :func:`chunk_elements` of the
            inputs' device). Speed only, ``torch`` backend only.
        backend: one of :data:`~fsnet.ops.backend.KERNEL_BACKENDS`. Speed only.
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
        # Under bfloat16 autocast the features come from a reduced-precision matmul; the max runs in float32.
        support_features = _as_float32_if_reduced(support_features)
        if support_features.shape != (b, n, sc):
            raise ValueError(
                f"support_max: expected support_features {(b, n, sc)}, got {tuple(support_features.shape)}"
            )
        feats = support_features.reshape(b * n, sc)
    if centre is not None and centre.shape != (b, n, sc // num_supports):
        raise ValueError(
            f"support_max: expected centre {(b, n, sc // num_supports)}, got {tuple(centre.shape)}"
        )
    flat_nbr = flat_index(neighbors, n).reshape(b * n, k)
    dirs = directions.detach().reshape(b * n, k, 3)
    flat_centre = None if centre is None else _as_float32_if_reduced(centre).reshape(b * n, -1)
    if use_native(backend, dirs, kernel, feats, flat_centre):
        # The kernel works on one column block of an object at a time, which stays in cache whatever the
        # point order, so ``order`` is not needed.
        out = NativeSupportMax.apply(dirs, kernel, feats, flat_centre, flat_nbr, num_supports, n)
        return out.view(b, n, -1)
    if order is not None:
        if order.shape != (b, n):
            raise ValueError(f"support_max: expected order {(b, n)}, got {tuple(order.shape)}")
        flat_order = flat_index(order, n).reshape(-1)
        dirs, flat_nbr = dirs.index_select(0, flat_order), flat_nbr.index_select(0, flat_order)
    if chunk_elems is None:
        chunk_elems = chunk_elements(dirs.device)
    out = ChunkedSupportMax.apply(dirs, kernel, feats, flat_nbr, num_supports, chunk_elems)
    if order is not None:
        inverse = torch.empty_like(flat_order)
        inverse[flat_order] = torch.arange(b * n, device=flat_order.device)
        out = out.index_select(0, inverse)
    out = out.view(b, n, sc // num_supports)
    return out if centre is None else out + centre
