"""Instance-level evaluation during validation and test: ADD(-S) accuracy over every target of a split.

:class:`AddEvaluation` collects the pose of every evaluated object of an epoch, keeps per target (frame,
ground-truth instance) the estimate with the highest score, merges what the DDP ranks saw, and scores every
target of the split's dataset with :class:`fsnet.metrics.add_accuracy.AddAccuracy`: a target that no sample
reached (dropped, or no matching detection) is a failure.

The dataset provides ``targets()`` (every ground-truth instance: ``frame_index``, ``instance_id``,
``category``, ``R``, ``T`` metres) and the DataModule ``evaluation_models()`` (per class the evaluation
model's vertices in metres, the diameter and whether the class is symmetric).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from fsnet.metrics.add_accuracy import AddAccuracy, add_tables


class AddEvaluation(nn.Module):
    """One stage's ADD(-S) evaluation.

    Args:
        model_points: per class (M_c, 3) vertices, metres.
        diameters: (C,) metres.
        symmetric: (C,) bool (ADD-S).
        names: (C,) class names.
        thresholds: fractions of the diameter (:class:`AddAccuracy`).
    """

    def __init__(self, model_points, diameters, symmetric, names, thresholds=(0.1,)) -> None:
        super().__init__()
        # Estimates are merged over the ranks before the update, so the metric itself must not sync again.
        self.metric = AddAccuracy(model_points, diameters, symmetric, names, thresholds, sync_on_compute=False)
        self._best: dict[tuple[int, int], tuple[float, np.ndarray, np.ndarray]] = {}

    def add(self, batch: Mapping[str, Any], R: torch.Tensor, T: torch.Tensor) -> None:
        """Record a batch's estimates: ``R (B, 3, 3)``, ``T (B, 3)`` metres of the samples of ``batch``
        (``frame_index``, ``instance_id`` (-1: no target), ``score``)."""
        R, T = R.detach().cpu().double().numpy(), T.detach().cpu().double().numpy()
        for i, (f, g, s) in enumerate(zip(batch["frame_index"].tolist(), batch["instance_id"].tolist(),
                                          batch["score"].tolist(), strict=True)):
            if g < 0:
                continue
            best = self._best.get((f, g))
            if best is None or s > best[0]:
                self._best[(f, g)] = (float(s), R[i], T[i])

    def _gathered(self) -> dict[tuple[int, int], tuple[float, np.ndarray, np.ndarray]]:
        if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
            return self._best
        parts: list[dict | None] = [None] * dist.get_world_size()
        dist.all_gather_object(parts, self._best)
        merged: dict = {}
        for part in parts:
            for key, value in sorted(part.items()):
                if key not in merged or value[0] > merged[key][0]:
                    merged[key] = value
        return merged

    def finish(self, targets: Mapping[str, np.ndarray]) -> dict:
        """Score every target and reset; returns :func:`fsnet.metrics.add_accuracy.add_tables`'s document.

        Args:
            targets: the split's ``frame_index (n,)``, ``instance_id (n,)``, ``category (n,)``, ``R (n, 3, 3)``,
                ``T (n, 3)`` metres.
        """
        best = self._gathered()
        n = len(targets["frame_index"])
        found = np.zeros(n, dtype=bool)
        R_pred = np.repeat(np.eye(3)[None], n, axis=0)
        T_pred = np.zeros((n, 3))
        for k, key in enumerate(zip(targets["frame_index"].tolist(), targets["instance_id"].tolist(), strict=True)):
            if key in best:
                found[k] = True
                _, R_pred[k], T_pred[k] = best[key]
        device = self.metric.diameters.device
        as_tensor = lambda a: torch.as_tensor(np.asarray(a), device=device)  # noqa: E731
        self.metric.update(as_tensor(targets["category"]).long(), as_tensor(R_pred), as_tensor(T_pred),
                           as_tensor(targets["R"]).double(), as_tensor(targets["T"]).double(), as_tensor(found))
        doc = add_tables(self.metric.compute(), self.metric.names)
        self.reset()
        return doc

    def reset(self) -> None:
        self.metric.reset()
        self._best = {}
