"""BatchNorm folded into the preceding linear map in eval mode.

In eval mode ``BN(x W^T + b) = x (s W)^T + (s (b - mean) + beta)`` with ``s = gamma / sqrt(var + eps)``
per output channel, so a per-point 1x1 conv and its BatchNorm cost one matmul and no extra pass over the
(points, channels) output, which at the heads' widths (up to 1000 x 1024 per object) is memory bound. In
training mode BatchNorm needs the batch statistics and runs as usual. Same maths, rounding aside.

Two forms: :func:`linear_params` folds on every call (the module stays trainable and always reads the
current weights), :func:`fold_batchnorms_` folds once for good, for a deployment copy
(``FSNet.fused_for_inference``; ``YOLOv3.fused_for_inference``, whose linear maps are convolutions): the
BatchNorm becomes ``nn.Identity`` and the per-call fold, a pass over each weight matrix that costs as much
as the matmul's output at batch 1, disappears. Modules declare their (linear map, BatchNorm) attribute pairs
in ``linear_bn_pairs``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def folds(bn: nn.Module) -> bool:
    """Whether ``bn`` is a BatchNorm that is a fixed affine map now (eval mode with running statistics)."""
    return (
        isinstance(bn, nn.modules.batchnorm._BatchNorm)
        and not bn.training
        and bn.running_mean is not None
        and bn.running_var is not None
    )


def linear_params(linear: nn.Module, bn: nn.Module) -> tuple[Tensor, Tensor]:
    """(weight (C_out, ...), bias (C_out,)) of ``linear`` (an ``nn.Linear``, or a convolution: any linear map
    with a weight whose first dimension is C_out), with ``bn`` folded in when :func:`folds`."""
    weight = linear.weight
    bias = linear.bias if linear.bias is not None else weight.new_zeros(weight.shape[0])
    if not folds(bn):
        return weight, bias
    scale = bn.running_var.add(bn.eps).rsqrt()
    shift = -bn.running_mean * scale
    if bn.weight is not None:
        scale, shift = scale * bn.weight, shift * bn.weight + bn.bias
    return weight * scale.view(-1, *[1] * (weight.dim() - 1)), bias * scale + shift


def is_folded(bn: nn.Module) -> bool:
    """Whether :func:`linear_params` already gives ``bn(linear(x))``: ``bn`` :func:`folds` now or was folded
    away for good (``nn.Identity``)."""
    return folds(bn) or isinstance(bn, nn.Identity)


def normalize_unfolded(bn: nn.Module, h: Tensor) -> Tensor:
    """``bn(h)`` for h (R, C) unless :func:`linear_params` already folded it in (then h unchanged)."""
    return h if folds(bn) else bn(h)


def linear_bn(x: Tensor, linear: nn.Linear, bn: nn.Module) -> Tensor:
    """``bn(linear(x))`` for x (R, C_in): one matmul in eval mode."""
    return normalize_unfolded(bn, F.linear(x, *linear_params(linear, bn)))


def linear_bn_max(x: Tensor, linear: nn.Linear, bn: nn.Module, points: int) -> Tensor:
    """``bn(linear(x))`` maximised over each object's points: x (B * points, C_in) -> (B, C_out).

    Where ``bn`` is a fixed affine map (folded now, or already folded away into ``linear``) the bias is added
    after the max (``max_p (y_p + b) = max_p y_p + b``): the matmul writes its output without first copying
    the bias into it, and the addition runs on B rows instead of B * points.
    """
    if is_folded(bn):
        weight, bias = linear_params(linear, bn)
        return (x @ weight.t()).view(-1, points, weight.shape[0]).amax(dim=1) + bias
    y = linear_bn(x, linear, bn)
    return y.view(-1, points, y.shape[-1]).amax(dim=1)


def fold_into_linear(linear: nn.Module, bn: nn.Module) -> nn.Module:
    """Write ``bn``'s eval-mode affine map into ``linear``'s weight and bias (in place) and return the
    ``nn.Identity`` that replaces ``bn``; anything but an eval-mode BatchNorm is returned unchanged."""
    if not folds(bn):
        if isinstance(bn, nn.modules.batchnorm._BatchNorm):
            raise ValueError("fold_into_linear: put the module in eval mode first (BatchNorm in training mode)")
        return bn
    weight, bias = linear_params(linear, bn)
    with torch.no_grad():
        linear.weight.copy_(weight)
        if linear.bias is None:
            linear.bias = nn.Parameter(bias.detach().clone())
        else:
            linear.bias.copy_(bias)
    return nn.Identity()


def fold_batchnorms_(root: nn.Module) -> nn.Module:
    """Fold, in place, every (linear, BatchNorm) pair that a submodule of ``root`` lists in its
    ``linear_bn_pairs`` (attribute names; ``nn.ModuleList`` pairs fold element-wise). ``root`` must be in
    eval mode. Returns ``root``."""
    for module in root.modules():
        for linear_name, bn_name in getattr(module, "linear_bn_pairs", ()):
            linear, bn = getattr(module, linear_name), getattr(module, bn_name)
            if isinstance(linear, nn.ModuleList):
                for i, (lin, norm) in enumerate(zip(linear, bn, strict=True)):
                    bn[i] = fold_into_linear(lin, norm)
            else:
                setattr(module, bn_name, fold_into_linear(linear, bn))
    return root
