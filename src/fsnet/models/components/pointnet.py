"""PointNet-style networks: the coordinate encoder of the G2L ablation and FS-Net's residual network.

Per-point 1x1 convolutions are written as ``nn.Linear`` on (B * N, C) rows followed by ``BatchNorm1d``
over those rows, which is the same computation as ``Conv1d(kernel_size=1)`` + ``BatchNorm1d`` on
(B, C, N) without the transposes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.models.components.batchnorm_folding import linear_bn, linear_bn_max
from fsnet.models.components.gcn3d import PointFeatures
from fsnet.ops import check_points


class PointMLP(nn.Module):
    """Shared per-point MLP: Linear + BatchNorm + ReLU per layer.

    Args:
        in_dim: input channels.
        widths: output channels of each layer.
        last_relu: apply ReLU after the last BatchNorm too.
    """

    linear_bn_pairs = (("linears", "norms"),)  # see fsnet.models.components.batchnorm_folding

    def __init__(self, in_dim: int, widths: tuple[int, ...] | list[int], last_relu: bool = True):
        super().__init__()
        dims = [in_dim, *widths]
        self.linears = nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True)])
        self.norms = nn.ModuleList([nn.BatchNorm1d(b) for b in widths])
        self.last_relu = last_relu

    def forward(self, x: Tensor, return_all: bool = False) -> Tensor | list[Tensor]:
        """Args: x (B, N, in_dim). Returns (B, N, widths[-1]), or every layer's output if ``return_all``."""
        b, n, _ = x.shape
        h = x.reshape(b * n, -1)
        outs = []
        for i, (lin, bn) in enumerate(zip(self.linears, self.norms, strict=True)):
            h = linear_bn(h, lin, bn)
            if self.last_relu or i < len(self.linears) - 1:
                h = F.relu(h, inplace=True)
            outs.append(h.view(b, n, -1))
        return outs if return_all else outs[-1]

    def max_over_points(self, x: Tensor) -> Tensor:
        """``forward(x).amax(dim=1)``: x (B, N, in_dim) -> (B, widths[-1]); the last layer's bias is added
        after the max where it can be (:func:`~fsnet.models.components.batchnorm_folding.linear_bn_max`)."""
        b, n, _ = x.shape
        h = x.reshape(b * n, -1)
        for lin, bn in zip(self.linears[:-1], self.norms[:-1], strict=True):
            h = F.relu(linear_bn(h, lin, bn), inplace=True)
        h = linear_bn_max(h, self.linears[-1], self.norms[-1], n)
        return F.relu(h) if self.last_relu else h


class PointNetEncoder(nn.Module):
    """Coordinate encoder replacing the 3DGC encoder in the G2L ablation.

    The points are centred on their mean (G2L-Net centres its input as well), then a shared MLP with the
    3DGC encoder's widths runs on the coordinates. Its output has the same structure as
    :class:`fsnet.models.components.gcn3d.GCN3DEncoder`'s (all layers at the input resolution), so the
    heads are unchanged. Unlike 3DGC it is neither scale nor rotation invariant, but shift invariant.

    Args:
        widths: channels of the 5 layers (default 128, 128, 256, 256, 512).
    """

    def __init__(self, widths: tuple[int, ...] | list[int] = (128, 128, 256, 256, 512)):
        super().__init__()
        self.widths = tuple(int(w) for w in widths)
        if not self.widths or min(self.widths) < 1:
            raise ValueError(f"PointNetEncoder: expected positive widths, got {widths}")
        self.mlp = PointMLP(3, self.widths)

    @property
    def channels(self) -> int:
        return sum(self.widths)

    def min_points(self) -> int:
        return 1

    def forward(self, points: Tensor, generator: torch.Generator | None = None) -> PointFeatures:
        """Args: points (B, N, 3) metres; generator unused (kept for the encoder interface).

        Returns:
            :class:`PointFeatures` with every layer at level 0.
        """
        check_points(points)
        centred = points - points.mean(dim=1, keepdim=True)
        feats = self.mlp(centred, return_all=True)
        return PointFeatures(
            features=feats,
            levels=[0] * len(feats),
            points=[centred.detach()],
            up_index=[None],
            global_feature=feats[-1].amax(dim=1),
        )


class ResidualPointNet(nn.Module):
    """FS-Net's residual network: a tiny PointNet on the segmented points centred by their mean.

    Shared MLP (default 128, 256, 512; BatchNorm after each, ReLU after all but the last, as PointNet),
    max over points, concatenation with the category one-hot, FC layers (default 256, 128; BatchNorm +
    ReLU), dropout, and a linear output of 3 translation residuals (T - mean of the points, metres) and
    3 size residuals (size - category mean size, metres).

    Args:
        num_categories: length of the one-hot.
        widths: shared-MLP channels.
        fc_widths: FC channels after the max.
        dropout: dropout before the output layer.
        output_unit: metres per output unit (1: metres, 0.1: decimetres); see ``FSNet``'s
            ``metric_output_unit``.
    """

    linear_bn_pairs = (("fcs", "fc_norms"),)

    def __init__(
        self,
        num_categories: int,
        widths: tuple[int, ...] | list[int] = (128, 256, 512),
        fc_widths: tuple[int, ...] | list[int] = (256, 128),
        dropout: float = 0.2,
        output_unit: float = 1.0,
    ):
        super().__init__()
        if output_unit <= 0:
            raise ValueError(f"ResidualPointNet: output_unit must be > 0, got {output_unit}")
        self.num_categories, self.output_unit = num_categories, float(output_unit)
        self.mlp = PointMLP(3, tuple(widths), last_relu=False)
        dims = [widths[-1] + num_categories, *fc_widths]
        self.fcs = nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True)])
        self.fc_norms = nn.ModuleList([nn.BatchNorm1d(b) for b in fc_widths])
        self.dropout = nn.Dropout(dropout)
        self.out = nn.Linear(dims[-1], 6)

    def forward(self, points: Tensor, one_hot: Tensor) -> tuple[Tensor, Tensor]:
        """Args: points (B, M, 3) metres, centred by their mean; one_hot (B, num_categories).

        Returns:
            ``(t_residual, size_residual)``, each (B, 3) metres.
        """
        check_points(points)
        if one_hot.shape != (points.shape[0], self.num_categories):
            raise ValueError(
                f"ResidualPointNet: expected one_hot {(points.shape[0], self.num_categories)}, "
                f"got {tuple(one_hot.shape)}"
            )
        h = torch.cat([self.mlp.max_over_points(points), one_hot.to(points.dtype)], dim=1)
        for fc, bn in zip(self.fcs, self.fc_norms, strict=True):
            h = F.relu(linear_bn(h, fc, bn), inplace=True)
        out = self.out(self.dropout(h)) * self.output_unit
        return out[:, :3], out[:, 3:]
