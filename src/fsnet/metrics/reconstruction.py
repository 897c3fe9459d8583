"""``ReconstructionError``: the Chamfer distance of FS-Net's observed-point reconstruction, per class.

Per object: the symmetric squared Chamfer distance (mean reduction, :func:`fsnet.ops.chamfer.
chamfer_distance`) between the reconstructed points of the object points and the observed object points
minus T, in metres^2; per class the mean over its objects. Reported x 1000, the unit of the paper's
reconstruction table (Chamfer distance x 10^-3; docs/evaluation.md).
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric

from fsnet.metrics.per_class_mean import per_class_means
from fsnet.ops.chamfer import chamfer_distance

REPORT_SCALE = 1e3
"""Values are reported in units of 10^-3 m^2."""


class ReconstructionError(Metric):
    """Mean Chamfer distance of the reconstruction per class, and the plain mean of the classes present.

    Args:
        class_names: names of the classes, index = category index of the samples.
    """

    full_state_update = False

    def __init__(self, class_names: tuple[str, ...] | list[str], **kwargs) -> None:
        super().__init__(**kwargs)
        self.class_names = tuple(class_names)
        n = len(self.class_names)
        self.add_state("total", default=torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, recon: Tensor, target: Tensor, object_mask: Tensor, category: Tensor) -> None:
        """Add a batch.

        Args:
            recon: (B, N, 3) reconstructed points, metres.
            target: (B, N, 3) observed points minus T, metres.
            object_mask: (B, N) bool, the object points (both sets are restricted to them).
            category: (B,) long class index; objects without object points are skipped.
        """
        keep = object_mask.any(dim=1)
        if not bool(keep.any()):
            return
        distance = chamfer_distance(recon[keep].detach(), target[keep], x_weights=object_mask[keep],
                                    y_weights=object_mask[keep]).to(torch.float64)
        cls = category[keep].long()
        self.total.index_add_(0, cls, distance)
        self.count.index_add_(0, cls, torch.ones_like(distance))

    def compute(self) -> dict[str, float | None]:
        """``{class name: mean x 1000 or None (no object), "mean": mean of the classes present}``."""
        return per_class_means(self.total, self.count, self.class_names, REPORT_SCALE)
