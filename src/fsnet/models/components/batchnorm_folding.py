"""BatchNorm folded into the preceding linear map in eval mode.

In eval mode ``BN(x W^T + b) = x (s W)^T + (s (b - mean) + beta)`` with ``s = gamma / sqrt(var + eps)``
per output channel, so a per-point 1x1 conv and its BatchNorm cost one matmul and no extra pass over the
(points, channels) output, which at the heads' widths (up to 1000 x 1024 per object) is memory bound. In
training mode BatchNorm needs the batch statistics and runs as usual. Same maths, rounding aside.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


def folds(bn: nn.BatchNorm1d) -> bool:
    """Whether ``bn`` is a fixed affine map now (eval mode with running statistics)."""
    return not bn.training and bn.running_mean is not None and bn.running_var is not None


def linear_params(linear: nn.Linear, bn: nn.BatchNorm1d) -> tuple[Tensor, Tensor]:
    """(weight (C_out, C_in), bias (C_out,)) of ``linear``, with ``bn`` folded in when :func:`folds`."""
    weight = linear.weight
    bias = linear.bias if linear.bias is not None else weight.new_zeros(weight.shape[0])
    if not folds(bn):
        return weight, bias
    scale = bn.running_var.add(bn.eps).rsqrt()
    shift = -bn.running_mean * scale
    if bn.weight is not None:
        scale, shift = scale * bn.weight, shift * bn.weight + bn.bias
    return weight * scale.unsqueeze(1), bias * scale + shift


def normalize_unfolded(bn: nn.BatchNorm1d, h: Tensor) -> Tensor:
    """``bn(h)`` for h (R, C) unless :func:`linear_params` already folded it in (then h unchanged)."""
    return h if folds(bn) else bn(h)


def linear_bn(x: Tensor, linear: nn.Linear, bn: nn.BatchNorm1d) -> Tensor:
    """``bn(linear(x))`` for x (R, C_in): one matmul in eval mode."""
    return normalize_unfolded(bn, F.linear(x, *linear_params(linear, bn)))
