"""COCO-style 2D box mAP of the detector, as a torchmetrics ``Metric`` (torchvision-free).

``DetectionMAP`` takes the inputs of torchmetrics' ``MeanAveragePrecision`` (one dict per image: ``boxes``
xyxy pixels, ``scores``, ``labels``) and reproduces pycocotools' ``COCOeval`` (``iouType="bbox"``, area
range "all", ``maxDets[-1] = max_detections``):

* per image and class, detections are ranked by score (descending, stable: input order on ties) and only
  the first ``max_detections`` are evaluated (COCO applies ``maxDets`` per image *and* class);
* matching, for every IoU threshold t: detections in rank order each take, among the still unmatched
  ground truths of their image and class, the one of highest IoU (the last one in input order on ties),
  if that IoU is >= min(t, 1 - 1e-10);
* per class, all its detections over all images are sorted by score (stable: image order, then rank), and
  precision ``tp / (tp + fp + eps)`` and recall ``tp / num_gt`` are accumulated; precision is made
  non-increasing from the right and read at the 101 recall points ``linspace(0, 1, 101)`` with
  ``searchsorted(side="left")``, 0 past the largest recall; AP is the mean of these 101 values;
* a class with ground truth but no detection has AP 0; a class without ground truth has AP NaN and is left
  out of the means (``classes_present`` says which are in).

Not handled (this data has none): crowd regions, ``ignore`` flags and area ranges other than "all".
Box IoU is computed in float64 with the operation order of pycocotools, so results agree with it to
rounding.

State design (works with DDP "cat" gathering): every update appends, per image, one tensor per field
(``pred_boxes (N, 4)``, ``pred_scores (N,)``, ``pred_labels (N,)``, ``gt_boxes (G, 4)``, ``gt_labels (G,)``)
and one count tensor (``pred_count (1,) = N``, ``gt_count (1,) = G``). No image id is stored: at compute
time the counts, concatenated in the same order as the fields, split the flat tensors back into images,
and image ids are positions in that order. A DDP gather concatenates every list state rank by rank, so the
fields and the counts stay aligned and ids stay unique across ranks and update calls. The only effect of
the gathering order is on ties in score between images (broken by image order), as in COCOeval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torchmetrics import Metric

from fsnet.constants import CATEGORIES, NUM_CATEGORIES

RECALL_THRESHOLDS: np.ndarray = np.linspace(0.0, 1.00, 101, endpoint=True)
"""The 101 recall points of COCOeval."""

DEFAULT_IOU_THRESHOLDS: tuple[float, ...] = tuple(np.linspace(0.5, 0.95, 10, endpoint=True).tolist())
"""0.50:0.05:0.95, the values of COCOeval (``np.linspace``, so 0.5 and 0.75 are exact)."""

_PRED_FIELDS: tuple[str, ...] = ("boxes", "scores", "labels")
_TARGET_FIELDS: tuple[str, ...] = ("boxes", "labels")


def _field(entry: Mapping, key: str, where: str) -> torch.Tensor:
    if key not in entry:
        raise ValueError(f"{where}: missing key {key!r}")
    value = entry[key]
    try:
        t = value.detach() if isinstance(value, torch.Tensor) else torch.as_tensor(np.asarray(value))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {key!r} is not a numeric array ({err})") from None
    return t


def _check_image(entry: Mapping, fields: Sequence[str], where: str, num_classes: int) -> dict[str, torch.Tensor]:
    """Validate one image's predictions or targets; returns float64 boxes/scores and int64 labels."""
    if not isinstance(entry, Mapping):
        raise ValueError(f"{where}: expected a dict, got {type(entry).__name__}")
    boxes = _field(entry, "boxes", where)
    if boxes.numel() == 0:
        boxes = boxes.reshape(0, 4)
    if boxes.dim() != 2 or boxes.shape[1] != 4:
        raise ValueError(f"{where}: 'boxes' must have shape (N, 4) xyxy, got {tuple(boxes.shape)}")
    n = boxes.shape[0]
    boxes = boxes.to(torch.float64)
    if not torch.isfinite(boxes).all():
        raise ValueError(f"{where}: 'boxes' holds NaN or infinite values")
    if (boxes[:, 2] < boxes[:, 0]).any() or (boxes[:, 3] < boxes[:, 1]).any():
        raise ValueError(f"{where}: 'boxes' has a box with x2 < x1 or y2 < y1 (expected xyxy)")
    out = {"boxes": boxes}
    for key in fields[1:]:
        t = _field(entry, key, where)
        if t.dim() == 0 or t.numel() == 0:
            t = t.reshape(-1)
        if t.shape != (n,):
            raise ValueError(f"{where}: {key!r} must have shape ({n},) to match 'boxes', got {tuple(t.shape)}")
        if key == "labels":
            if t.is_floating_point() and (t != t.round()).any():
                raise ValueError(f"{where}: 'labels' must be integer class indices, got non-integer values")
            t = t.to(torch.int64)
            bad = (t < 0) | (t >= num_classes)
            if bad.any():
                raise ValueError(f"{where}: label {int(t[bad][0])} outside 0..{num_classes - 1}")
        else:
            t = t.to(torch.float64)
            if not torch.isfinite(t).all():
                raise ValueError(f"{where}: {key!r} holds NaN or infinite values")
        out[key] = t
    return out


def _paired_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of aligned xyxy float64 pairs ``(P, 4)``, with the arithmetic of pycocotools' ``bbIou``."""
    w = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    overlap = (w > 0) & (h > 0)
    inter = w * h
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.where(overlap, inter / np.where(overlap, union, 1.0), 0.0)


def _segments(keys: np.ndarray) -> np.ndarray:
    """Position of each element of sorted ``keys`` within its run of equal keys."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    start = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    run = np.repeat(start, np.diff(np.r_[start, len(keys)]))
    return np.arange(len(keys)) - run


def _match(pair_det: np.ndarray, pair_gt: np.ndarray, pair_iou: np.ndarray, det_rank: np.ndarray,
           num_det: int, num_gt: int, thresholds: np.ndarray) -> np.ndarray:
    """Greedy COCO matching for all (image, class) groups and thresholds at once, rank by rank.

    Args:
        pair_det, pair_gt, pair_iou: (P,) every (detection, ground truth) pair of a group and its IoU.
        det_rank: (D,) rank of each detection in its group.
        thresholds: (T,) IoU thresholds.

    Returns:
        (T, D) bool: detection matched at threshold t.
    """
    n_thr = len(thresholds)
    matched = torch.zeros((n_thr, num_det), dtype=torch.bool)
    if len(pair_det) == 0:
        return matched.numpy()
    effective = torch.as_tensor(np.minimum(thresholds, 1 - 1e-10))[:, None]
    taken = torch.zeros((n_thr, num_gt), dtype=torch.bool)
    # Detections of one rank belong to distinct groups, hence have disjoint ground truths: one rank at a
    # time, all its detections are matched in parallel. Local index of a detection among those of its rank:
    det_by_rank = np.argsort(det_rank, kind="stable")
    local = np.empty(num_det, dtype=np.int64)
    local[det_by_rank] = _segments(det_rank[det_by_rank])
    pair_rank = det_rank[pair_det]
    pair_order = np.argsort(pair_rank, kind="stable")
    bounds = np.flatnonzero(np.r_[True, np.diff(pair_rank[pair_order]) != 0, True])
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        sel = pair_order[lo:hi]
        dets = torch.as_tensor(pair_det[sel])
        d_local = torch.as_tensor(local[pair_det[sel]])
        gts = torch.as_tensor(pair_gt[sel])
        n_local = int(d_local.max()) + 1
        index = d_local[None, :].expand(n_thr, -1)
        iou = torch.as_tensor(pair_iou[sel])[None, :].expand(n_thr, -1)
        free = torch.where(taken[:, gts], torch.full_like(iou, -2.0), iou)
        best_iou = torch.full((n_thr, n_local), -3.0, dtype=torch.float64).scatter_reduce(1, index, free, "amax")
        # among equal best IoUs, the last ground truth in input order (pycocotools replaces on ties)
        candidate = torch.where(free == best_iou.gather(1, index), gts[None, :], -1)
        best_gt = torch.full((n_thr, n_local), -1, dtype=torch.long).scatter_reduce(1, index, candidate, "amax")
        hit = best_iou >= effective
        t_idx, l_idx = torch.nonzero(hit, as_tuple=True)
        taken[t_idx, best_gt[t_idx, l_idx]] = True
        det_of_local = torch.zeros(n_local, dtype=torch.long).scatter_(0, d_local, dets)
        matched[t_idx, det_of_local[l_idx]] = True
    return matched.numpy()


def _average_precision(matched: np.ndarray, num_gt: int) -> np.ndarray:
    """COCO 101-point AP per threshold of detections ``matched (T, D)`` already sorted by score."""
    n_thr, n_det = matched.shape
    if n_det == 0:
        return np.zeros(n_thr)
    tp = np.cumsum(matched, axis=1).astype(np.float64)
    fp = np.cumsum(~matched, axis=1).astype(np.float64)
    recall = tp / num_gt
    precision = tp / (fp + tp + np.spacing(1))
    precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    at = torch.searchsorted(torch.as_tensor(np.ascontiguousarray(recall)),
                            torch.as_tensor(RECALL_THRESHOLDS)[None, :].expand(n_thr, -1).contiguous(),
                            side="left").numpy()
    padded = np.concatenate([precision, np.zeros((n_thr, 1))], axis=1)
    return padded[np.arange(n_thr)[:, None], np.minimum(at, n_det)].mean(axis=1)


def coco_box_ap(pred_boxes: torch.Tensor, pred_scores: torch.Tensor, pred_labels: torch.Tensor,
                pred_count: torch.Tensor, gt_boxes: torch.Tensor, gt_labels: torch.Tensor, gt_count: torch.Tensor,
                num_classes: int, iou_thresholds: Sequence[float],
                max_detections: int) -> tuple[np.ndarray, np.ndarray]:
    """COCO box AP of flat per-object tensors; objects of image i follow those of image i - 1.

    Args:
        pred_boxes: (P, 4) xyxy; pred_scores, pred_labels: (P,); pred_count: (I,) detections per image.
        gt_boxes: (G, 4) xyxy; gt_labels: (G,); gt_count: (I,) ground truths per image.
        num_classes: C; labels are 0..C-1.
        iou_thresholds: T IoU thresholds.
        max_detections: detections kept per image and class (highest scores).

    Returns:
        ``ap (C, T)`` float64 (NaN for a class without ground truth) and ``num_gt (C,)`` int64.
    """
    n_img = len(pred_count)
    if len(gt_count) != n_img:
        raise ValueError(f"{n_img} images of predictions but {len(gt_count)} of targets")
    thresholds = np.asarray(iou_thresholds, dtype=np.float64)
    p_boxes, p_scores, p_labels = (t.cpu().numpy() for t in (pred_boxes, pred_scores, pred_labels))
    g_boxes, g_labels = gt_boxes.cpu().numpy(), gt_labels.cpu().numpy()
    p_img = np.repeat(np.arange(n_img), pred_count.cpu().numpy())
    g_img = np.repeat(np.arange(n_img), gt_count.cpu().numpy())
    if len(p_img) != len(p_scores) or len(g_img) != len(g_labels):
        raise ValueError("per-image counts do not add up to the number of stored objects")

    # Rank detections in their (image, class) group by score (stable), keep the first max_detections.
    p_key = p_img * num_classes + p_labels
    order = np.lexsort((np.arange(len(p_key)), -p_scores, p_key))
    rank = _segments(p_key[order])
    det = order[rank < max_detections]
    det_rank, det_key = rank[rank < max_detections], p_key[det]

    # Every (detection, ground truth) pair of a group; ground truths keep their input order.
    g_key = g_img * num_classes + g_labels
    g_order = np.argsort(g_key, kind="stable")
    g_sorted = g_key[g_order]
    start = np.searchsorted(g_sorted, det_key, side="left")
    count = np.searchsorted(g_sorted, det_key, side="right") - start
    pair_det = np.repeat(np.arange(len(det)), count)
    offset = np.arange(len(pair_det)) - np.repeat(np.cumsum(count) - count, count)
    pair_gt = g_order[np.repeat(start, count) + offset]
    pair_iou = _paired_iou(p_boxes[det[pair_det]], g_boxes[pair_gt])
    matched = _match(pair_det, pair_gt, pair_iou, det_rank, len(det), len(g_labels), thresholds)

    # Precision / recall per class over all images: by score, ties by image then rank (COCOeval's order).
    d_cls, d_img, d_score = p_labels[det], p_img[det], p_scores[det]
    by_class = np.lexsort((det_rank, d_img, -d_score, d_cls))
    bounds = np.searchsorted(d_cls[by_class], np.arange(num_classes + 1), side="left")
    num_gt = np.bincount(g_labels, minlength=num_classes).astype(np.int64)
    ap = np.full((num_classes, len(thresholds)), np.nan)
    for c in np.flatnonzero(num_gt):
        ap[c] = _average_precision(matched[:, by_class[bounds[c]:bounds[c + 1]]], int(num_gt[c]))
    return ap, num_gt


class DetectionMAP(Metric):
    """COCO-style box mAP (pycocotools ``COCOeval`` rules, see the module docstring), torchvision-free.

    ``update(preds, target)`` takes one dict per image, as torchmetrics' ``MeanAveragePrecision``:
    ``preds[i]``: ``boxes (N, 4)`` xyxy pixels, ``scores (N,)``, ``labels (N,)`` int in 0..num_classes-1;
    ``target[i]``: ``boxes (G, 4)``, ``labels (G,)``.

    ``compute()`` returns float32 tensors: ``map`` (mean over the IoU thresholds and over the classes with
    ground truth), ``map_50``, ``map_75`` (at IoU 0.5 / 0.75, evaluated even when not among
    ``iou_thresholds``), ``map_per_class (C,)`` (mean over thresholds, NaN without ground truth),
    ``map_50_per_class (C,)``, and ``classes_present (C,)`` bool (classes with ground truth). The means are
    NaN when no class has ground truth.

    Args:
        num_classes: C.
        iou_thresholds: IoU thresholds in [0, 1]; default 0.50:0.05:0.95 (10 values).
        max_detections: detections evaluated per image and class (highest scores), COCO's ``maxDets``.
        class_names: C names, for :func:`format_table`; default the NOCS categories when C = 6, else "0".."C-1".
        **kwargs: passed to ``torchmetrics.Metric``.
    """

    full_state_update = False
    higher_is_better = True
    is_differentiable = False

    def __init__(self, num_classes: int = NUM_CATEGORIES, iou_thresholds: Sequence[float] | None = None,
                 max_detections: int = 100, class_names: Sequence[str] | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        if isinstance(num_classes, bool) or int(num_classes) != num_classes or num_classes < 1:
            raise ValueError(f"num_classes must be a positive integer, got {num_classes!r}")
        if isinstance(max_detections, bool) or int(max_detections) != max_detections or max_detections < 1:
            raise ValueError(f"max_detections must be a positive integer, got {max_detections!r}")
        thresholds = DEFAULT_IOU_THRESHOLDS if iou_thresholds is None else tuple(float(t) for t in iou_thresholds)
        if not thresholds or not all(0.0 <= t <= 1.0 for t in thresholds):
            raise ValueError(f"iou_thresholds must be a non-empty sequence of values in [0, 1], got {iou_thresholds}")
        if class_names is None:
            class_names = CATEGORIES if num_classes == NUM_CATEGORIES else [str(i) for i in range(num_classes)]
        if len(class_names) != num_classes:
            raise ValueError(f"class_names has {len(class_names)} names, expected num_classes = {num_classes}")
        self.num_classes = int(num_classes)
        self.max_detections = int(max_detections)
        self.iou_thresholds = thresholds
        self.class_names = tuple(str(n) for n in class_names)
        for name in ("pred_boxes", "pred_scores", "pred_labels", "pred_count", "gt_boxes", "gt_labels", "gt_count"):
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def update(self, preds: Sequence[Mapping], target: Sequence[Mapping]) -> None:
        """Add images; see the class docstring for the dict fields. Raises ``ValueError`` on bad input."""
        if not isinstance(preds, Sequence) or not isinstance(target, Sequence):
            raise ValueError(f"preds and target must be lists of dicts, got {type(preds).__name__} and "
                             f"{type(target).__name__}")
        if len(preds) != len(target):
            raise ValueError(f"got {len(preds)} prediction dicts but {len(target)} target dicts")
        checked = [(_check_image(p, _PRED_FIELDS, f"image {i} (preds)", self.num_classes),
                    _check_image(t, _TARGET_FIELDS, f"image {i} (target)", self.num_classes))
                   for i, (p, t) in enumerate(zip(preds, target, strict=True))]
        device = self.device
        for p, t in checked:  # appended only once every image is valid
            self.pred_boxes.append(p["boxes"].to(device))
            self.pred_scores.append(p["scores"].to(device))
            self.pred_labels.append(p["labels"].to(device))
            self.pred_count.append(torch.tensor([len(p["labels"])], device=device))
            self.gt_boxes.append(t["boxes"].to(device))
            self.gt_labels.append(t["labels"].to(device))
            self.gt_count.append(torch.tensor([len(t["labels"])], device=device))

    def _flat(self, name: str, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        value = getattr(self, name)
        if isinstance(value, torch.Tensor):  # already concatenated by a DDP sync
            return value.cpu().to(dtype).reshape(-1, *shape)
        if not value:
            return torch.zeros((0, *shape), dtype=dtype)
        return torch.cat([v.cpu().to(dtype).reshape(-1, *shape) for v in value])

    def compute(self) -> dict[str, torch.Tensor]:
        """COCO box mAP of everything added since the last reset (keys in the class docstring)."""
        extra = [t for t in (0.5, 0.75) if not any(math.isclose(t, u, abs_tol=1e-12) for u in self.iou_thresholds)]
        thresholds = (*self.iou_thresholds, *extra)
        f64, i64 = torch.float64, torch.int64
        ap, num_gt = coco_box_ap(
            self._flat("pred_boxes", (4,), f64), self._flat("pred_scores", (), f64),
            self._flat("pred_labels", (), i64), self._flat("pred_count", (), i64),
            self._flat("gt_boxes", (4,), f64), self._flat("gt_labels", (), i64), self._flat("gt_count", (), i64),
            self.num_classes, thresholds, self.max_detections)

        def at(value: float) -> np.ndarray:
            return ap[:, next(i for i, t in enumerate(thresholds) if math.isclose(t, value, abs_tol=1e-12))]

        present = num_gt > 0
        per_class = ap[:, : len(self.iou_thresholds)].mean(axis=1)

        def mean(values: np.ndarray) -> float:
            return float(values[present].mean()) if present.any() else float("nan")

        out = {"map": mean(per_class), "map_50": mean(at(0.5)), "map_75": mean(at(0.75)),
               "map_per_class": per_class, "map_50_per_class": at(0.5)}
        result = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in out.items()}
        result["classes_present"] = torch.as_tensor(present)
        return result


def format_table(results: Mapping[str, torch.Tensor], class_names: Sequence[str]) -> str:
    """Plain-text table of :meth:`DetectionMAP.compute` results: AP50 and AP50:95 in percent, per class + mean.

    Args:
        results: the dict returned by ``DetectionMAP.compute``.
        class_names: one name per class (e.g. ``metric.class_names``).

    Returns:
        The table; classes without ground truth show ``-``.
    """
    per50 = torch.as_tensor(results["map_50_per_class"]).tolist()
    per = torch.as_tensor(results["map_per_class"]).tolist()
    if len(per) != len(class_names) or len(per50) != len(class_names):
        raise ValueError(f"results hold {len(per)} classes but class_names has {len(class_names)}")

    def pct(v: float) -> str:
        return "-" if math.isnan(v) else f"{100 * v:.1f}"

    rows = [(str(n), pct(a50), pct(a)) for n, a50, a in zip(class_names, per50, per, strict=True)]
    rows.append(("mean", pct(float(results["map_50"])), pct(float(results["map"]))))
    width = max(len("class"), *(len(r[0]) for r in rows))
    lines = [f"{'class':<{width}}  {'AP50':>6}  {'AP50:95':>7}"]
    lines += [f"{n:<{width}}  {a50:>6}  {a:>7}" for n, a50, a in rows]
    return "\n".join(lines)
