"""NOCS-convention mAP of 3D IoU and of n-degree m-cm pose thresholds, as a torchmetrics ``Metric``.

Matching, gating and AP follow ``docs/evaluation.md`` and reproduce the published NOCS evaluation
(transcribed loop for loop in :mod:`fsnet.metrics.nocs_reference`); this implementation is vectorised:
predictions are processed rank by rank for all (image, class) groups and all thresholds at once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torchmetrics import Metric

from fsnet.constants import CATEGORIES
from fsnet.geometry.iou import iou_3d
from fsnet.geometry.pose_error import rotation_error_deg, translation_error_cm
from fsnet.geometry.symmetry import symmetric_about_y_mask
from fsnet.metrics.nocs_reference import (
    DEGREE_SENTINEL,
    DEGREE_THRESHOLDS,
    IOU_POSE_GATE,
    IOU_THRESHOLDS,
    SHIFT_SENTINEL_CM,
    SHIFT_THRESHOLDS_CM,
)

IOU_MODES: tuple[str, ...] = ("nocs_legacy", "aabb", "exact")
HEADLINE_IOU: dict[str, float] = {"IoU25": 0.25, "IoU50": 0.50, "IoU75": 0.75}
HEADLINE_POSE: dict[str, tuple[float, float]] = {
    "5deg2cm": (5, 2), "5deg5cm": (5, 5), "10deg2cm": (10, 2), "10deg5cm": (10, 5), "10deg10cm": (10, 10),
}
HEADLINE_KEYS: tuple[str, ...] = (*HEADLINE_IOU, *HEADLINE_POSE)
ROW_NAMES: tuple[str, ...] = (*CATEGORIES, "mean")


def _as_array(value, dtype) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=dtype)


SIMILARITY_TOL = 1e-3
"""Largest ``|M^T M / s^2 - I|`` entry accepted for the 3x3 part ``M = sR`` of an ``RTs`` entry (results are
often stored in float32, whose rounding is ~1e-7; a shear or a non-uniform scale gives far more)."""


def _first_bad(values: np.ndarray, bad: np.ndarray) -> str:
    """``"<value> (entry <i>)"`` of the first entry (along axis 0) that ``bad (N,)`` flags."""
    i = int(np.flatnonzero(bad)[0])
    value = values[i]
    shown = f"{value:g}" if np.ndim(value) == 0 else np.array2string(value, precision=4, separator=", ")
    return f"{shown} (entry {i})"


def class_id_problem(cls: np.ndarray) -> str | None:
    """What is wrong with class ids ``(N,)``: each must be a whole number in 1..NUM_CATEGORIES."""
    bad = (cls < 1) | (cls > len(CATEGORIES)) | (cls != np.round(cls))
    if bad.any():
        return f"holds {cls[bad][0]:g}, outside 1..{len(CATEGORIES)}"
    return None


def rt_problem(rt: np.ndarray, tol: float = SIMILARITY_TOL) -> str | None:
    """What is wrong with poses ``(N, 4, 4)``: each must be a similarity transform ``[sR | T; 0 0 0 1]`` with
    ``s > 0`` and ``R`` a rotation (the two NOCS conventions, ``[sR | T]`` and ``[R | T]``, are both)."""
    bottom = np.abs(rt[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1) > 1e-6
    if bottom.any():
        return f"has a last row other than [0, 0, 0, 1]: {_first_bad(rt[:, 3], bottom)}"
    m = rt[:, :3, :3]
    det = np.linalg.det(m)
    if (det <= 0).any():
        return f"has a 3x3 part with non-positive determinant: {_first_bad(det, det <= 0)}"
    gram = np.swapaxes(m, 1, 2) @ m
    s2 = np.trace(gram, axis1=1, axis2=2)[:, None, None] / 3  # s^2 of sR
    off = np.abs(gram / s2 - np.eye(3)).max(axis=(1, 2))
    if (off > tol).any():
        return (f"has a 3x3 part that is not a scaled rotation sR (|M^T M / s^2 - I| = "
                f"{_first_bad(off, off > tol)}, tolerance {tol:g})")
    return None


def scale_problem(scales: np.ndarray) -> str | None:
    """What is wrong with box extents ``(N, 3)``: each must be > 0."""
    bad = (scales <= 0).any(axis=1)
    if bad.any():
        return f"holds extents <= 0: {_first_bad(scales, bad)}; box extents must be > 0"
    return None


def handle_visibility_problem(visible: np.ndarray) -> str | None:
    """What is wrong with handle visibility flags ``(N,)``: each must be 0 or 1."""
    bad = (visible != 0) & (visible != 1)
    if bad.any():
        return f"holds {_first_bad(visible, bad)}, expected 0 or 1"
    return None


VALUE_CHECKS = {"class_ids": class_id_problem, "RTs": rt_problem, "scales": scale_problem,
                "handle_visibility": handle_visibility_problem}
"""Per field, the function saying what is wrong with its (finite, well-shaped) values, or None."""


def check_image(entry: Mapping, keys: Sequence[str], where: str, prefix: str = "") -> dict[str, torch.Tensor]:
    """Validate one image's predictions or targets; returns float64 / long tensors keyed like ``keys``.

    Shapes, lengths and finiteness are checked for every field, then the values with :data:`VALUE_CHECKS`
    (class ids in range, poses that are similarity transforms, extents > 0, handle flags 0 or 1), so that
    nothing the metric cannot evaluate reaches ``compute()``. Errors read ``<where>: field '<name>' <problem>``.

    Args:
        entry: mapping holding ``prefix + key`` for every key.
        keys: among ``class_ids``, ``RTs (N,4,4)``, ``scales (N,3)``, ``scores``, ``handle_visibility``.
        where: what to name in errors (e.g. ``"results/0001.pkl: image 0"``).
        prefix: field-name prefix in ``entry`` (``"pred_"``, ``"gt_"`` in NOCS result files).
    """
    missing = [prefix + k for k in keys if prefix + k not in entry]
    if missing:
        raise ValueError(f"{where}: missing field(s) {missing}")
    out: dict[str, np.ndarray] = {}
    n = None
    for key in keys:
        field = prefix + key
        try:
            t = _as_array(entry[field], np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: field {field!r} is not a numeric array ({err})") from None
        expected = {"RTs": (4, 4), "scales": (3,)}.get(key, ())
        if t.ndim == 0 and not expected:
            t = t.reshape(1)
        if t.size == 0:
            t = t.reshape(0, *expected)
        if t.ndim != 1 + len(expected) or tuple(t.shape[1:]) != expected:
            shape = ", ".join(["N", *map(str, expected)])
            raise ValueError(f"{where}: field {field!r} has shape {tuple(t.shape)}, expected ({shape})")
        if n is None:
            n = t.shape[0]
        elif t.shape[0] != n:
            raise ValueError(f"{where}: field {field!r} has {t.shape[0]} entries but "
                             f"{prefix + keys[0]!r} has {n}")
        if not np.isfinite(t).all():
            raise ValueError(f"{where}: field {field!r} holds NaN or infinite values")
        out[key] = t
    for key, check in VALUE_CHECKS.items():
        if key in out and len(out[key]):
            problem = check(out[key])
            if problem:
                raise ValueError(f"{where}: field {prefix + key!r} {problem}")
    return {k: torch.from_numpy(v.astype(np.int64) if k in ("class_ids", "handle_visibility") else v)
            for k, v in out.items()}


PRED_KEYS: tuple[str, ...] = ("class_ids", "RTs", "scales", "scores")
TARGET_KEYS: tuple[str, ...] = ("class_ids", "RTs", "scales", "handle_visibility")


class NocsPoseMAP(Metric):
    """mAP over 3D IoU and pose thresholds, NOCS rules, on the full grids.

    ``update(preds, targets)`` takes one dict per image. ``preds[i]``: ``RTs (P,4,4)`` (``[sR|T]`` or
    ``[R|T]``, metres), ``scales (P,3)`` (box extents so that the box is ``RTs`` applied to the corners of
    ``scales``), ``class_ids (P,)`` in 1..6, ``scores (P,)``. ``targets[i]``: ``RTs (G,4,4)``,
    ``scales (G,3)``, ``class_ids (G,)``, optional ``handle_visibility (G,)`` (mugs; default visible).

    ``compute()`` returns ``iou_ap (7, 101)`` over IoU thresholds 0..1 by 0.01, ``pose_ap (7, 62, 22)`` over
    degrees 0..60 (+360) and cm 0..10 by 0.5 (+100); rows are the 6 classes in NOCS order then their mean.
    A class without ground truth gets NaN (AP 0 when it also has no prediction), as the NOCS script does.

    Args:
        iou_mode: ``nocs_legacy`` (the published, defective box IoU), ``aabb`` or ``exact``.
    """

    full_state_update = False
    higher_is_better = True

    def __init__(self, iou_mode: str = "nocs_legacy", **kwargs) -> None:
        super().__init__(**kwargs)
        if iou_mode not in IOU_MODES:
            raise ValueError(f"iou_mode must be one of {IOU_MODES}, got {iou_mode!r}")
        self.iou_mode = iou_mode
        for name in ("pred_rt", "pred_scale", "pred_class", "pred_score", "pred_count",
                     "gt_rt", "gt_scale", "gt_class", "gt_handle", "gt_count"):
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def update(self, preds: Sequence[Mapping], targets: Sequence[Mapping]) -> None:
        if len(preds) != len(targets):
            raise ValueError(f"got {len(preds)} prediction dicts but {len(targets)} target dicts")
        for i, (pred, target) in enumerate(zip(preds, targets, strict=True)):
            p = check_image(pred, PRED_KEYS, f"image {i} (preds)")
            target = dict(target)
            if "handle_visibility" not in target:
                target["handle_visibility"] = np.ones(len(np.asarray(target.get("class_ids", []))), np.int64)
            g = check_image(target, TARGET_KEYS, f"image {i} (targets)")
            device = self.pred_count[0].device if self.pred_count else self.device
            self.pred_rt.append(p["RTs"].to(device))
            self.pred_scale.append(p["scales"].to(device))
            self.pred_class.append(p["class_ids"].to(device))
            self.pred_score.append(p["scores"].to(device))
            self.pred_count.append(torch.tensor([len(p["class_ids"])], device=device))
            self.gt_rt.append(g["RTs"].to(device))
            self.gt_scale.append(g["scales"].to(device))
            self.gt_class.append(g["class_ids"].to(device))
            self.gt_handle.append(g["handle_visibility"].to(device))
            self.gt_count.append(torch.tensor([len(g["class_ids"])], device=device))

    def _cat(self, name: str, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        value = getattr(self, name)
        if isinstance(value, torch.Tensor):  # already concatenated by a DDP sync
            return value.cpu()
        return torch.cat(value).cpu() if value else torch.zeros((0, *shape), dtype=dtype)

    def compute(self) -> dict[str, torch.Tensor]:
        f64, i64 = torch.float64, torch.long
        return evaluate_flat(
            self._cat("pred_rt", (4, 4), f64), self._cat("pred_scale", (3,), f64),
            self._cat("pred_class", (), i64), self._cat("pred_score", (), f64), self._cat("pred_count", (), i64),
            self._cat("gt_rt", (4, 4), f64), self._cat("gt_scale", (3,), f64), self._cat("gt_class", (), i64),
            self._cat("gt_handle", (), i64), self._cat("gt_count", (), i64), self.iou_mode)


def _ap_rows(matched: np.ndarray, scores: np.ndarray, num_gt: int) -> np.ndarray:
    """NOCS all-point AP for every row of ``matched (R, N)`` sharing ``scores (N,)``."""
    order = np.argsort(scores)[::-1]
    hits = np.cumsum(matched[:, order], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        precision = hits / (np.arange(hits.shape[1]) + 1)
        recall = hits.astype(np.float32) / num_gt  # float32, as the NOCS script
    rows = matched.shape[0]
    precision = np.concatenate([np.zeros((rows, 1)), precision, np.zeros((rows, 1))], axis=1)
    recall = np.concatenate([np.zeros((rows, 1)), recall, np.ones((rows, 1))], axis=1)
    precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    step = recall[:, 1:] - recall[:, :-1]
    changed = recall[:, 1:] != recall[:, :-1]
    return np.where(changed, step * precision[:, 1:], 0.0).sum(axis=1)


def _first_free(values: torch.Tensor) -> torch.Tensor:
    """Index of the maximum along the last dim, ties to the HIGHEST index (as ``argsort()[::-1]``)."""
    n = values.shape[-1]
    return n - 1 - torch.argmax(values.flip(-1), dim=-1)


def evaluate_flat(pred_rt, pred_scale, pred_class, pred_score, pred_count,
                  gt_rt, gt_scale, gt_class, gt_handle, gt_count, iou_mode: str) -> dict[str, torch.Tensor]:
    """Vectorised NOCS evaluation of flat per-object tensors; ``*_count (I,)`` objects per image, in order."""
    n_img = len(pred_count)
    if len(gt_count) != n_img:
        raise ValueError(f"{n_img} images of predictions but {len(gt_count)} of ground truth")
    n_cls = len(CATEGORIES)
    degrees = torch.tensor([*DEGREE_THRESHOLDS, DEGREE_SENTINEL], dtype=torch.float64)
    shifts = torch.tensor([*SHIFT_THRESHOLDS_CM, SHIFT_SENTINEL_CM], dtype=torch.float64)
    iou_thr = torch.tensor(IOU_THRESHOLDS, dtype=torch.float64)
    gate = IOU_THRESHOLDS.index(IOU_POSE_GATE)

    # Group every object by (image, class); predictions ranked by score within a group.
    p_img = np.repeat(np.arange(n_img), pred_count.numpy())
    g_img = np.repeat(np.arange(n_img), gt_count.numpy())
    p_key = p_img * n_cls + pred_class.numpy() - 1
    g_key = g_img * n_cls + gt_class.numpy() - 1
    p_idx = np.arange(len(p_key))
    # Ties in score: later index first, as numpy's argsort()[::-1] does on the small per-image arrays.
    p_order = np.lexsort((-p_idx, -pred_score.numpy(), p_key))
    g_order = np.argsort(g_key, kind="stable")
    keys, group_of = np.unique(np.concatenate([p_key, g_key]), return_inverse=True)
    p_group = group_of[: len(p_key)][p_order]
    g_group = group_of[len(p_key):][g_order]
    n_groups = len(keys)
    p_per = np.bincount(p_group, minlength=n_groups)
    g_per = np.bincount(g_group, minlength=n_groups)
    p_start = np.concatenate([[0], np.cumsum(p_per)[:-1]])
    g_start = np.concatenate([[0], np.cumsum(g_per)[:-1]])
    p_rank = np.arange(len(p_group)) - p_start[p_group]
    g_slot = np.arange(len(g_group)) - g_start[g_group]
    p_max, g_max = int(p_per.max(initial=0)), int(g_per.max(initial=0))

    # All (prediction, ground truth) pairs that share a group.
    pairs_per_pred = g_per[p_group]
    pair_p = np.repeat(np.arange(len(p_group)), pairs_per_pred)
    offset = np.arange(len(pair_p)) - np.repeat(np.cumsum(pairs_per_pred) - pairs_per_pred, pairs_per_pred)
    pair_g = g_start[p_group[pair_p]] + offset
    sp, sg = torch.as_tensor(p_order[pair_p]), torch.as_tensor(g_order[pair_g])
    cls_of_pair = gt_class[sg]
    symmetric = symmetric_about_y_mask(cls_of_pair, handle_visible=gt_handle[sg])
    cell = (torch.as_tensor(p_group[pair_p]), torch.as_tensor(p_rank[pair_p]), torch.as_tensor(g_slot[pair_g]))

    overlaps = torch.full((n_groups, p_max, g_max), -1.0, dtype=torch.float64)
    if len(pair_p):
        iou = iou_3d(pred_rt[sp], pred_scale[sp], gt_rt[sg], gt_scale[sg], mode=iou_mode, symmetric=symmetric)
        overlaps[cell] = iou.float().double()  # the NOCS script stores overlaps as float32
    p_valid = torch.zeros((n_groups, p_max), dtype=torch.bool)
    p_valid[torch.as_tensor(p_group), torch.as_tensor(p_rank)] = True
    g_valid = torch.zeros((n_groups, g_max), dtype=torch.bool)
    g_valid[torch.as_tensor(g_group), torch.as_tensor(g_slot)] = True

    # Greedy IoU matching, all groups and thresholds at once: best still-free ground truth, IoU > threshold.
    # A spare last column absorbs the "no match" writes, so taken flags are set with one scatter.
    n_thr = len(iou_thr)
    gt_taken = torch.zeros((n_groups, n_thr, g_max + 1), dtype=torch.bool)
    iou_match = torch.zeros((n_groups, n_thr, p_max), dtype=torch.bool)
    for rank in range(p_max if g_max else 0):
        rows = torch.nonzero(p_valid[:, rank]).flatten()
        taken = gt_taken[rows]
        row = overlaps[rows, rank, None, :].expand(-1, n_thr, -1)
        free = torch.where(taken[..., :g_max], torch.full_like(row, -2.0), row)
        choice = _first_free(free)
        hit = free.gather(-1, choice[..., None])[..., 0] > iou_thr
        iou_match[rows, :, rank] = hit
        gt_taken[rows] = taken.scatter_(-1, torch.where(hit, choice, g_max)[..., None], True)
    gt_taken = gt_taken[..., :g_max]

    # Pose errors of every pair; matching among those matched at the IoU gate, closest (deg + cm) first.
    deg = torch.full((n_groups, p_max, g_max), float("inf"), dtype=torch.float64)
    cm = deg.clone()
    if len(pair_p):
        deg[cell] = rotation_error_deg(pred_rt[sp, :3, :3], gt_rt[sg, :3, :3], symmetric=symmetric)
        cm[cell] = translation_error_cm(pred_rt[sp, :3, 3], gt_rt[sg, :3, 3])
    p_keep = iou_match[:, gate, :]
    g_keep = gt_taken[:, gate, :]
    pose_match = torch.zeros((n_groups, len(degrees), len(shifts), p_max), dtype=torch.bool)
    n_keep_p, n_keep_g = p_keep.sum(-1), g_keep.sum(-1)
    active = (n_keep_p > 0) & (n_keep_g > 0)
    # Groups are processed in buckets of equal kept-ground-truth count k, on compacted (kept-only) columns,
    # so the (groups, degrees, shifts, k) work tensors stay as small as the data allows.
    for k in torch.unique(n_keep_g[active]).tolist():
        idx = torch.nonzero(active & (n_keep_g == k)).flatten()
        g_cols = torch.argsort((~g_keep[idx]).to(torch.int8), dim=-1, stable=True)[:, :k]
        n_p = int(n_keep_p[idx].max())
        p_rows = torch.argsort((~p_keep[idx]).to(torch.int8), dim=-1, stable=True)[:, :n_p]
        sub_deg = deg[idx[:, None, None], p_rows[:, :, None], g_cols[:, None, :]]
        sub_cm = cm[idx[:, None, None], p_rows[:, :, None], g_cols[:, None, :]]
        # Each prediction walks the kept ground truths from closest (deg + cm) to farthest; ties: lower index.
        walk_rank = torch.argsort(torch.argsort(sub_deg + sub_cm, dim=-1, stable=True), dim=-1)
        taken_all = torch.zeros((len(idx), len(degrees), len(shifts), k + 1), dtype=torch.bool)
        for j in range(n_p):
            rows = torch.nonzero(n_keep_p[idx] > j).flatten()
            taken = taken_all[rows]
            cand = ((sub_deg[rows, j][:, None, None, :] <= degrees[None, :, None, None])
                    & (sub_cm[rows, j][:, None, None, :] <= shifts[None, None, :, None]) & ~taken[..., :k])
            order = torch.where(cand, walk_rank[rows, j][:, None, None, :], k)
            best = order.min(-1)
            hit = best.values < k
            pose_match[idx[rows], :, :, p_rows[rows, j]] = hit
            taken_all[rows] = taken.scatter_(-1, torch.where(hit, best.indices, k)[..., None], True)

    # AP per class over the pooled predictions (image order, then score order, as the NOCS script pools).
    iou_ap = np.zeros((n_cls + 1, n_thr))
    pose_ap = np.zeros((n_cls + 1, len(degrees), len(shifts)))
    group_cls = keys % n_cls
    scores_sorted = pred_score.numpy()[p_order]
    gt_per_class = np.bincount(gt_class.numpy() - 1, minlength=n_cls)
    iou_match_np, pose_match_np, g_keep_np = iou_match.numpy(), pose_match.numpy(), g_keep.numpy()
    p_keep_np = p_keep.numpy()
    for c in range(n_cls):
        sel = np.nonzero(group_cls[p_group] == c)[0]
        grp, rnk = p_group[sel], p_rank[sel]
        iou_ap[c] = _ap_rows(iou_match_np[grp, :, rnk].T, scores_sorted[sel], int(gt_per_class[c]))
        kept = p_keep_np[grp, rnk]
        grp, rnk = grp[kept], rnk[kept]
        matched = pose_match_np[grp, :, :, rnk].reshape(len(grp), len(degrees) * len(shifts)).T
        num_gt = int(g_keep_np[group_cls == c].sum())
        pose_ap[c] = _ap_rows(matched, scores_sorted[sel][kept], num_gt).reshape(len(degrees), len(shifts))
    iou_ap[-1] = iou_ap[:-1].mean(axis=0)
    pose_ap[-1] = pose_ap[:-1].mean(axis=0)
    return {"iou_ap": torch.from_numpy(iou_ap), "pose_ap": torch.from_numpy(pose_ap),
            "iou_thresholds": iou_thr, "degree_thresholds": degrees, "shift_thresholds_cm": shifts}


def headline(result: Mapping[str, torch.Tensor]) -> dict[str, dict[str, float]]:
    """Headline values ``{metric: {class or 'mean': AP in [0, 1] (NaN if undefined)}}`` from ``compute()``."""
    table: dict[str, dict[str, float]] = {}
    iou_thr = [round(float(t), 6) for t in result["iou_thresholds"]]
    degrees = [float(d) for d in result["degree_thresholds"]]
    shifts = [float(s) for s in result["shift_thresholds_cm"]]
    for key, thr in HEADLINE_IOU.items():
        column = result["iou_ap"][:, iou_thr.index(thr)]
        table[key] = {name: float(v) for name, v in zip(ROW_NAMES, column, strict=True)}
    for key, (d, s) in HEADLINE_POSE.items():
        column = result["pose_ap"][:, degrees.index(d), shifts.index(s)]
        table[key] = {name: float(v) for name, v in zip(ROW_NAMES, column, strict=True)}
    return table


def format_table(table: Mapping[str, Mapping[str, float]]) -> str:
    """The headline table as text: rows classes and mean, columns the metrics, in percent."""
    keys = list(table)
    lines = [f"{'class':<8}" + "".join(f"{k:>11}" for k in keys)]
    for name in ROW_NAMES:
        cells = "".join(f"{100 * table[k][name]:>11.1f}" if table[k][name] == table[k][name] else f"{'n/a':>11}"
                        for k in keys)
        lines.append(f"{name:<8}" + cells)
    return "\n".join(lines)


def format_tables(tables: Mapping[str, Mapping[str, Mapping[str, float]]], split: str, boxes: str) -> str:
    """Headline tables of several IoU modes as ``fsnet-train`` and ``fsnet-eval`` print them.

    Args:
        tables: ``{iou mode: headline table}``.
        split: the split evaluated (``test``).
        boxes: where the 2D boxes came from (``ground-truth``, ``detector``).
    """
    return "\n\n".join(f"{split} split, {boxes} boxes, IoU mode {mode} (AP in percent)\n{format_table(table)}"
                       for mode, table in tables.items())
