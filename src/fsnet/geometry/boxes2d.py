"""Axis-aligned 2D boxes for the detector: format conversions, area, IoU, GIoU and (batched) NMS.

Boxes are ``(x1, y1, x2, y2)`` in continuous pixel coordinates ("xyxy": ``x2`` is the right edge, so a box
covering pixel columns 0..9 is ``x1 = 0, x2 = 10``) or ``(cx, cy, w, h)`` ("cxcywh"). Areas follow the COCO
convention ``(x2 - x1) * (y2 - y1)`` with no ``+1``. Everything is pure torch, works for any float dtype on
CPU and CUDA, and loops over boxes nowhere except the fixed-point iteration of Cluster-NMS.
"""

from __future__ import annotations

import torch

from fsnet.geometry.checks import check_boxes_2d


def xyxy_to_cxcywh(boxes: torch.Tensor) -> torch.Tensor:
    """Corner boxes to centre-size boxes.

    Args:
        boxes: (..., 4) xyxy.

    Returns:
        (..., 4) ``(cx, cy, w, h)``, same units and dtype.

    Example:
        >>> xyxy_to_cxcywh(torch.tensor([0.0, 0.0, 10.0, 4.0])).tolist()
        [5.0, 2.0, 10.0, 4.0]
    """
    check_boxes_2d(boxes, "boxes")
    x1, y1, x2, y2 = boxes.unbind(-1)
    return torch.stack(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1), dim=-1)


def cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    """Centre-size boxes to corner boxes.

    Args:
        boxes: (..., 4) ``(cx, cy, w, h)``.

    Returns:
        (..., 4) xyxy, same units and dtype.
    """
    check_boxes_2d(boxes, "boxes")
    cx, cy, w, h = boxes.unbind(-1)
    return torch.stack((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), dim=-1)


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """Area of xyxy boxes, ``(x2 - x1) * (y2 - y1)`` with each side clamped at 0.

    Args:
        boxes: (..., 4) xyxy.

    Returns:
        (...) areas (squared units of the boxes).

    Example:
        >>> box_area(torch.tensor([[0.0, 0.0, 10.0, 4.0], [5.0, 5.0, 2.0, 8.0]])).tolist()  # inverted: 0
        [40.0, 0.0]
    """
    check_boxes_2d(boxes, "boxes")
    return (boxes[..., 2] - boxes[..., 0]).clamp(min=0) * (boxes[..., 3] - boxes[..., 1]).clamp(min=0)


def _inter_union(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Intersection and union areas of broadcastable xyxy boxes ``a (..., 4)``, ``b (..., 4)``."""
    w = (torch.minimum(a[..., 2], b[..., 2]) - torch.maximum(a[..., 0], b[..., 0])).clamp(min=0)
    h = (torch.minimum(a[..., 3], b[..., 3]) - torch.maximum(a[..., 1], b[..., 1])).clamp(min=0)
    inter = w * h
    return inter, box_area(a) + box_area(b) - inter


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of every box of ``a`` with every box of ``b``.

    Args:
        a: (N, 4) xyxy.
        b: (M, 4) xyxy.

    Returns:
        (N, M) IoU in [0, 1]; 0 where the union is 0 (two empty boxes).

    Example:
        >>> a = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
        >>> b = torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0]])
        >>> box_iou(a, b).tolist()
        [[1.0, 0.3333333432674408, 0.0]]
    """
    check_boxes_2d(a, "a", flat=True)
    check_boxes_2d(b, "b", flat=True)
    inter, union = _inter_union(a[:, None, :], b[None, :, :])
    return torch.where(union > 0, inter / torch.where(union > 0, union, torch.ones_like(union)),
                       torch.zeros_like(inter))


def generalized_box_iou_pairwise(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Generalized IoU (Rezatofighi et al., 2019) of aligned box pairs; differentiable.

    ``GIoU = IoU - (C - U) / C`` with ``U`` the union and ``C`` the area of the smallest box enclosing both.

    Args:
        a: (..., 4) xyxy.
        b: (..., 4) xyxy, broadcastable with ``a``.
        eps: added to both denominators (units squared), keeps gradients finite for empty boxes.

    Returns:
        (...) GIoU in (-1, 1].
    """
    check_boxes_2d(a, "a")
    check_boxes_2d(b, "b")
    inter, union = _inter_union(a, b)
    iou = inter / (union + eps)
    cw = torch.maximum(a[..., 2], b[..., 2]) - torch.minimum(a[..., 0], b[..., 0])
    ch = torch.maximum(a[..., 3], b[..., 3]) - torch.minimum(a[..., 1], b[..., 1])
    enclosing = cw.clamp(min=0) * ch.clamp(min=0)
    return iou - (enclosing - union) / (enclosing + eps)


def _cluster_keep(overlap: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy-NMS keep mask of score-sorted boxes by the Cluster-NMS fixed point (Zheng et al., 2021).

    Args:
        overlap: (N, N) IoU of the score-sorted boxes; entry (i, j) may suppress j only if i < j. Entries that
            must never suppress (lower triangle, other class) are set to -inf here or by the caller.

    Box j is kept iff no kept box i < j has IoU > threshold. Starting from "all kept" (Fast-NMS), iterating
    ``keep_j = max_i C[i, j] keep_i <= threshold`` fixes box j's status for good after at most j + 1 rounds
    (it only depends on boxes before it), and a fixed point is the greedy result, so stopping when keep no
    longer changes (at most N rounds) gives exactly greedy NMS.
    """
    n = overlap.shape[0]
    upper = torch.ones((n, n), dtype=torch.bool, device=overlap.device).triu(1)
    c = overlap.masked_fill(~upper, float("-inf"))
    keep = torch.ones(n, dtype=torch.bool, device=overlap.device)
    for _ in range(n):
        new_keep = c.masked_fill(~keep[:, None], float("-inf")).amax(dim=0) <= iou_threshold
        if torch.equal(new_keep, keep):
            break
        keep = new_keep
    return keep


def _check_nms_inputs(boxes: torch.Tensor, scores: torch.Tensor) -> None:
    check_boxes_2d(boxes, "boxes", flat=True)
    if not isinstance(scores, torch.Tensor) or scores.shape != (boxes.shape[0],):
        shape = tuple(scores.shape) if isinstance(scores, torch.Tensor) else type(scores).__name__
        raise ValueError(f"scores: expected shape ({boxes.shape[0]},) to match boxes, got {shape}")


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Exact greedy non-maximum suppression, vectorised as Cluster-NMS.

    Greedy rule: take boxes by decreasing score (ties: input order, stable sort); a box is dropped when its
    IoU with an already kept box is > ``iou_threshold``. Memory is O(N^2) (the IoU matrix); time O(N^2) per
    fixed-point round, a few rounds in practice (at most N).

    Args:
        boxes: (N, 4) xyxy.
        scores: (N,) higher is better.
        iou_threshold: suppression threshold on IoU.

    Returns:
        (K,) int64 indices into ``boxes`` of the kept boxes, by decreasing score.

    Example:
        >>> boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 11.0, 10.0], [20.0, 0.0, 30.0, 10.0]])
        >>> nms(boxes, torch.tensor([0.9, 0.8, 0.7]), iou_threshold=0.5).tolist()
        [0, 2]
    """
    _check_nms_inputs(boxes, scores)
    if boxes.shape[0] == 0:
        return torch.empty(0, dtype=torch.long, device=boxes.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    sorted_boxes = boxes[order]
    return order[_cluster_keep(box_iou(sorted_boxes, sorted_boxes), float(iou_threshold))]


def batched_nms(boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor,
                iou_threshold: float) -> torch.Tensor:
    """Greedy NMS run independently per class, in one call.

    Boxes of different classes never suppress each other. The usual trick offsets the boxes of class c by
    ``c * (max coordinate + 1)``; here the same effect is obtained exactly (no loss of float precision on
    large offsets) by masking the cross-class entries of the one IoU matrix out of the Cluster-NMS iteration.

    Args:
        boxes: (N, 4) xyxy.
        scores: (N,) higher is better.
        classes: (N,) integer class of each box.
        iou_threshold: suppression threshold on IoU.

    Returns:
        (K,) int64 indices into ``boxes`` of the kept boxes (all classes), by decreasing score.

    Example:
        >>> boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 11.0, 10.0]])
        >>> batched_nms(boxes, torch.tensor([0.9, 0.8]), torch.tensor([0, 1]), iou_threshold=0.5).tolist()
        [0, 1]
    """
    _check_nms_inputs(boxes, scores)
    if not isinstance(classes, torch.Tensor) or classes.shape != (boxes.shape[0],):
        shape = tuple(classes.shape) if isinstance(classes, torch.Tensor) else type(classes).__name__
        raise ValueError(f"classes: expected shape ({boxes.shape[0]},) to match boxes, got {shape}")
    if boxes.shape[0] == 0:
        return torch.empty(0, dtype=torch.long, device=boxes.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    sorted_boxes, sorted_classes = boxes[order], classes[order]
    overlap = box_iou(sorted_boxes, sorted_boxes)
    overlap = overlap.masked_fill(sorted_classes[:, None] != sorted_classes[None, :], float("-inf"))
    return order[_cluster_keep(overlap, float(iou_threshold))]
