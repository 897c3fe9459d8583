"""Fused CPU kernels of the 3DGC network (``csrc/``), compiled on first use: the neighbour max, kNN, the
nearest point for upsampling, and the gathered sum of the heads' first layers.

:func:`fsnet.models.components.gcn3d.support_max` computes ``sum_s max_j ReLU(<d_ij, k_s>) [* f_js]``. In
torch ops that needs the (rows, k, S*C) neighbour tensor, or a loop over cache-sized chunks of it; the
kernel keeps one running max of S*C values per point instead, in a vectorised loop over the neighbours, on
ATen's intra-op threads. Training saves the arg-max neighbour (one byte per output value and support), so
the backward pass reads S*C values per point instead of recomputing k*S*C. :func:`native_knn` replaces the
(B, N, N) distance matrix and its ``topk`` by one pass per point that keeps the k best, and
:func:`native_nearest` the (B, N, M) matrix and ``argmin`` of nearest upsampling by one pass per point.
:func:`native_gather_sum_` adds gathered table rows to a matmul's output and applies the ReLU in one pass
(:meth:`fsnet.models.components.gcn3d.PointFeatures.project` at inference).

The extension is built by :func:`torch.utils.cpp_extension.load` (a C++ compiler and ``ninja`` are needed)
into torch's extension cache (``TORCH_EXTENSIONS_DIR``, default ``~/.cache/torch_extensions``) once per
source version and CPU instruction set, which takes about a minute; later processes load it in well under
a second. :func:`native_kernel_error` says why it cannot be used, if it cannot.
"""

from __future__ import annotations

import functools
import hashlib
import warnings
from pathlib import Path
from types import ModuleType

import torch
from torch import Tensor

SOURCE_DIR = Path(__file__).with_name("csrc")
SOURCES = ("support_max.cpp", "knn.cpp", "gather_sum.cpp", "bindings.cpp")
HEADERS = ("gcn3d_kernels.h", "simd.h")

_ARCH_FLAGS = {
    "AVX512": ["-mavx512f", "-mavx512bw", "-mavx512dq", "-mavx512vl", "-mfma", "-mavx2"],
    "AVX2": ["-mavx2", "-mfma"],
}
"""Instruction-set flags per torch CPU capability; the capability is part of the build's name, so one
extension cache shared by different machines (a network home directory) never serves the wrong code."""


def _cpu_capability() -> str:
    get = getattr(torch.backends.cpu, "get_cpu_capability", None)
    return get() if get is not None else "DEFAULT"


@functools.cache
def _load() -> tuple[ModuleType | None, str | None]:
    """(module, None) or (None, why it failed). Built at most once per process."""
    try:
        from torch.utils import cpp_extension

        cpp_extension.verify_ninja_availability()
        capability = _cpu_capability()
        flags = _ARCH_FLAGS.get(capability, [])
        text = b"".join((SOURCE_DIR / f).read_bytes() for f in (*SOURCES, *HEADERS))
        digest = hashlib.sha1(text + " ".join(flags).encode()).hexdigest()[:12]
        module = cpp_extension.load(
            name=f"fsnet_gcn3d_{capability.lower()}_{digest}",
            sources=[str(SOURCE_DIR / f) for f in SOURCES],
            extra_include_paths=[str(SOURCE_DIR)],
            extra_cflags=["-O3", "-fopenmp", *flags],
            extra_ldflags=["-fopenmp"],
            verbose=False,
        )
        return module, None
    except Exception as err:  # noqa: BLE001 - any build failure means "use the torch formulation"
        reason = f"{type(err).__name__}: {err}".strip()
        warnings.warn(
            f"fsnet: the native 3DGC kernel could not be built ({reason}); the torch formulation is used "
            "(same results, several times slower on CPU)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None, reason


def native_kernel_error() -> str | None:
    """None when the compiled kernel is usable, else the reason (compiler, ninja, build error)."""
    return _load()[1]


def native_kernel() -> ModuleType:
    """The compiled extension; RuntimeError naming the reason when it cannot be built."""
    module, error = _load()
    if module is None:
        raise RuntimeError(f"the native 3DGC kernels ({SOURCE_DIR}) could not be built: {error}")
    return module


def native_applicable(*tensors: Tensor | None) -> bool:
    """Whether the kernel can take these tensors: float32 on the CPU."""
    return all(t is None or (t.device.type == "cpu" and t.dtype == torch.float32) for t in tensors)


def native_knn(points: Tensor, k: int) -> Tensor:
    """(B, N, k) long indices of the k nearest neighbours, self excluded, nearest first; (B, N, 3) float32
    CPU points. Not differentiable (indices)."""
    return native_kernel().knn(points.detach().contiguous(), int(k))


def native_nearest(query: Tensor, reference: Tensor) -> Tensor:
    """(B, N) long index of the nearest of the (B, M, 3) reference points for every (B, N, 3) query point
    (float32 CPU; the first of equal distances). Not differentiable (indices)."""
    return native_kernel().nearest(query.detach().contiguous(), reference.detach().contiguous())


def native_gather_sum_(out: Tensor, table: Tensor, index: Tensor, relu: bool) -> Tensor:
    """``out[r] = act(out[r] + sum_g table[index[r, g]])`` in place, one pass per row; ``act`` is ReLU when
    ``relu``, else the identity. out (R, C), table (T, C) float32 CPU, index (R, G) long. Returns ``out``.
    No autograd (an inference path)."""
    native_kernel().gather_sum_(out, table.contiguous(), index.contiguous(), bool(relu))
    return out


class NativeSupportMax(torch.autograd.Function):
    """Autograd wrapper of the kernel. Inputs are flattened over the batch (rows R = B * N, ``neighbors``
    are global row indices within each row's own object); no gradient for the directions. ``centre``
    (R, C) is added to the output inside the kernel (None: nothing)."""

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
