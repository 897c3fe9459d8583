"""experiments/pose_error_breakdown.py: the IoU oracle credits exactly the part that was wrong."""

from __future__ import annotations

import torch

from experiment_scripts import load_experiment
from fsnet.constants import CATEGORIES


def _breakdown():
    return load_experiment("pose_error_breakdown")


def test_iou_oracle_substitutes_one_part_at_a_time():
    laptop = CATEGORIES.index("laptop")
    batch = {"category": torch.tensor([laptop, laptop]), "handle_visibility": torch.ones(2, dtype=torch.long),
             "R": torch.eye(3).repeat(2, 1, 1), "T": torch.tensor([[0.0, 0, 0.8], [0.1, 0, 0.9]]),
             "size": torch.tensor([[0.3, 0.2, 0.25], [0.3, 0.2, 0.25]])}
    pose = {k: batch[k].clone() for k in ("R", "T", "size")}
    pose["T"][1, 0] += 0.2  # object 1: translation 20 cm off, everything else right
    rows = _breakdown().iou_oracle_rows(pose, {k: batch[k] for k in ("R", "T", "size")}, batch)
    pred, r_gt, t_gt, s_gt, gt_mask, within = zip(*rows, strict=True)
    assert abs(pred[0] - 1.0) < 1e-6 and within[0] == 1.0
    assert pred[1] < 0.5 and r_gt[1] < 0.5 and s_gt[1] < 0.5 and within[1] == 0.0
    assert t_gt[1] > 0.999 and gt_mask[1] > 0.999


def _about_y(degrees: float) -> torch.Tensor:
    a = torch.deg2rad(torch.tensor(degrees, dtype=torch.float64))
    c, s = torch.cos(a).item(), torch.sin(a).item()
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_red_axis_error_takes_the_closest_symmetric_truth():
    from fsnet.data.components.object_classes import ObjectClass, ObjectClasses

    classes = ObjectClasses([
        ObjectClass("plain", 1, (0.1, 0.1, 0.1), 0.17),
        ObjectClass("half_turn", 2, (0.1, 0.1, 0.1), 0.17, rotations=(_about_y(180).numpy(),), symmetric=True),
        ObjectClass("round", 3, (0.1, 0.1, 0.1), 0.17, circular=True, symmetric=True)])
    R_gt = torch.eye(3).repeat(4, 1, 1)
    R_pred = torch.stack([_about_y(180), _about_y(180), _about_y(170), _about_y(30)])
    category = torch.tensor([0, 1, 1, 2])
    error = _breakdown().red_axis_error_deg(R_pred, R_gt, category, classes)
    assert abs(error[0] - 180) < 1e-3  # no symmetry: a half turn is the largest error
    assert abs(error[1]) < 1e-3 and abs(error[2] - 10) < 1e-3  # measured against the nearer of R and R g
    assert torch.isnan(error[3])  # circular: the x axis is arbitrary


def test_mask_precision_and_recall_against_the_true_mask():
    predicted = torch.tensor([[1, 1, 1, 1, 0, 0], [0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 1]], dtype=torch.bool)
    truth = torch.tensor([[1, 1, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]], dtype=torch.bool)
    precision, recall = _breakdown().mask_precision_recall(predicted, truth)
    assert precision[0] == 0.5 and recall[0] == 1.0  # two of the four predicted points are the object's
    assert torch.isnan(precision[1]) and recall[1] == 0.0  # nothing predicted: no precision, nothing found
    assert precision[2] == 0.0 and torch.isnan(recall[2])
