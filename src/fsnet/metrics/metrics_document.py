"""The ``metrics.json`` document of the NOCS pose metric: one schema for every command that writes one
(``fsnet-score`` today; training and evaluation commands write the same)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch

from fsnet.metrics.nocs_map import ROW_NAMES, headline


def _json_ready(values: np.ndarray | float | list):
    """NaN -> None, numpy -> lists, so the JSON stays standard."""
    if isinstance(values, float):
        return None if math.isnan(values) else values
    array = np.asarray(values, dtype=np.float64)
    return [_json_ready(v) for v in array.tolist()] if array.ndim else _json_ready(float(array))


def metrics_document(result: Mapping[str, torch.Tensor], iou_mode: str, num_images: int) -> dict:
    """The ``metrics.json`` content: headline table, full AP curves, IoU mode (plain JSON data, NaN as None).

    Args:
        result: what :meth:`fsnet.metrics.nocs_map.NocsPoseMAP.compute` returns.
        iou_mode: the metric's 3D IoU mode (recorded, so that documents say how they were computed).
        num_images: images evaluated.

    Returns:
        ``{"iou_mode", "num_images", "headline": {key: {class or "mean": AP}}, "curves": {"iou": {"thresholds",
        "ap"}, "pose": {"degrees", "shifts_cm", "ap"}}}``, AP as fractions in [0, 1] or None (undefined).
    """
    table = headline(result)
    iou_ap, pose_ap = result["iou_ap"].numpy(), result["pose_ap"].numpy()
    return {
        "iou_mode": iou_mode,
        "num_images": num_images,
        "headline": {k: {name: _json_ready(v) for name, v in row.items()} for k, row in table.items()},
        "curves": {
            "iou": {"thresholds": result["iou_thresholds"].tolist(),
                    "ap": {name: _json_ready(iou_ap[i]) for i, name in enumerate(ROW_NAMES)}},
            "pose": {"degrees": result["degree_thresholds"].tolist(),
                     "shifts_cm": result["shift_thresholds_cm"].tolist(),
                     "ap": {name: _json_ready(pose_ap[i]) for i, name in enumerate(ROW_NAMES)}},
        },
    }
