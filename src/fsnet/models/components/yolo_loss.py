"""YOLOv3 loss with its target assignment.

Assignment: a ground-truth box is assigned, at the cell holding its centre, to every anchor whose width and
height are within a factor ``anchor_ratio`` of the box's (YOLOv4/v5; more positives, faster training), and
always to the anchor of best shape-IoU over all scales (YOLOv3's only rule: ``assign: best``).

Terms, each summed over the scales (YOLOv5's recipe):
- box: 1 - GIoU of the decoded positives (``box_loss: giou``), or the original YOLOv3 regression
  (``box_loss: mse``: BCE on the centre offsets, squared error on the log sizes, weighted 2 - w h / (W H));
- objectness: BCE on every cell; positives target their (detached, clamped) IoU (``obj_iou_target``) or 1,
  each scale's mean weighted by ``obj_balance`` (finer scales have more, mostly empty, cells);
- class: BCE on the positives against one-hot labels (``label_smoothing`` optional).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from fsnet.geometry.boxes2d import cxcywh_to_xyxy, generalized_box_iou_pairwise, xyxy_to_cxcywh
from fsnet.models.components.yolo_boxes import MAX_LOG_SIZE, encode_boxes

ASSIGN_MODES: tuple[str, ...] = ("ratio", "best")
BOX_LOSSES: tuple[str, ...] = ("giou", "mse")
DEFAULT_OBJ_BALANCE: dict[int, float] = {8: 4.0, 16: 1.0, 32: 0.4}
"""YOLOv5's objectness weights per stride."""


def shape_iou(wh: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """IoU of boxes and anchors sharing a centre: (M, 2), (K, 2) -> (M, K)."""
    inter = torch.minimum(wh[:, None], anchors[None]).prod(-1)
    return inter / (wh.prod(-1)[:, None] + anchors.prod(-1)[None] - inter)


class YoloLoss(nn.Module):
    """Weighted YOLO loss.

    Args:
        box, obj, cls: weights of the three terms.
        obj_balance: objectness weight per stride (strides not listed: 1).
        assign: ``ratio`` (anchors within ``anchor_ratio`` plus the best one) or ``best`` (YOLOv3).
        anchor_ratio: largest width/height ratio between a box and an anchor it is assigned to.
        box_loss: ``giou`` or ``mse``.
        obj_iou_target: positives' objectness target is their IoU (else 1).
        label_smoothing: class targets ``1 - eps/2`` and ``eps/2``.
    """

    def __init__(self, box: float = 0.05, obj: float = 1.0, cls: float = 0.5,
                 obj_balance: Mapping[int, float] | None = None, assign: str = "ratio", anchor_ratio: float = 4.0,
                 box_loss: str = "giou", obj_iou_target: bool = True, label_smoothing: float = 0.0) -> None:
        super().__init__()
        if assign not in ASSIGN_MODES or box_loss not in BOX_LOSSES:
            raise ValueError(f"assign must be one of {ASSIGN_MODES} and box_loss one of {BOX_LOSSES}, "
                             f"got {assign!r}, {box_loss!r}")
        if anchor_ratio <= 1:
            raise ValueError(f"anchor_ratio: expected > 1, got {anchor_ratio}")
        self.weights = {"box": float(box), "obj": float(obj), "cls": float(cls)}
        self.obj_balance = {int(k): float(v) for k, v in (obj_balance or DEFAULT_OBJ_BALANCE).items()}
        self.assign, self.anchor_ratio, self.box_loss = assign, float(anchor_ratio), box_loss
        self.obj_iou_target, self.label_smoothing = bool(obj_iou_target), float(label_smoothing)

    def assign_targets(self, targets: torch.Tensor, anchors: torch.Tensor, strides: Sequence[int],
                       grid_sizes: Sequence[tuple[int, int]]) -> list[dict[str, torch.Tensor]]:
        """Positives per scale.

        Args:
            targets: (M, 6) rows ``[image, class, x1, y1, x2, y2]``, input pixels.
            anchors: (S, A, 2) input pixels, finest scale first.
            strides: S strides; grid_sizes: S (H_s, W_s).

        Returns:
            per scale a dict of index tensors ``image, anchor, row, col`` (P,), the ``target`` row (P,) and
            the ``box`` (P, 4) ``(c_x, c_y, w, h)``.
        """
        n_scales, n_anchors = anchors.shape[:2]
        box = xyxy_to_cxcywh(targets[:, 2:6])
        wh = box[:, 2:].clamp(min=1e-3)
        flat = anchors.reshape(-1, 2).to(wh.dtype)
        best = shape_iou(wh, flat).argmax(dim=1) if len(targets) else torch.zeros(0, dtype=torch.long)
        out = []
        for s in range(n_scales):
            a = anchors[s].to(wh.dtype)
            is_best = best[:, None] == (s * n_anchors + torch.arange(n_anchors, device=wh.device))[None]
            if self.assign == "best":
                keep = is_best
            else:
                ratio = torch.maximum(wh[:, None] / a[None], a[None] / wh[:, None]).amax(-1)
                keep = (ratio < self.anchor_ratio) | is_best
            t_idx, a_idx = keep.nonzero(as_tuple=True)
            h, w = grid_sizes[s]
            col = (box[t_idx, 0] / strides[s]).long().clamp(0, w - 1)
            row = (box[t_idx, 1] / strides[s]).long().clamp(0, h - 1)
            out.append({"image": targets[t_idx, 0].long(), "anchor": a_idx, "row": row, "col": col,
                        "target": t_idx, "box": box[t_idx]})
        return out

    def forward(self, outputs: Sequence[torch.Tensor], targets: torch.Tensor, anchors: torch.Tensor,
                strides: Sequence[int]) -> dict[str, torch.Tensor]:
        """Loss terms.

        Args:
            outputs: per scale (B, A, H_s, W_s, 5 + C) raw outputs, finest first.
            targets: (M, 6) ``[image, class, x1, y1, x2, y2]`` input pixels.
            anchors: (S, A, 2) input pixels; strides: S.

        Returns:
            ``box``, ``obj``, ``cls`` (weighted), ``total`` and ``positives`` (count).
        """
        if targets.dim() != 2 or targets.shape[1] != 6:
            raise ValueError(f"targets: expected (M, 6) [image, class, x1, y1, x2, y2], got {tuple(targets.shape)}")
        device = outputs[0].device
        targets = targets.to(device=device, dtype=outputs[0].dtype)
        grid_sizes = [(o.shape[2], o.shape[3]) for o in outputs]
        assigned = self.assign_targets(targets, anchors.to(device), strides, grid_sizes)
        zero = outputs[0].sum() * 0.0  # keeps the graph when a batch has no boxes
        lbox, lobj, lcls, positives = zero, zero, zero, 0
        for s, (raw, pos) in enumerate(zip(outputs, assigned, strict=True)):
            tobj = torch.zeros(raw.shape[:4], device=device, dtype=raw.dtype)
            n = len(pos["image"])
            positives += n
            if n:
                p = raw[pos["image"], pos["anchor"], pos["row"], pos["col"]]  # (P, 5 + C)
                anchor = anchors[s].to(device=device, dtype=raw.dtype)[pos["anchor"]]
                cells = torch.stack([pos["col"], pos["row"]], dim=1).to(raw.dtype)
                xy = (torch.sigmoid(p[:, :2]) + cells) * strides[s]
                wh = torch.exp(p[:, 2:4].clamp(max=MAX_LOG_SIZE)) * anchor
                giou = generalized_box_iou_pairwise(cxcywh_to_xyxy(torch.cat([xy, wh], 1)),
                                                    cxcywh_to_xyxy(pos["box"]))
                if self.box_loss == "giou":
                    lbox = lbox + (1.0 - giou).mean()
                else:
                    enc = encode_boxes(pos["box"], cells, anchor, strides[s])
                    h, w = raw.shape[2] * strides[s], raw.shape[3] * strides[s]
                    scale = 2.0 - pos["box"][:, 2] * pos["box"][:, 3] / (h * w)
                    lbox = lbox + F.binary_cross_entropy_with_logits(p[:, :2], enc[:, :2].clamp(0, 1)) \
                        + (scale[:, None] * (p[:, 2:4] - enc[:, 2:]) ** 2).mean()
                tobj[pos["image"], pos["anchor"], pos["row"], pos["col"]] = \
                    giou.detach().clamp(min=0).to(raw.dtype) if self.obj_iou_target else 1.0
                cls_t = torch.full_like(p[:, 5:], self.label_smoothing / 2)
                cls_t[torch.arange(n, device=device), targets[pos["target"], 1].long()] = 1 - self.label_smoothing / 2
                lcls = lcls + F.binary_cross_entropy_with_logits(p[:, 5:], cls_t)
            balance = self.obj_balance.get(int(strides[s]), 1.0)
            lobj = lobj + balance * F.binary_cross_entropy_with_logits(raw[..., 4], tobj)
        terms = {"box": self.weights["box"] * lbox, "obj": self.weights["obj"] * lobj,
                 "cls": self.weights["cls"] * lcls}
        terms["total"] = terms["box"] + terms["obj"] + terms["cls"]
        terms["positives"] = torch.tensor(float(positives))
        return terms
