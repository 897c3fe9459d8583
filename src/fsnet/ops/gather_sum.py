"""Gathered table rows added to a matrix in place, with an optional ReLU: one native pass per row.

In torch ops that is ``embedding_bag`` (a new (R, C) tensor), an add and a ReLU: three passes over the
output; :meth:`~fsnet.models.components.gcn3d.PointFeatures.project` uses this at inference on the heads'
first layers (the matmuls wrote ``out``, the gathered per-level rows and the bias are added here).
"""

from __future__ import annotations

from torch import Tensor

from fsnet.ops.native import native_kernel


def gather_sum_(out: Tensor, table: Tensor, index: Tensor, relu: bool) -> Tensor:
    """``out[r] = act(out[r] + sum_g table[index[r, g]])`` in place; ``act`` is ReLU when ``relu``, else the
    identity. Native kernel only (callers decide with :func:`~fsnet.ops.backend.use_native`); no autograd
    (an inference path).

    Args:
        out: (R, C) float32 CPU, overwritten.
        table: (T, C) float32 CPU.
        index: (R, G) long indices into T (RuntimeError, before anything is written, when out of range).
        relu: apply ReLU to the sum.

    Returns:
        ``out``.
    """
    native_kernel().gather_sum_(out, table.contiguous(), index.contiguous(), bool(relu))
    return out
