"""Where a trained FS-Net checkpoint loses accuracy: per-class errors of each predicted quantity.

For every test object (ground-truth boxes) it prints, per class of the data (the NOCS categories, or the objects
of a BOP data set), the median angle between the predicted and true green (y) and red (x) axes, the translation
error (cm), the mean relative size error, and the fractions of green / red errors under 10 degrees. The red error
is the smallest over the class's symmetry rotations (a half turn about y for a BOP object with that discrete
symmetry); for a class circular about y (NOCS bottle, bowl, can; a BOP object with a continuous symmetry) it is
meaningless and shown as ``-``. The network comes from the self-describing checkpoint; the overrides say only
which data (and point settings) to use; ``--test-time NAME=VALUE`` replaces the network's test-time choices
(:data:`fsnet.inference.checkpoint.TEST_TIME_CHOICES`, e.g. the ICP refinement on BOP data).

The segmentation columns give, per class, the median precision and recall of the predicted object mask against the
ground truth (``seg P``, ``seg R``); on BOP data also the share of objects whose ADD(-S) fails (an error not below
the metric's threshold, 0.1 diameter) and the share of those failures with a mask precision under 0.9 (``fail``,
``P<.9|fail``). There it also counts the failures left when ICP (``--test-time icp_iterations=...``) fits the
ground-truth object points instead of the predicted ones, the network's outputs unchanged: how much of what
fails is the segmentation's (without ICP the mask changes no pose, and the two counts agree).

``--iou-oracle`` adds which part limits the box IoU: the fraction of objects over exact IoU 0.5 with the
predicted pose, with one part replaced by the truth (rotation R, translation T or size S), and with the
heads run on the ground-truth object mask instead of the predicted segmentation; plus the fraction within
10 degrees and 10 cm (NOCS rotation rule). With ground-truth boxes every score is 1, so the NOCS AP of a
class is about the square of such a fraction (precision and recall both stay near it along the ranking).

Usage::

    python experiments/pose_error_breakdown.py CKPT [hydra overrides of the run, e.g. +experiment=med5
        model=fsnet_cpu_large data=synthetic_large +schedule=large_cpu] [--max-batches N] [--stage val]
        [--iou-oracle]
    python experiments/pose_error_breakdown.py CKPT +experiment=linemod +schedule=linemod_cpu --stage val
    python experiments/pose_error_breakdown.py CKPT +experiment=linemod ... --stage val --test-time icp_iterations=30
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate

from fsnet.cli.train import datamodule_config
from fsnet.constants import CATEGORIES, is_symmetric
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.geometry.boxes import make_rt
from fsnet.inference.checkpoint import (
    TEST_TIME_CHOICES,
    build_module,
    load_checkpoint,
    parse_test_time_choices,
    with_test_time_choices,
)
from fsnet.metrics.nocs_reference import iou_pair, pose_error_pair
from fsnet.utils.config import compose_config

ORACLES = ("pred", "R=gt", "T=gt", "S=gt", "gt mask")
POOR_PRECISION = 0.9
"""A predicted object mask whose precision is under this counts as a poor segmentation."""


def mask_precision_recall(predicted: torch.Tensor, truth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B,) precision and recall of predicted (B, N) bool object masks against the true ones (NaN where the
    predicted, resp. the true, mask is empty)."""
    hits = (predicted & truth).sum(dim=1).double()
    nan = torch.tensor(float("nan"), dtype=torch.float64)
    predicted_count, true_count = predicted.sum(dim=1), truth.sum(dim=1)
    return (torch.where(predicted_count > 0, hits / predicted_count.clamp(min=1), nan),
            torch.where(true_count > 0, hits / true_count.clamp(min=1), nan))


def axis_angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle in degrees between (B, 3) vectors."""
    cos = torch.nn.functional.cosine_similarity(a, b, dim=-1).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


def red_axis_error_deg(R_pred: torch.Tensor, R_gt: torch.Tensor, category: torch.Tensor,
                       classes: ObjectClasses) -> torch.Tensor:
    """(B,) degrees between the predicted and the true x axis, the smallest over each class's symmetry rotations
    (R_gt g is as true as R_gt); NaN for a class circular about y, whose x axis is arbitrary.

    Args:
        R_pred, R_gt: (B, 3, 3) object-to-camera rotations.
        category: (B,) class indices into ``classes``.
    """
    groups = torch.stack([classes.symmetry_group(int(c)) for c in category]).to(R_gt.dtype)  # (B, G, 3, 3)
    true_x = (R_gt[:, None] @ groups)[..., 0]  # (B, G, 3)
    angles = axis_angle_deg(R_pred[:, None, :, 0].expand_as(true_x), true_x)  # (B, G)
    error = angles.min(dim=1).values
    circular = torch.tensor(classes.circular_table(), dtype=torch.bool)[category]
    return torch.where(circular, torch.full_like(error, float("nan")), error)


def _exact_iou(rotation, translation, size, gt_rt: np.ndarray, gt_size: np.ndarray, symmetric: bool) -> float:
    rt = make_rt(rotation, translation).double().numpy()
    return iou_pair(rt, gt_rt, size.double().numpy(), gt_size, symmetric, "exact")


def iou_oracle_rows(pose: dict, pose_gt_mask: dict, batch: dict) -> list[list[float]]:
    """Per object: exact IoU of the prediction, of R / T / size replaced by the truth, of the prediction on
    the ground-truth mask, and whether it is within 10 degrees and 10 cm."""
    rows = []
    for i in range(len(batch["category"])):
        name = CATEGORIES[int(batch["category"][i])]
        symmetric = is_symmetric(name, handle_visible=bool(batch["handle_visibility"][i]))
        gt = make_rt(batch["R"][i], batch["T"][i]).double().numpy()
        truth = (batch["R"][i], batch["T"][i], batch["size"][i])
        pred = (pose["R"][i], pose["T"][i], pose["size"][i])
        candidates = [pred] + [tuple(truth[k] if k == part else pred[k] for k in range(3)) for part in range(3)]
        candidates.append((pose_gt_mask["R"][i], pose_gt_mask["T"][i], pose_gt_mask["size"][i]))
        ious = [_exact_iou(*c, gt, truth[2].double().numpy(), symmetric) for c in candidates]
        degrees, cm = pose_error_pair(make_rt(pred[0], pred[1]).double().numpy(), gt, symmetric)
        rows.append([*ious, float(degrees <= 10 and cm <= 10)])
    return rows


def add_failures(metric: Any, pose: dict[str, torch.Tensor], batch: dict[str, Any]) -> torch.Tensor:
    """(B,) bool: the objects whose ADD(-S) error is not below the metric's first threshold."""
    error = metric.errors(batch["category"], pose["R"], pose["T"], batch["R"], batch["T"])
    return ~metric.correct(batch["category"], error)[:, 0]


def _class_cells(r: np.ndarray) -> list[str]:
    """One class's printed cells from its rows (category, green, red, T cm, size, seg P, seg R, failed)."""
    med = np.median(r[:, 1:5], axis=0)
    defined = not np.isnan(r[:, 2]).all()
    failed = r[:, 7]
    cells = [f"{med[0]:7.1f}", f"{med[1]:7.1f}" if defined else f"{'-':>7s}", f"{med[2]:6.2f}", f"{med[3]:6.3f}",
             f"{np.mean(r[:, 1] < 10):5.2f}", f"{np.mean(r[:, 2] < 10):5.2f}" if defined else f"{'-':>5s}",
             f"{np.nanmedian(r[:, 5]):5.2f}", f"{np.nanmedian(r[:, 6]):5.2f}"]
    if np.isnan(failed).all():
        return cells + [f"{'-':>5s}", f"{'-':>9s}"]
    fails = r[failed == 1]
    poor = f"{np.mean(fails[:, 5] < POOR_PRECISION):9.2f}" if len(fails) else f"{'-':>9s}"
    return cells + [f"{np.mean(failed == 1):5.2f}", poor]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("overrides", nargs="*", help="the run's Hydra overrides (model size, points, data root)")
    parser.add_argument("--max-batches", type=int, default=None)
    parser.add_argument("--stage", choices=("test", "val"), default="test",
                        help="val: the held-out training scenes (training instances: fitting vs generalising)")
    parser.add_argument("--iou-oracle", action="store_true", help="also the IoU table with true parts substituted")
    parser.add_argument("--test-time", nargs="+", default=[], metavar="NAME=VALUE",
                        help="the network's test-time choices, e.g. icp_iterations=30 (the data's: as overrides)")
    args = parser.parse_args(argv)
    choices = parse_test_time_choices(args.test_time, "--test-time")
    on_data = sorted(n for n in choices if TEST_TIME_CHOICES.get(n, ("model",))[0] == "data")
    if on_data:
        raise SystemExit(f"--test-time {on_data}: the data comes from the overrides here "
                         "(e.g. data.test_points.sphere_factor=...)")
    cfg = compose_config("train", [*args.overrides, "data.num_workers=0", "data.persistent_workers=false"])
    model = build_module(with_test_time_choices(load_checkpoint(args.checkpoint, "pose"), choices))
    model.eval()
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    datamodule.setup("test" if args.stage == "test" else "fit")
    if getattr(model, "refinement", None) is not None and model.refinement.enabled:
        model.set_model_surfaces(getattr(datamodule, "model_surfaces", None), "the data has no object models")
    classes = datamodule.classes
    if args.iou_oracle and classes.names != CATEGORIES:
        raise SystemExit("--iou-oracle: box IoU is a category-level (NOCS) measure; the data has "
                         f"{classes.num_classes} other classes")
    add_metric = None
    if getattr(datamodule, "evaluation", None) == "add":
        from fsnet.metrics.add_accuracy import AddAccuracy

        models = datamodule.evaluation_models()
        add_metric = AddAccuracy(models["model_points"], models["diameters"], models["symmetric"], models["names"])
    rows, oracle = [], []
    with torch.no_grad():
        loader = datamodule.test_dataloader() if args.stage == "test" else datamodule.val_dataloader()
        for i, batch in enumerate(loader):
            if args.max_batches is not None and i >= args.max_batches:
                break
            if len(batch["category"]) == 0:
                continue
            outputs = model(batch)
            pose = model.poses(outputs, batch)
            green = axis_angle_deg(pose["R"][:, :, 1], batch["R"][:, :, 1])
            red = red_axis_error_deg(pose["R"], batch["R"], batch["category"], classes)
            t_cm = (pose["T"] - batch["T"]).norm(dim=-1) * 100
            size = ((pose["size"] - batch["size"]).abs() / batch["size"]).mean(dim=-1)
            precision, recall = mask_precision_recall(outputs["head_mask"], batch["labels"] == 1)
            failed = torch.full_like(green, float("nan"))
            failed_on_true_mask = failed
            if add_metric is not None:
                failed = add_failures(add_metric, pose, batch).to(green.dtype)
                true_mask = {**outputs, "head_mask": batch["labels"] == 1}
                failed_on_true_mask = add_failures(add_metric, model.poses(true_mask, batch), batch).to(green.dtype)
            rows.append(torch.stack([batch["category"].float(), green, red, t_cm, size, precision.to(green.dtype),
                                     recall.to(green.dtype), failed, failed_on_true_mask], dim=1))
            if args.iou_oracle:
                on_gt_mask = model.net(batch["points"], batch["category"], object_mask=batch["labels"] == 1)
                pose_gt_mask = model.poses(on_gt_mask, batch)
                oracle += [[float(batch["category"][j]), *r]
                           for j, r in enumerate(iou_oracle_rows(pose, pose_gt_mask, batch))]
    table = torch.cat(rows).numpy()
    width = max(8, *(len(n) for n in classes.names))
    print(f"{'class':{width}s} {'n':>4s} {'green':>7s} {'red':>7s} {'T cm':>6s} {'size':>6s} {'g<10':>5s} {'r<10':>5s} "
          f"{'seg P':>5s} {'seg R':>5s} {'fail':>5s} {'P<.9|fail':>9s}")
    for c, name in enumerate(classes.names):
        r = table[table[:, 0] == c]
        if len(r):
            print(f"{name:{width}s} {len(r):4d} " + " ".join(_class_cells(r)))
    asymmetric = ~np.isnan(table[:, 2])
    if add_metric is not None:
        failed = table[:, 7] == 1
        poor = table[:, 5] < POOR_PRECISION
        print(f"ADD(-S) failures: {int(failed.sum())} of {len(table)} objects; mask precision under "
              f"{POOR_PRECISION}: {int((poor & failed).sum())} of the failures, {int((poor & ~failed).sum())} of the "
              f"{int((~failed).sum())} others; with the ground-truth mask instead of the predicted one "
              f"{int((table[:, 8] == 1).sum())} failures")
    print(f"all objects: median green {np.median(table[:, 1]):.1f} deg, red (where defined) "
          f"{np.median(table[asymmetric, 2]) if asymmetric.any() else float('nan'):.1f} deg, translation "
          f"{np.median(table[:, 3]):.2f} cm, relative size error {np.median(table[:, 4]):.3f}")
    if oracle:
        o = np.array(oracle)
        print("\nfraction of objects over exact IoU 0.5 (one part from the truth), and within 10deg10cm")
        print(f"{'class':8s} " + " ".join(f"{k:>8s}" for k in ORACLES) + f" {'10d10cm':>8s}")
        per_class = []
        for c, name in enumerate(CATEGORIES):
            r = o[o[:, 0] == c]
            if len(r):
                per_class.append([np.mean(r[:, k] > 0.5) for k in range(1, 6)] + [np.mean(r[:, 6])])
                print(f"{name:8s} " + " ".join(f"{v:8.2f}" for v in per_class[-1]))
        print(f"{'mean':8s} " + " ".join(f"{v:8.2f}" for v in np.mean(per_class, axis=0)))


if __name__ == "__main__":
    main()
