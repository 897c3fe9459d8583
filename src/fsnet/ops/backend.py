"""Which implementation an op runs: the compiled CPU kernel (:mod:`fsnet.ops.native`) or torch ops.

All backends give the same numbers (up to float rounding); the choice is about speed only.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fsnet.ops.native import native_kernel, native_kernel_error

KERNEL_BACKENDS = ("auto", "native", "torch")
"""How :func:`~fsnet.ops.support_max`, :func:`~fsnet.ops.knn`, :func:`~fsnet.ops.nearest_index` and the
gathered sum of :meth:`~fsnet.models.components.gcn3d.PointFeatures.project` compute: ``native`` (the fused
CPU kernels of :mod:`fsnet.ops.native`, float32 CPU tensors only), ``torch`` (chunked torch ops, any
device), ``auto`` (native where it applies and builds, else torch). All give the same numbers."""


def check_backend(backend: str) -> None:
    """ValueError unless ``backend`` is one of :data:`KERNEL_BACKENDS`."""
    if backend not in KERNEL_BACKENDS:
        raise ValueError(f"3DGC kernel backend: expected one of {KERNEL_BACKENDS}, got {backend!r}")


def native_applicable(*tensors: Tensor | None) -> bool:
    """Whether the kernel can take these tensors: float32 on the CPU (None entries are ignored)."""
    return all(t is None or (t.device.type == "cpu" and t.dtype == torch.float32) for t in tensors)


def use_native(backend: str, *tensors: Tensor | None) -> bool:
    """Whether an op with these inputs runs the native kernel under ``backend``.

    ``torch``: never. ``auto``: when the tensors are float32 CPU ones and the kernel builds. ``native``: always,
    ValueError for other tensors, RuntimeError (naming the build error) when the kernel cannot be built.
    """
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
