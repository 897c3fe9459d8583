"""The report of the per-class metrics (reconstruction, residual errors): the mean of each class over its objects
and the plain mean of the classes present."""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor

MEAN = "mean"
"""The key of the mean over the classes present (the other keys are class names)."""


def per_class_means(total: Tensor, count: Tensor, class_names: Sequence[str],
                    scale: float = 1.0) -> dict[str, float | None]:
    """``{class name: total / count * scale, or None (no object), MEAN: mean of the classes present}``.

    Args:
        total: (C,) sums over each class's objects.
        count: (C,) objects per class.
        class_names: C names.
        scale: unit factor of the report.
    """
    out: dict[str, float | None] = {
        name: float(total[i] / count[i] * scale) if count[i] > 0 else None for i, name in enumerate(class_names)}
    present = [v for v in out.values() if v is not None]
    out[MEAN] = sum(present) / len(present) if present else None
    return out
