"""NocsPoseMAP at the exact boundaries of the NOCS rules, each case built so that one rule decides it: which of
two equally overlapping ground truths a prediction takes (IoU and pose matching), the float32 rounding of the
overlaps, and the inclusive (<=) degree and centimetre thresholds. Every case also runs the per-pair
transcription (:mod:`fsnet.metrics.nocs_reference`) and first checks the IoU / error values it is built on.

Boxes are axis-aligned cubes moved along x (``aabb`` IoU: every coordinate, extent and volume is a dyadic
rational, so the IoUs are exact in float64), class laptop (no symmetry rule).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fsnet.geometry.iou import iou_3d
from fsnet.geometry.pose_error import rotation_error_deg, translation_error_cm
from fsnet.metrics.nocs_map import NocsPoseMAP
from fsnet.metrics.nocs_reference import (
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    SHIFT_THRESHOLDS_CM,
    pose_error_pair,
)
from fsnet.metrics.nocs_reference import evaluate_reference as reference

LAPTOP = 5
ROW = LAPTOP - 1
CUBE = np.array([0.25, 0.25, 0.25])


def pose(x: float = 0.0, rotation: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) [R | (x, 0, 1 m)]."""
    rt = np.eye(4)
    rt[:3, 3] = [x, 0.0, 1.0]
    if rotation is not None:
        rt[:3, :3] = rotation
    return rt


def iou(rt_a, size_a, rt_b, size_b) -> float:
    return float(iou_3d(torch.as_tensor(rt_a), torch.as_tensor(size_a, dtype=torch.float64), torch.as_tensor(rt_b),
                        torch.as_tensor(size_b, dtype=torch.float64), mode="aabb"))


def evaluate(pred_rts, pred_sizes, scores, gt_rts, gt_sizes) -> list[dict[str, np.ndarray]]:
    """(ours, reference) results of one image of laptops."""
    pred = {"class_ids": [LAPTOP] * len(pred_rts), "RTs": np.stack(pred_rts), "scales": np.stack(pred_sizes),
            "scores": list(scores)}
    target = {"class_ids": [LAPTOP] * len(gt_rts), "RTs": np.stack(gt_rts), "scales": np.stack(gt_sizes)}
    metric = NocsPoseMAP(iou_mode="aabb")
    metric.update([pred], [target])
    ours = {k: v.numpy() for k, v in metric.compute().items() if k in ("iou_ap", "pose_ap")}
    image = {f"pred_{k}": np.asarray(v) for k, v in pred.items()}
    image.update({f"gt_{k}": np.asarray(v) for k, v in target.items()}, gt_handle_visibility=np.ones(len(gt_rts)))
    return [ours, reference([image], "aabb")]


def iou_index(threshold: float) -> int:
    return IOU_THRESHOLDS.index(threshold)


def pose_index(degrees: float, cm: float) -> tuple[int, int]:
    return DEGREE_THRESHOLDS.index(degrees), SHIFT_THRESHOLDS_CM.index(cm)


# ------------------------------------------------------------------------------------------ tie-breaking
D = 1 / 32  # metres
NEAR, FAR = pose(-D), pose(D)  # the two ground truths, 2 D apart; P1 halfway, P2 beyond NEAR
P1, P2 = pose(0.0), pose(-3 * D)


def test_tie_scene_premises():
    # P1 overlaps both ground truths equally (bit for bit) and is equally far (3.125 cm) from both.
    assert iou(P1, CUBE, NEAR, CUBE) == iou(P1, CUBE, FAR, CUBE) == 7 / 9
    assert float(translation_error_cm(torch.tensor(P1[:3, 3]), torch.tensor(NEAR[:3, 3]))) == 3.125
    assert float(translation_error_cm(torch.tensor(P1[:3, 3]), torch.tensor(FAR[:3, 3]))) == 3.125
    # P2 only overlaps NEAR above 0.5, and only NEAR lies within 10 cm of it.
    assert iou(P2, CUBE, NEAR, CUBE) == 0.6 and iou(P2, CUBE, FAR, CUBE) == pytest.approx(1 / 3)
    assert pose_error_pair(P2, NEAR, False) == (0.0, 6.25) and pose_error_pair(P2, FAR, False) == (0.0, 12.5)


@pytest.mark.parametrize(("gt_order", "iou50", "pose_10_10"), [("near_first", 1.0, 0.5), ("far_first", 0.5, 1.0)])
def test_ties_go_to_the_highest_index_in_iou_matching_and_to_the_lowest_in_pose_matching(gt_order, iou50,
                                                                                        pose_10_10):
    """The NOCS script walks a prediction's ground truths in ``np.argsort(overlaps)[::-1]`` order (equal IoUs:
    the HIGHER index first) but its pose errors in ``np.argsort(deg + cm)`` order (equal errors: the LOWER index
    first). P1 (the higher score) ties between NEAR and FAR; P2 can only use NEAR at IoU 0.5 and within 10 cm,
    so which one P1 takes decides whether P2 is a true or a false positive: AP 1 or 1/2."""
    gts = [NEAR, FAR] if gt_order == "near_first" else [FAR, NEAR]
    for result in evaluate([P1, P2], [CUBE, CUBE], [0.9, 0.8], gts, [CUBE, CUBE]):
        assert result["iou_ap"][ROW, iou_index(0.5)] == iou50
        assert result["pose_ap"][(ROW, *pose_index(10, 10))] == pose_10_10
        # Where the tie cannot matter (IoU 0.25; 360 degrees, 100 cm) both predictions match.
        assert result["iou_ap"][ROW, iou_index(0.25)] == 1.0 and result["pose_ap"][ROW, -1, -1] == 1.0


# ------------------------------------------------------------------------------------- float32 overlaps
@pytest.mark.parametrize(
    ("width", "threshold", "matched"),
    [
        (0.5 + 2**-30, 0.5, False),  # float64 IoU above 0.5, its float32 is 0.5: not > 0.5
        (322122547 / 2**30, 0.3, True),  # float64 IoU below 0.3, its float32 above float64(0.3)
    ],
)
def test_overlaps_are_compared_after_rounding_to_float32(width, threshold, matched):
    """A prediction of size (w, .25, .25) centred in a ground truth of (1, .25, .25): IoU = w exactly. The
    NOCS script stores the overlaps in a float32 array and compares those values with the thresholds."""
    pred_size, gt_size = np.array([width, 0.25, 0.25]), np.array([1.0, 0.25, 0.25])
    overlap = iou(pose(), pred_size, pose(), gt_size)
    assert overlap == width and (overlap > threshold) != matched
    assert (float(np.float32(overlap)) > threshold) == matched
    step = 0.01 if matched else -0.01  # one threshold further, the match changes: the case is not vacuous
    for result in evaluate([pose()], [pred_size], [1.0], [pose()], [gt_size]):
        assert result["iou_ap"][ROW, iou_index(threshold)] == float(matched)
        assert result["iou_ap"][ROW, iou_index(round(threshold + step, 2))] == float(not matched)


# -------------------------------------------------------------------------------- inclusive thresholds
def test_a_translation_error_of_exactly_m_cm_matches_m_cm():
    predicted = pose(0.05)  # 5 cm along x; 100 * |0.05| rounds to exactly 5.0
    assert float(translation_error_cm(torch.tensor(predicted[:3, 3]), torch.tensor(pose()[:3, 3]))) == 5.0
    assert pose_error_pair(predicted, pose(), False) == (0.0, 5.0)
    for result in evaluate([predicted], [CUBE], [1.0], [pose()], [CUBE]):
        assert result["pose_ap"][(ROW, *pose_index(5, 5.0))] == 1.0
        assert result["pose_ap"][(ROW, *pose_index(5, 4.5))] == 0.0


def rotation_about_x(degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def exact_degrees() -> int:
    """The first whole angle 1..60 whose rotation about x both implementations measure as exactly that angle."""
    for d in range(1, 61):
        rotation = rotation_about_x(d)
        ours = float(rotation_error_deg(torch.tensor(rotation), torch.eye(3, dtype=torch.float64)))
        if ours == d and pose_error_pair(pose(0.0, rotation), pose(), False)[0] == d:
            return d
    raise AssertionError("no rotation about x by 1..60 degrees gives an exact error here")


@pytest.mark.parametrize("whole_angle", [False, True], ids=["0 degrees", "first exact whole angle"])
def test_a_rotation_error_of_exactly_n_degrees_matches_n_degrees(whole_angle):
    degrees = exact_degrees() if whole_angle else 0
    predicted = pose(0.0, rotation_about_x(degrees))  # same centre: 0 cm
    assert pose_error_pair(predicted, pose(), False) == (float(degrees), 0.0)
    for result in evaluate([predicted], [CUBE], [1.0], [pose()], [CUBE]):
        assert result["pose_ap"][(ROW, *pose_index(degrees, 0.5))] == 1.0
        if degrees:
            assert result["pose_ap"][(ROW, *pose_index(degrees - 1, 0.5))] == 0.0
