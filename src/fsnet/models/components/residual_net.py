"""``ResidualNet``: FS-Net's residual part alone (the translation and size residual PointNet on the head points of
a given object mask), what :class:`fsnet.models.residual_module.ResidualModule` trains.

It holds the same :class:`~fsnet.models.components.pointnet.ResidualPointNet` under the same attribute as
:class:`~fsnet.models.components.fsnet_net.FSNet` (``residual``), so the state dict of a ``ResidualModule``
(``net.residual.*``) is, key for key, the residual part of an ``FSNetModule``'s; its arguments carry FSNet's names,
so a model config's residual settings read the same in both.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fsnet.constants import NUM_CATEGORIES
from fsnet.models.components.fsnet_net import HeadPoints, head_points, plain_settings, residual_outputs
from fsnet.models.components.pointnet import ResidualPointNet


class ResidualNet(nn.Module):
    """The residual PointNet on ``num_head_points`` points of an object mask, centred by the mask's centroid.

    Args:
        num_categories: number of object classes (one-hot length).
        res_widths: shared-MLP widths of the residual PointNet.
        res_fc_widths: FC widths of the residual PointNet.
        res_dropout: dropout of the residual PointNet.
        num_head_points: M, the points selected from the mask (as :class:`FSNet`'s; a combined network uses the
            shape part's M).
        metric_output_unit: metres per output unit (see :class:`FSNet`).
    """

    def __init__(self, num_categories: int = NUM_CATEGORIES, res_widths: tuple[int, ...] | list[int] = (128, 256, 512),
                 res_fc_widths: tuple[int, ...] | list[int] = (256, 128), res_dropout: float = 0.2,
                 num_head_points: int = 1000, metric_output_unit: float = 0.1) -> None:
        super().__init__()
        if num_categories < 1 or num_head_points < 1:
            raise ValueError(f"ResidualNet: bad num_categories={num_categories} or num_head_points={num_head_points}")
        self.settings: dict[str, Any] = plain_settings({
            "num_categories": num_categories, "res_widths": res_widths, "res_fc_widths": res_fc_widths,
            "res_dropout": res_dropout, "num_head_points": num_head_points, "metric_output_unit": metric_output_unit,
        })
        """The constructor's arguments (lists as tuples), named as :class:`FSNet`'s."""
        self.num_categories, self.num_head_points = num_categories, num_head_points
        self.residual = ResidualPointNet(num_categories, res_widths, res_fc_widths, res_dropout, metric_output_unit)

    def head_points(self, points: Tensor, object_mask: Tensor, generator: torch.Generator | None = None) -> HeadPoints:
        """The M points of ``object_mask`` (B, N) bool of ``points`` (B, N, 3) metres: random in training mode,
        deterministic in eval mode (as :class:`FSNet` selects them)."""
        if object_mask.shape != points.shape[:2] or object_mask.dtype != torch.bool:
            raise ValueError(f"object_mask: expected bool (B, N) = {tuple(points.shape[:2])}, got "
                             f"{tuple(object_mask.shape)} {object_mask.dtype}")
        return head_points(points, object_mask, self.num_head_points, self.training, generator)

    def forward(self, points: Tensor, category: Tensor, object_mask: Tensor,
                generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Args:
            points: (B, N, 3) metres, camera frame.
            category: (B,) long class indices.
            object_mask: (B, N) bool, the object points (ground truth or a shape network's prediction).
            generator: random source of the training-mode point choice (global RNG when None).

        Returns:
            ``t_residual``, ``size_residual``, ``centroid``, ``translation`` (B, 3) metres
            (:func:`~fsnet.models.components.fsnet_net.residual_outputs`), ``head_index`` (B, M), ``head_mask`` (B, N).
        """
        if category.shape != points.shape[:1] or category.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"category: expected integer ({points.shape[0]},), got {tuple(category.shape)} "
                             f"{category.dtype}")
        head = self.head_points(points, object_mask, generator)
        one_hot = F.one_hot(category.long(), self.num_categories).to(points.dtype)
        return {**residual_outputs(self.residual, head, one_hot), "head_index": head.index, "head_mask": head.mask}
