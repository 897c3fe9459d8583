"""``ResidualError``: what the residual part decides, translation and size, as errors per class.

Per object: the translation error ``|T_pred - T|`` and the size error ``|size_pred - size|`` (the Euclidean norm of
the differences of the three box side lengths), both in centimetres (:func:`fsnet.geometry.pose_error.
translation_error_cm`); per class the mean over its objects, and the plain mean of the classes present. Unlike the
NOCS metric it needs no rotation, so a residual network trained alone is scored by it.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric

from fsnet.geometry.pose_error import translation_error_cm
from fsnet.metrics.per_class_mean import per_class_means

QUANTITIES: tuple[str, ...] = ("translation_error_cm", "size_error_cm")
"""The reported errors, in the order of :meth:`ResidualError.compute`."""


class ResidualError(Metric):
    """Mean translation and size error (cm) per class.

    Args:
        class_names: names of the classes, index = category index of the samples.
    """

    full_state_update = False

    def __init__(self, class_names: tuple[str, ...] | list[str], **kwargs) -> None:
        super().__init__(**kwargs)
        self.class_names = tuple(class_names)
        n = len(self.class_names)
        self.add_state("total", default=torch.zeros(len(QUANTITIES), n, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, translation: Tensor, translation_gt: Tensor, size: Tensor, size_gt: Tensor,
               category: Tensor) -> None:
        """Add a batch.

        Args:
            translation, translation_gt: (B, 3) metres.
            size, size_gt: (B, 3) metres, box side lengths.
            category: (B,) long class indices.
        """
        errors = torch.stack([translation_error_cm(translation.detach(), translation_gt),
                              translation_error_cm(size.detach(), size_gt)]).to(torch.float64)
        cls = category.long()
        self.total.index_add_(1, cls, errors)
        self.count.index_add_(0, cls, torch.ones_like(errors[0]))

    def compute(self) -> dict[str, dict[str, float | None]]:
        """``{quantity: {class name: mean cm or None (no object), "mean": mean of the classes present}}``."""
        return {quantity: per_class_means(self.total[q], self.count, self.class_names)
                for q, quantity in enumerate(QUANTITIES)}
