"""experiments/pose_error_breakdown.py: the IoU oracle credits exactly the part that was wrong."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from fsnet.constants import CATEGORIES


def _breakdown():
    path = Path(__file__).resolve().parents[2] / "experiments" / "pose_error_breakdown.py"
    spec = importlib.util.spec_from_file_location("pose_error_breakdown", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
