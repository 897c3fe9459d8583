"""From raw YOLO outputs to detections: decoding, score threshold, per-class NMS, and the sphere-centre pixel.

FS-Net centres its 3D cut at the depth of the detector's most confident location (docs/design_decisions.md, "Point
extraction"): here, for each detection, the centre of the cell of maximal objectness (over the anchors
of the detection's scale) among the cells whose centres lie inside the box.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from fsnet.geometry.boxes2d import batched_nms, cxcywh_to_xyxy
from fsnet.models.components.yolo_boxes import decode_boxes


def max_objectness_centres(objectness: torch.Tensor, boxes: torch.Tensor, stride: int) -> torch.Tensor:
    """Centre pixel of the most confident cell inside each box.

    Args:
        objectness: (H_s, W_s) objectness (probability or logit) of one image at one scale.
        boxes: (N, 4) xyxy input pixels.
        stride: pixels per cell.

    Returns:
        (N, 2) ``(x, y)`` input pixels; a box containing no cell centre gets the cell holding its centre.
    """
    h, w = objectness.shape
    cx = (torch.arange(w, device=boxes.device, dtype=boxes.dtype) + 0.5) * stride
    cy = (torch.arange(h, device=boxes.device, dtype=boxes.dtype) + 0.5) * stride
    inside = ((cx[None, None, :] >= boxes[:, 0, None, None]) & (cx[None, None, :] < boxes[:, 2, None, None])
              & (cy[None, :, None] >= boxes[:, 1, None, None]) & (cy[None, :, None] < boxes[:, 3, None, None]))
    centre_cell = torch.stack([((boxes[:, 0] + boxes[:, 2]) / 2 / stride).long().clamp(0, w - 1),
                               ((boxes[:, 1] + boxes[:, 3]) / 2 / stride).long().clamp(0, h - 1)], dim=1)
    inside[torch.arange(len(boxes)), centre_cell[:, 1], centre_cell[:, 0]] |= ~inside.flatten(1).any(1)
    score = torch.where(inside, objectness[None].to(boxes.dtype), torch.tensor(-torch.inf, dtype=boxes.dtype))
    flat = score.flatten(1).argmax(dim=1)
    return torch.stack([(flat % w).to(boxes.dtype) + 0.5, (flat // w).to(boxes.dtype) + 0.5], dim=1) * stride


def postprocess(outputs: Sequence[torch.Tensor], anchors: torch.Tensor, strides: Sequence[int],
                conf_threshold: float = 0.001, iou_threshold: float = 0.6, max_detections: int = 100,
                pre_nms_topk: int = 3000) -> list[dict[str, torch.Tensor]]:
    """Detections per image.

    Args:
        outputs: per scale (B, A, H_s, W_s, 5 + C) raw outputs, finest first.
        anchors: (S, A, 2) input pixels; strides: S.
        conf_threshold: minimum score = objectness x class probability (the best class of each box).
        iou_threshold: NMS IoU, per class.
        max_detections: kept per image (highest scores).
        pre_nms_topk: candidates per image entering NMS.

    Returns:
        per image ``boxes`` (N, 4) xyxy input pixels, ``scores`` (N,), ``labels`` (N,) int64 class indices,
        ``centres`` (N, 2) ``(x, y)`` input pixels of maximal objectness inside the box, ``scale`` (N,) int64.
    """
    boxes, scores, labels, scale_of = [], [], [], []
    objectness_maps = []
    for s, raw in enumerate(outputs):
        b = raw.shape[0]
        obj = torch.sigmoid(raw[..., 4])
        objectness_maps.append(obj.amax(dim=1))  # (B, H_s, W_s)
        cls_prob, cls = torch.sigmoid(raw[..., 5:]).max(dim=-1)
        boxes.append(cxcywh_to_xyxy(decode_boxes(raw, anchors[s], strides[s])).reshape(b, -1, 4))
        scores.append((obj * cls_prob).reshape(b, -1))
        labels.append(cls.reshape(b, -1))
        scale_of.append(torch.full(scores[-1].shape, s, dtype=torch.long, device=raw.device))
    boxes, scores, labels, scale_of = (torch.cat(x, dim=1) for x in (boxes, scores, labels, scale_of))
    results = []
    for i in range(boxes.shape[0]):
        keep = (scores[i] > conf_threshold).nonzero(as_tuple=True)[0]
        if len(keep) > pre_nms_topk:
            keep = keep[scores[i, keep].topk(pre_nms_topk).indices]
        kept = keep[batched_nms(boxes[i, keep], scores[i, keep], labels[i, keep], iou_threshold)][:max_detections]
        det_boxes, det_scale = boxes[i, kept], scale_of[i, kept]
        centres = torch.zeros(len(kept), 2, dtype=det_boxes.dtype, device=det_boxes.device)
        for s in det_scale.unique().tolist():
            sel = det_scale == s
            centres[sel] = max_objectness_centres(objectness_maps[s][i], det_boxes[sel], strides[s])
        results.append({"boxes": det_boxes, "scores": scores[i, kept], "labels": labels[i, kept],
                        "centres": centres, "scale": det_scale})
    return results
