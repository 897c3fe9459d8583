"""ADD(-S) accuracy of instance-level poses (LINEMOD), as a torchmetrics ``Metric``.

Rules (``docs/evaluation.md``), as bop_toolkit's ``add`` / ``adi`` and the LINEMOD papers apply them:

- the error of an estimate is **ADD**, the mean distance between the model's vertices under the estimated and
  the true pose, for asymmetric objects, and **ADD-S**, the mean distance from each vertex under the true pose
  to the nearest vertex under the estimated pose, for the objects the data set marks symmetric; over all
  vertices of the evaluation model (``models_eval``, else ``models``);
- an estimate is correct when its error is **strictly below** a fraction of the object's diameter (0.1 by
  default; more fractions can be asked for);
- a target without an estimate, or with a degenerate one (NaN error), counts as a failure;
- per object the accuracy is correct / targets; ``mean`` is the plain mean over the objects that have
  targets (as the papers average their per-object columns);
- the **AUC** is the area under the accuracy-threshold curve over [0, ``auc_max``] (10 cm), normalised to
  [0, 1], computed exactly as the YCB-Video toolbox's ``VOCap`` that PoseCNN, DenseFusion and PVN3D report:
  distances sorted, the curve a step function that takes the accuracy *including* each distance on the
  interval ending at it (the toolbox's right-end rule; it exceeds the exact area by at most 1 / targets).
  That area has the closed form ``(sum_{d <= max} (max - d) + max_{d <= max} d) / (n max)``, so the states
  are sums and a maximum, and the metric reduces over DDP ranks without gathering the distances.

Everything is batched: the errors of a batch are computed per object class at once (ADD-S in chunks of
ground-truth vertices, :func:`fsnet.geometry.pose_error.add_s`), in float64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torchmetrics import Metric

from fsnet.geometry.checks import check_matrices, check_vectors
from fsnet.geometry.pose_error import add, add_s

DEFAULT_THRESHOLDS: tuple[float, ...] = (0.1,)
"""Fractions of the object diameter below which an estimate counts as correct."""
AUC_MAX_M = 0.1
"""Upper end of the AUC's threshold range (metres): 10 cm, as PoseCNN / DenseFusion / PVN3D."""
MEAN = "mean"


class AddAccuracy(Metric):
    """ADD(-S) accuracy per object class and over the classes.

    Args:
        model_points: per class (C of them), its evaluation model's vertices, (M_c, 3) in metres (the unit of
            the translations given to :meth:`update`).
        diameters: (C,) object diameters, metres.
        symmetric: (C,) bool: ADD-S for these classes, ADD for the others.
        names: (C,) class names for :func:`add_tables` (default ``"0"``, ``"1"``, ...).
        thresholds: fractions of the diameter (each in (0, 1]).
        auc_max: upper end of the AUC's range (metres).
        max_chunk_elements: memory budget of ADD-S, in pairwise distances held at once.
    """

    full_state_update = False
    higher_is_better = True

    def __init__(self, model_points: Sequence[torch.Tensor | np.ndarray], diameters: Sequence[float],
                 symmetric: Sequence[bool], names: Sequence[str] | None = None,
                 thresholds: Sequence[float] = DEFAULT_THRESHOLDS, auc_max: float = AUC_MAX_M,
                 max_chunk_elements: int = 1 << 22, **kwargs) -> None:
        super().__init__(**kwargs)
        C = len(model_points)
        if C < 1 or len(diameters) != C or len(symmetric) != C or (names is not None and len(names) != C):
            raise ValueError(f"AddAccuracy: expected one model, diameter, symmetry flag (and name) per class, got "
                             f"{C} models, {len(diameters)} diameters, {len(symmetric)} flags"
                             + ("" if names is None else f", {len(names)} names"))
        thresholds = tuple(float(t) for t in thresholds)
        if not thresholds or not all(0 < t <= 1 for t in thresholds):
            raise ValueError(f"thresholds: expected fractions of the diameter in (0, 1], got {list(thresholds)}")
        if not auc_max > 0:
            raise ValueError(f"auc_max: expected > 0 metres, got {auc_max}")
        self.names = tuple(str(n) for n in names) if names is not None else tuple(str(c) for c in range(C))
        self.thresholds = thresholds
        self.auc_max = float(auc_max)
        self.max_chunk_elements = int(max_chunk_elements)
        for c, points in enumerate(model_points):
            p = check_vectors(torch.as_tensor(np.asarray(points, dtype=np.float64)), f"model_points[{c}]")
            if p.ndim != 2 or p.shape[0] < 1:
                raise ValueError(f"model_points[{c}]: expected (M, 3) with M >= 1, got {tuple(p.shape)}")
            self.register_buffer(f"points_{c}", p, persistent=False)
        d = torch.as_tensor(np.asarray(diameters, dtype=np.float64))
        if not bool((d > 0).all()) or not bool(torch.isfinite(d).all()):
            raise ValueError(f"diameters: expected positive metres, got {d.tolist()}")
        self.register_buffer("diameters", d, persistent=False)
        self.register_buffer("symmetric", torch.as_tensor(np.asarray(symmetric, dtype=bool)), persistent=False)
        T = len(thresholds)
        self.add_state("hits", default=torch.zeros(C, T, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(C, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("auc_sum", default=torch.zeros(C, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("auc_last", default=torch.zeros(C, dtype=torch.float64), dist_reduce_fx="max")

    @property
    def num_classes(self) -> int:
        return len(self.names)

    def errors(self, class_index: torch.Tensor, R_pred: torch.Tensor, t_pred: torch.Tensor, R_gt: torch.Tensor,
               t_gt: torch.Tensor) -> torch.Tensor:
        """(B,) float64 ADD or ADD-S (by class) in metres; NaN stays NaN (see :meth:`update`)."""
        out = torch.full(class_index.shape, math.nan, dtype=torch.float64, device=self.diameters.device)
        args = [x.to(device=out.device, dtype=torch.float64) for x in (R_pred, t_pred, R_gt, t_gt)]
        for c in torch.unique(class_index).tolist():
            sel = (class_index == c).nonzero().squeeze(1)
            fn = add_s if bool(self.symmetric[c]) else add
            kwargs = {"max_chunk_elements": self.max_chunk_elements} if fn is add_s else {}
            points = getattr(self, f"points_{c}")
            out[sel] = fn(points, *(a[sel] for a in args), **kwargs)
        return out

    def update(self, class_index: torch.Tensor, R_pred: torch.Tensor | None = None, t_pred: torch.Tensor | None = None,
               R_gt: torch.Tensor | None = None, t_gt: torch.Tensor | None = None, found: torch.Tensor | None = None,
               errors: torch.Tensor | None = None) -> None:
        """Add B targets, by their poses or (``errors``) by their ADD(-S) errors.

        Args:
            class_index: (B,) int class indices 0..C-1 of the targets.
            R_pred, R_gt: (B, 3, 3) estimated and true model -> camera rotations.
            t_pred, t_gt: (B, 3) translations, metres.
            found: (B,) bool, False for targets without an estimate (their R_pred, t_pred are ignored);
                None: every target has one.
            errors: instead of the poses, (B,) ADD(-S) errors in metres (inf or NaN: a failure), e.g. from
                :meth:`errors` after matching estimates to instances.
        """
        class_index = torch.as_tensor(class_index)
        if class_index.ndim != 1 or class_index.is_floating_point() or class_index.dtype == torch.bool:
            raise ValueError(f"class_index: expected a (B,) integer tensor, got {class_index.dtype} "
                             f"{tuple(class_index.shape)}")
        B = class_index.shape[0]
        if B and (int(class_index.min()) < 0 or int(class_index.max()) >= self.num_classes):
            raise ValueError(f"class_index: expected values in 0..{self.num_classes - 1}, got "
                             f"{class_index.unique().tolist()}")
        class_index = class_index.to(device=self.diameters.device, dtype=torch.int64)
        if errors is not None:
            if any(x is not None for x in (R_pred, t_pred, R_gt, t_gt, found)):
                raise ValueError("update: give either the poses or the errors, not both")
            errors = torch.as_tensor(errors, device=class_index.device).to(torch.float64)
            if errors.shape != (B,):
                raise ValueError(f"errors: expected ({B},), got {tuple(errors.shape)}")
            self._add_errors(class_index, errors)
            return
        if any(x is None for x in (R_pred, t_pred, R_gt, t_gt)):
            raise ValueError("update: R_pred, t_pred, R_gt and t_gt are needed (or errors)")
        for x, name in ((R_pred, "R_pred"), (R_gt, "R_gt")):
            if tuple(check_matrices(x, name).shape) != (B, 3, 3):
                raise ValueError(f"{name}: expected ({B}, 3, 3), got {tuple(x.shape)}")
        for x, name in ((t_pred, "t_pred"), (t_gt, "t_gt")):
            if tuple(check_vectors(x, name).shape) != (B, 3):
                raise ValueError(f"{name}: expected ({B}, 3), got {tuple(x.shape)}")
        if found is None:
            found = torch.ones(B, dtype=torch.bool, device=class_index.device)
        found = torch.as_tensor(found, device=class_index.device)
        if found.shape != (B,) or found.dtype != torch.bool:
            raise ValueError(f"found: expected a ({B},) bool tensor, got {found.dtype} {tuple(found.shape)}")
        if B == 0:
            return
        # Missing estimates get the true pose (any finite pose would do) and an infinite error afterwards.
        R_pred = torch.where(found[:, None, None], R_pred.to(R_gt), R_gt)
        t_pred = torch.where(found[:, None], t_pred.to(t_gt), t_gt)
        err = self.errors(class_index, R_pred, t_pred, R_gt, t_gt)
        self._add_errors(class_index, torch.where(found, err, torch.full_like(err, math.inf)))

    def correct(self, class_index: torch.Tensor, errors: torch.Tensor) -> torch.Tensor:
        """(B, T) bool: whether each error (metres, NaN: no estimate) is strictly below each threshold's fraction
        of its class's diameter, the rule the accuracy counts."""
        limits = self.diameters[class_index, None] * torch.tensor(self.thresholds, dtype=torch.float64,
                                                                  device=errors.device)
        return errors[:, None] < limits  # NaN compares False: a failure

    def _add_errors(self, class_index: torch.Tensor, errors: torch.Tensor) -> None:
        errors = torch.where(torch.isnan(errors), torch.full_like(errors, math.inf), errors)
        C = self.num_classes
        self.hits += torch.zeros_like(self.hits).index_add_(0, class_index, self.correct(class_index, errors).double())
        self.count += torch.bincount(class_index, minlength=C).double()
        within = errors <= self.auc_max
        self.auc_sum += torch.zeros(C, dtype=torch.float64, device=errors.device).index_add_(
            0, class_index, torch.where(within, self.auc_max - errors, torch.zeros_like(errors)))
        last = torch.zeros(C, dtype=torch.float64, device=errors.device).scatter_reduce_(
            0, class_index, torch.where(within, errors, torch.zeros_like(errors)), "amax")
        self.auc_last = torch.maximum(self.auc_last, last)

    def compute(self) -> dict[str, torch.Tensor]:
        """``accuracy`` (C, T) and ``mean_accuracy`` (T,) fractions; ``auc`` (C,) and ``mean_auc`` () in [0, 1];
        ``count`` (C,) targets; ``thresholds`` (T,). Classes without targets are NaN and left out of the means
        (all NaN: NaN). (torchmetrics squeezes one-element tensors to scalars: :func:`add_tables` reshapes.)"""
        count = self.count
        has = count > 0
        nan = torch.full_like(count, math.nan)
        accuracy = torch.where(has[:, None], self.hits / count.clamp_min(1)[:, None], nan[:, None])
        auc = torch.where(has, (self.auc_sum + self.auc_last) / (count.clamp_min(1) * self.auc_max), nan)
        mean = accuracy[has].mean(0) if bool(has.any()) else torch.full((len(self.thresholds),), math.nan)
        mean_auc = auc[has].mean() if bool(has.any()) else torch.tensor(math.nan)
        return {"accuracy": accuracy, "mean_accuracy": mean, "auc": auc, "mean_auc": mean_auc, "count": count,
                "thresholds": torch.tensor(self.thresholds, dtype=torch.float64)}


def _fraction(value: float) -> float | None:
    return None if math.isnan(value) else float(value)


def add_tables(result: dict[str, torch.Tensor], names: Sequence[str]) -> dict:
    """The metrics document of an :class:`AddAccuracy` result (plain JSON data; NaN as None).

    Returns:
        ``{"add_s": {name: accuracy, ..., "mean": ...}, "add_s_auc": {...}, "threshold": t, "num_targets":
        {name: n}}`` at the first threshold, plus ``"add_s_by_threshold": {str(t): {...}}`` when several were
        asked for. Accuracies and AUCs are fractions in [0, 1].
    """
    thresholds = result["thresholds"].reshape(-1).tolist()
    acc = result["accuracy"].cpu().reshape(len(names), len(thresholds))
    auc, count = result["auc"].cpu().reshape(len(names)), result["count"].cpu().reshape(len(names))
    mean_acc = result["mean_accuracy"].cpu().reshape(len(thresholds))

    def row(column: int) -> dict[str, float | None]:
        out = {name: _fraction(float(acc[c, column])) for c, name in enumerate(names)}
        out[MEAN] = _fraction(float(mean_acc[column]))
        return out

    doc = {"add_s": row(0),
           "add_s_auc": {**{name: _fraction(float(auc[c])) for c, name in enumerate(names)},
                         MEAN: _fraction(float(result["mean_auc"]))},
           "threshold": thresholds[0],
           "num_targets": {name: int(count[c]) for c, name in enumerate(names)}}
    if len(thresholds) > 1:
        doc["add_s_by_threshold"] = {repr(t): row(k) for k, t in enumerate(thresholds)}
    return doc


def format_add_table(doc: dict) -> str:
    """The per-object ADD(-S) accuracy and AUC (percent) of :func:`add_tables` as a console table."""
    names = [n for n in doc["add_s"] if n != MEAN]
    width = max(len(n) for n in [*names, MEAN, "object"])
    lines = [f"{'object':<{width}}  ADD(-S)<{doc['threshold']:g}d  AUC<10cm  targets"]
    for name in [*names, MEAN]:
        acc, auc = doc["add_s"][name], doc["add_s_auc"][name]
        n = doc["num_targets"].get(name, sum(doc["num_targets"].values()))
        lines.append(f"{name:<{width}}  {'-' if acc is None else f'{100 * acc:.1f}':>13}  "
                     f"{'-' if auc is None else f'{100 * auc:.1f}':>8}  {n:>7}")
    return "\n".join(lines)
