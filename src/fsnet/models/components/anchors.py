"""YOLO anchor boxes from data: k-means on box sizes with the 1 - IoU distance (YOLOv2/v3 recipe).

Boxes and anchors are compared as if they shared a centre, so only their (width, height) matter:
``IoU = min(w1, w2) min(h1, h2) / (w1 h1 + w2 h2 - min(w1, w2) min(h1, h2))``.
"""

from __future__ import annotations

import torch


def _as_wh(wh, name: str) -> torch.Tensor:
    t = torch.as_tensor(wh)
    if t.dim() != 2 or t.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2) of (width, height), got {tuple(t.shape)}")
    t = t.detach().to(device="cpu", dtype=torch.float64)
    if not torch.isfinite(t).all() or not (t > 0).all():
        raise ValueError(f"{name}: widths and heights must be finite and > 0")
    return t


def wh_iou(wh: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """IoU of boxes and anchors sharing a centre.

    Args:
        wh: (N, 2) box width, height (pixels).
        anchors: (K, 2) anchor width, height (pixels).

    Returns:
        (N, K) IoU in [0, 1].
    """
    inter = torch.minimum(wh[:, None, 0], anchors[None, :, 0]) * torch.minimum(wh[:, None, 1], anchors[None, :, 1])
    return inter / (wh[:, None].prod(-1) + anchors[None].prod(-1) - inter)


def kmeans_anchors(wh, k: int, iters: int = 300, seed: int = 0) -> torch.Tensor:
    """k-means anchors of box sizes, distance ``1 - IoU`` (shared centre).

    k-means++ initialisation (next centre drawn with probability proportional to the squared distance to the
    nearest centre chosen so far) from a ``torch.Generator`` seeded with ``seed``, then Lloyd iterations:
    assign each box to the anchor of highest IoU, move each anchor to the per-dimension median of its boxes
    (the median is robust to the long tail of box sizes). An emptied cluster is re-seeded with the box worst
    served by the current anchors (lowest best IoU, the first such box on ties), so the result depends on
    ``seed`` only. Stops when the assignment no longer changes or after ``iters`` iterations.

    Args:
        wh: (N, 2) box width, height, pixels (tensor or array-like), all > 0, N >= k.
        k: number of anchors (>= 1).
        iters: maximum number of Lloyd iterations (>= 1).
        seed: seed of the initialisation.

    Returns:
        (k, 2) float32 anchors (width, height), pixels, sorted by area ascending.
    """
    boxes = _as_wh(wh, "wh")
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    if int(iters) != iters or iters < 1:
        raise ValueError(f"iters must be a positive integer, got {iters!r}")
    k, n = int(k), boxes.shape[0]
    if n < k:
        raise ValueError(f"wh has {n} boxes, fewer than k = {k}")
    gen = torch.Generator().manual_seed(int(seed))

    first = int(torch.randint(n, (1,), generator=gen))
    centres = [boxes[first]]
    best = wh_iou(boxes, boxes[first:first + 1])[:, 0]
    for _ in range(1, k):
        weight = (1 - best).clamp(min=0) ** 2
        if weight.sum() <= 0:  # every box coincides with a centre: duplicates, pick uniformly
            weight = torch.ones_like(weight)
        nxt = int(torch.multinomial(weight, 1, generator=gen))
        centres.append(boxes[nxt])
        best = torch.maximum(best, wh_iou(boxes, boxes[nxt:nxt + 1])[:, 0])
    anchors = torch.stack(centres)

    assign = None
    for _ in range(int(iters)):
        iou = wh_iou(boxes, anchors)
        new_assign = iou.argmax(dim=1)
        if assign is not None and torch.equal(new_assign, assign):
            break
        assign = new_assign
        worst = iou.max(dim=1).values
        for j in range(k):
            members = boxes[assign == j]
            if len(members):
                anchors[j] = members.median(dim=0).values
            else:
                idx = int(worst.argmin())
                anchors[j] = boxes[idx]
                worst[idx] = 1.0  # keep a second empty cluster from taking the same box
    order = torch.argsort(anchors.prod(dim=1), stable=True)
    return anchors[order].to(torch.float32)


def anchor_fitness(wh, anchors) -> float:
    """Mean over boxes of the best IoU with an anchor (shared centre); 1 when every box is an anchor.

    Args:
        wh: (N, 2) box width, height, pixels, N >= 1.
        anchors: (K, 2) anchor width, height, pixels, K >= 1.

    Returns:
        Fitness in (0, 1].
    """
    boxes, anchors = _as_wh(wh, "wh"), _as_wh(anchors, "anchors")
    if boxes.shape[0] == 0 or anchors.shape[0] == 0:
        raise ValueError(f"need at least one box and one anchor, got {boxes.shape[0]} and {anchors.shape[0]}")
    return float(wh_iou(boxes, anchors).max(dim=1).values.mean())
