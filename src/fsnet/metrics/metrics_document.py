"""The ``metrics.json`` document of the NOCS pose metric: one schema, built here, for every command that
writes one (``fsnet-score`` and ``fsnet-eval``; further top-level keys may be added by a command)::

    {"num_images": N,
     "pose": {"<iou mode>": {"headline": {metric: {class or "mean": AP}},
                             "curves": {"iou": {"thresholds", "ap"}, "pose": {"degrees", "shifts_cm", "ap"}}},
              ...}}

AP values are fractions in [0, 1], undefined ones (a class without ground truth) ``null``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import torch

from fsnet.metrics.nocs_map import PRED_KEYS, ROW_NAMES, TARGET_KEYS, NocsPoseMAP, check_image, headline

DEFAULT_IOU_MODES: tuple[str, ...] = ("nocs_legacy", "exact")
"""The IoU modes a document holds unless asked otherwise: the published (legacy) IoU and the exact one."""


def _json_ready(values: np.ndarray | float | list):
    """NaN -> None, numpy -> lists, so the JSON stays standard."""
    if isinstance(values, float):
        return None if math.isnan(values) else values
    array = np.asarray(values, dtype=np.float64)
    return [_json_ready(v) for v in array.tolist()] if array.ndim else _json_ready(float(array))


def mode_document(result: Mapping[str, torch.Tensor]) -> dict:
    """One IoU mode's part of the document: ``{"headline": ..., "curves": ...}`` (plain JSON data).

    Args:
        result: what :meth:`fsnet.metrics.nocs_map.NocsPoseMAP.compute` returns.
    """
    table = headline(result)
    iou_ap, pose_ap = result["iou_ap"].numpy(), result["pose_ap"].numpy()
    return {
        "headline": {k: {name: _json_ready(v) for name, v in row.items()} for k, row in table.items()},
        "curves": {
            "iou": {"thresholds": result["iou_thresholds"].tolist(),
                    "ap": {name: _json_ready(iou_ap[i]) for i, name in enumerate(ROW_NAMES)}},
            "pose": {"degrees": result["degree_thresholds"].tolist(),
                     "shifts_cm": result["shift_thresholds_cm"].tolist(),
                     "ap": {name: _json_ready(pose_ap[i]) for i, name in enumerate(ROW_NAMES)}},
        },
    }


def metrics_document(results: Mapping[str, Mapping[str, torch.Tensor]], num_images: int) -> dict:
    """The ``metrics.json`` content (module docstring).

    Args:
        results: ``{iou mode: NocsPoseMAP.compute() of that mode}``, in the order the document lists them.
        num_images: images evaluated.
    """
    return {"num_images": int(num_images), "pose": {mode: mode_document(r) for mode, r in results.items()}}


def score_images(images: Iterable[tuple[str, Mapping]], iou_modes: Sequence[str] = DEFAULT_IOU_MODES, *,
                 pred_prefix: str, gt_prefix: str) -> tuple[dict[str, dict[str, torch.Tensor]], int]:
    """The metric of every IoU mode over NOCS result images (what ``fsnet-score`` and ``fsnet-eval`` compute).

    Args:
        images: ``(where, image dict)`` pairs; ``where`` starts the error messages about that image.
        iou_modes: the modes to compute.
        pred_prefix, gt_prefix: field prefixes of predictions and ground truth in an image dict
            (:data:`fsnet.formats.nocs_results.PRED_PREFIX`, ``GT_PREFIX``).

    Returns:
        ``({mode: compute() result}, number of images)``.

    Raises:
        ValueError: a malformed image (the message names it and the field), or no image at all.
    """
    metrics = {mode: NocsPoseMAP(iou_mode=mode) for mode in iou_modes}
    count = 0
    for where, image in images:
        preds = check_image(image, PRED_KEYS, where, prefix=pred_prefix)
        targets = check_image(image, TARGET_KEYS, where, prefix=gt_prefix)
        for metric in metrics.values():
            metric.update([preds], [targets])
        count += 1
    if count == 0:
        raise ValueError("no images in the given result files")
    return {mode: metric.compute() for mode, metric in metrics.items()}, count
