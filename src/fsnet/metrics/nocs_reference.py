"""Straightforward per-pair transcription of the NOCS evaluation, for verification and benchmarking.

This module re-states, loop for loop, the rules that published NOCS-family numbers come from
(``docs/evaluation.md``): per image and class, predictions sorted by score, greedy 3D-IoU matching at every
IoU threshold, pose matching among the pairs matched at IoU > 0.1 (closest by degree + cm first), and VOC
all-point AP over the pooled predictions. It is deliberately slow and plain; :class:`fsnet.metrics.NocsPoseMAP`
is the vectorised implementation that the tests compare against it.

Two deliberate differences from the original script, both documented in ``docs/evaluation.md``: the cosine is
clamped before ``arccos`` (the original returns NaN for identical rotations, which then still matches every
threshold because NaN comparisons are false), and nothing is printed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fsnet.constants import CATEGORIES, category_name, is_symmetric

IOU_THRESHOLDS: tuple[float, ...] = tuple(i / 100 for i in range(101))
DEGREE_THRESHOLDS: tuple[float, ...] = tuple(range(61))
SHIFT_THRESHOLDS_CM: tuple[float, ...] = tuple(i / 2 for i in range(21))
IOU_POSE_GATE: float = 0.1
"""Pose errors are only matched among pairs already matched at IoU > 0.1."""
DEGREE_SENTINEL: float = 360.0
SHIFT_SENTINEL_CM: float = 100.0
"""The NOCS script appends these 'no threshold' values to the degree and shift grids."""


def nocs_box_corners_3x8(size: np.ndarray) -> np.ndarray:
    """Box corners as the NOCS code builds them: (3, 8), corner order of ``fsnet.geometry.box_corners``."""
    a, b, c = np.asarray(size, dtype=np.float64) / 2
    corners = np.array([[a, b, c], [a, b, -c], [-a, b, c], [-a, b, -c],
                        [a, -b, c], [a, -b, -c], [-a, -b, c], [-a, -b, -c]])
    return corners.T


def _transform_3x8(corners: np.ndarray, rt: np.ndarray) -> np.ndarray:
    homogeneous = np.vstack([corners, np.ones((1, corners.shape[1]))])
    out = rt @ homogeneous
    return out[:3] / out[3]


def legacy_iou_pair(rt_1: np.ndarray, rt_2: np.ndarray, size_1: np.ndarray, size_2: np.ndarray) -> float:
    """The widely copied NOCS box IoU, defect included (min/max along the corner axis of a 3x8 array)."""
    box_1 = _transform_3x8(nocs_box_corners_3x8(size_1), rt_1)
    box_2 = _transform_3x8(nocs_box_corners_3x8(size_2), rt_2)
    max_1, min_1 = np.amax(box_1, axis=0), np.amin(box_1, axis=0)
    max_2, min_2 = np.amax(box_2, axis=0), np.amin(box_2, axis=0)
    overlap_min = np.maximum(min_1, min_2)
    overlap_max = np.minimum(max_1, max_2)
    intersection = 0.0 if np.amin(overlap_max - overlap_min) < 0 else np.prod(overlap_max - overlap_min)
    union = np.prod(max_1 - min_1) + np.prod(max_2 - min_2) - intersection
    return float(intersection / union)


def _y_rotation_4x4(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=np.float64)


def iou_pair(rt_pred, rt_gt, size_pred, size_gt, symmetric: bool, mode: str) -> float:
    """IoU of one pair; symmetric cases sweep the prediction about its y axis in 20 steps, keep the max."""
    if mode == "nocs_legacy":
        def single(rt):
            return legacy_iou_pair(rt, rt_gt, size_pred, size_gt)
    else:
        import torch

        from fsnet.geometry.iou import iou_3d

        def single(rt):
            return float(iou_3d(torch.as_tensor(rt), torch.as_tensor(size_pred, dtype=torch.float64),
                                torch.as_tensor(rt_gt), torch.as_tensor(size_gt, dtype=torch.float64), mode=mode))
    if not symmetric:
        return single(rt_pred)
    best = 0.0
    for i in range(20):
        best = max(best, single(rt_pred @ _y_rotation_4x4(2 * math.pi * i / 20)))
    return best


def pose_error_pair(rt_pred: np.ndarray, rt_gt: np.ndarray, symmetric: bool) -> tuple[float, float]:
    """(rotation error in degrees, translation error in cm) with the NOCS symmetry rule."""
    r_1 = rt_pred[:3, :3] / np.cbrt(np.linalg.det(rt_pred[:3, :3]))
    r_2 = rt_gt[:3, :3] / np.cbrt(np.linalg.det(rt_gt[:3, :3]))
    if symmetric:
        y_1, y_2 = r_1 @ np.array([0, 1, 0]), r_2 @ np.array([0, 1, 0])
        cos = y_1.dot(y_2) / (np.linalg.norm(y_1) * np.linalg.norm(y_2))
    else:
        cos = (np.trace(r_1 @ r_2.T) - 1) / 2
    theta = np.arccos(np.clip(cos, -1.0, 1.0)) * 180 / np.pi
    shift = np.linalg.norm(rt_pred[:3, 3] - rt_gt[:3, 3]) * 100
    return float(theta), float(shift)


def ap_from_matches(pred_matched: np.ndarray, scores: np.ndarray, num_gt: int) -> float:
    """VOC all-point interpolated AP exactly as the NOCS script computes it (float32 recalls)."""
    order = np.argsort(scores)[::-1]
    matched = pred_matched[order]
    with np.errstate(divide="ignore", invalid="ignore"):
        precisions = np.cumsum(matched) / (np.arange(len(matched)) + 1)
        recalls = np.cumsum(matched).astype(np.float32) / num_gt
    precisions = np.concatenate([[0], precisions, [0]])
    recalls = np.concatenate([[0], recalls, [1]])
    for i in range(len(precisions) - 2, -1, -1):
        precisions[i] = np.maximum(precisions[i], precisions[i + 1])
    indices = np.where(recalls[:-1] != recalls[1:])[0] + 1
    return float(np.sum((recalls[indices] - recalls[indices - 1]) * precisions[indices]))


def _is_symmetric(class_id: int, handle_visible: int) -> bool:
    return is_symmetric(category_name(class_id), handle_visible=bool(handle_visible))


def evaluate_reference(images: Sequence[dict], iou_mode: str = "nocs_legacy") -> dict[str, np.ndarray]:
    """Evaluate NOCS-format per-image dicts with plain loops.

    Args:
        images: dicts with numpy arrays ``gt_class_ids (G,)``, ``gt_RTs (G,4,4)``, ``gt_scales (G,3)``,
            ``gt_handle_visibility (G,)``, ``pred_class_ids (P,)``, ``pred_RTs (P,4,4)``,
            ``pred_scales (P,3)``, ``pred_scores (P,)``.
        iou_mode: ``nocs_legacy``, ``aabb`` or ``exact``.

    Returns:
        ``iou_ap`` (7, 101): rows the 6 classes then their mean; ``pose_ap`` (7, 62, 22) over the degree
        grid (0..60 and 360) and the shift grid (0..10 cm by 0.5, and 100).
    """
    degrees = list(DEGREE_THRESHOLDS) + [DEGREE_SENTINEL]
    shifts = list(SHIFT_THRESHOLDS_CM) + [SHIFT_SENTINEL_CM]
    gate = IOU_THRESHOLDS.index(IOU_POSE_GATE)
    n_cls = len(CATEGORIES)
    iou_matches = [[] for _ in range(n_cls)]
    iou_scores = [[] for _ in range(n_cls)]
    iou_num_gt = [0] * n_cls
    pose_matches = [[] for _ in range(n_cls)]
    pose_scores = [[] for _ in range(n_cls)]
    pose_num_gt = [0] * n_cls
    for image in images:
        for c in range(n_cls):
            cid = c + 1
            g_sel = np.asarray(image["gt_class_ids"]) == cid
            p_sel = np.asarray(image["pred_class_ids"]) == cid
            g_rt, g_size = np.asarray(image["gt_RTs"])[g_sel], np.asarray(image["gt_scales"])[g_sel]
            if category_name(cid) == "mug":
                g_handle = np.asarray(image["gt_handle_visibility"])[g_sel]
            else:
                g_handle = np.ones(int(g_sel.sum()), dtype=np.int64)
            p_rt, p_size = np.asarray(image["pred_RTs"])[p_sel], np.asarray(image["pred_scales"])[p_sel]
            p_score = np.asarray(image["pred_scores"])[p_sel]
            order = np.argsort(p_score)[::-1]
            p_rt, p_size, p_score = p_rt[order], p_size[order], p_score[order]
            n_p, n_g = len(p_score), len(g_rt)
            overlaps = np.zeros((n_p, n_g), dtype=np.float32)
            for i in range(n_p):
                for j in range(n_g):
                    overlaps[i, j] = iou_pair(p_rt[i], g_rt[j], p_size[i], g_size[j],
                                              _is_symmetric(cid, g_handle[j]), iou_mode)
            pred_match = -np.ones((len(IOU_THRESHOLDS), n_p))
            gt_match = -np.ones((len(IOU_THRESHOLDS), n_g))
            for s, thr in enumerate(IOU_THRESHOLDS):
                for i in range(n_p):
                    for j in np.argsort(overlaps[i])[::-1]:
                        if gt_match[s, j] > -1:
                            continue
                        iou = float(overlaps[i, j])  # float64 comparison, as under numpy 1.x
                        if iou < thr:
                            break
                        if iou > thr:
                            gt_match[s, j], pred_match[s, i] = i, j
                            break
            iou_matches[c].append(pred_match > -1)
            iou_scores[c].append(p_score)
            iou_num_gt[c] += n_g
            # Pose: only the predictions and ground truths matched at the IoU gate take part.
            keep_p, keep_g = pred_match[gate] > -1, gt_match[gate] > -1
            k_rt, k_score = p_rt[keep_p], p_score[keep_p]
            kg_rt, kg_handle = g_rt[keep_g], g_handle[keep_g]
            errors = np.zeros((len(k_rt), len(kg_rt), 2))
            for i in range(len(k_rt)):
                for j in range(len(kg_rt)):
                    errors[i, j] = pose_error_pair(k_rt[i], kg_rt[j], _is_symmetric(cid, kg_handle[j]))
            p_pose = -np.ones((len(degrees), len(shifts), len(k_rt)))
            g_pose = -np.ones((len(degrees), len(shifts), len(kg_rt)))
            for d, deg in enumerate(degrees):
                for s, shift in enumerate(shifts):
                    for i in range(len(k_rt)):
                        for j in np.argsort(errors[i].sum(-1)):
                            if g_pose[d, s, j] > -1:
                                continue
                            if errors[i, j, 0] > deg or errors[i, j, 1] > shift:
                                continue
                            g_pose[d, s, j], p_pose[d, s, i] = i, j
                            break
            pose_matches[c].append(p_pose > -1)
            pose_scores[c].append(k_score)
            pose_num_gt[c] += len(kg_rt)
    iou_ap = np.zeros((n_cls + 1, len(IOU_THRESHOLDS)))
    pose_ap = np.zeros((n_cls + 1, len(degrees), len(shifts)))
    for c in range(n_cls):
        m = np.concatenate(iou_matches[c], axis=1) if iou_matches[c] else np.zeros((len(IOU_THRESHOLDS), 0))
        sc = np.concatenate(iou_scores[c]) if iou_scores[c] else np.zeros(0)
        for s in range(len(IOU_THRESHOLDS)):
            iou_ap[c, s] = ap_from_matches(m[s], sc, iou_num_gt[c])
        m = (np.concatenate(pose_matches[c], axis=2) if pose_matches[c]
             else np.zeros((len(degrees), len(shifts), 0)))
        sc = np.concatenate(pose_scores[c]) if pose_scores[c] else np.zeros(0)
        for d in range(len(degrees)):
            for s in range(len(shifts)):
                pose_ap[c, d, s] = ap_from_matches(m[d, s], sc, pose_num_gt[c])
    iou_ap[-1] = iou_ap[:-1].mean(axis=0)
    pose_ap[-1] = pose_ap[:-1].mean(axis=0)
    return {"iou_ap": iou_ap, "pose_ap": pose_ap}
