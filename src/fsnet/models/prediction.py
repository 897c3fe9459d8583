"""From FS-Net outputs to poses: rotation from the two vectors, translation and size from the residuals."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from fsnet.constants import symmetric_by_category
from fsnet.geometry.rotation import rotation_from_vectors


def symmetric_categories(category: Tensor) -> Tensor:
    """(B,) bool: category index 0..5 is circularly symmetric about y (mugs count as asymmetric: the
    handle's visibility is unknown at test time)."""
    return torch.tensor(symmetric_by_category(handle_visible=True), device=category.device)[category]


def predict_size(size_residual: Tensor, mean_size: Tensor) -> Tensor:
    """(B, 3) metres: the class mean size plus the predicted residual, at least 0.1 mm per side."""
    return (mean_size + size_residual.detach()).clamp_min(1e-4)


def check_green_weight(green_weight: float) -> float:
    """``green_weight`` as a float strictly between 0 and 1, else ValueError."""
    if isinstance(green_weight, bool) or not isinstance(green_weight, int | float) or not 0 < green_weight < 1:
        raise ValueError(f"rotation_green_weight: expected a number strictly between 0 and 1, got {green_weight!r}")
    return float(green_weight)


def predict_pose(outputs: Mapping[str, Tensor], category: Tensor, mean_size: Tensor,
                 rotation_method: str = "svd", symmetric: Tensor | None = None,
                 green_weight: float = 0.5) -> dict[str, Tensor]:
    """Rotation (B,3,3), translation (B,3) metres and size (B,3) metres from the network outputs.

    Args:
        outputs: FSNet outputs (``green``/``red`` or ``rotation`` for the G2L head, ``translation``,
            ``size_residual``).
        category: (B,) long class indices.
        mean_size: (B, 3) metres, the class mean size the size residual is relative to.
        rotation_method: ``svd`` (reference) or ``orthogonal`` (GPV-Pose); only green counts for symmetric
            classes.
        symmetric: (B,) bool, the samples whose class is circular about y at test time
            (:meth:`fsnet.data.components.object_classes.ObjectClasses.circular_table`); None: the NOCS
            categories' rule (:func:`symmetric_categories`).
        green_weight: the green vector's confidence in the rotation fit, the red one's ``1 - green_weight``
            (0.5: both alike, the reference's fit).
    """
    if "rotation" in outputs:
        rotation = outputs["rotation"]
    else:
        if symmetric is None:
            symmetric = symmetric_categories(category)
        green = outputs["green"].detach()
        weight = check_green_weight(green_weight)
        rotation = rotation_from_vectors(green, outputs["red"].detach(), method=rotation_method, symmetric=symmetric,
                                         green_confidence=torch.tensor(weight, dtype=green.dtype),
                                         red_confidence=torch.tensor(1.0 - weight, dtype=green.dtype))
    return {"R": rotation.detach(), "T": outputs["translation"].detach(),
            "size": predict_size(outputs["size_residual"], mean_size)}

