"""Benchmark: NOCS mAP on the full grids for 2750 images (NOCS-REAL test size) with 5-6 objects each.

Prints the vectorised metric's seconds per IoU mode, and the speed-up against the straightforward per-pair
loop transcription (``fsnet.metrics.nocs_reference``) run in the same script on a subset and scaled per
image. The last line is the headline figure: seconds for 2750 images in the default (nocs_legacy) mode.

    .venv/bin/python experiments/bench_metrics.py [--images 2750] [--subset 40] [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from fsnet.metrics.nocs_map import NocsPoseMAP
from fsnet.metrics.nocs_reference import evaluate_reference

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the random result sets the tests use
from random_results import random_nocs_results, split_result  # noqa: E402


def run_metric(images, mode: str) -> tuple[float, dict]:
    start = time.perf_counter()
    metric = NocsPoseMAP(iou_mode=mode)
    preds, targets = zip(*(split_result(im) for im in images), strict=True)
    metric.update(list(preds), list(targets))
    result = metric.compute()
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=2750)
    parser.add_argument("--subset", type=int, default=40, help="images for the per-pair loop baseline")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--modes", nargs="+", default=["nocs_legacy", "aabb", "exact"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    images = random_nocs_results(args.images, seed=0)
    n_obj = sum(len(im["gt_class_ids"]) for im in images)
    n_pred = sum(len(im["pred_class_ids"]) for im in images)
    print(f"{args.images} images, {n_obj} ground-truth objects, {n_pred} predictions, {args.threads} threads")
    print("grids: IoU 0..1 by 0.01 (101), 0..60 deg by 1 (+360), 0..10 cm by 0.5 (+100)")

    subset = images[: args.subset]
    start = time.perf_counter()
    reference = evaluate_reference(subset, "nocs_legacy")
    loop_per_image = (time.perf_counter() - start) / len(subset)
    sub_seconds, sub_result = run_metric(subset, "nocs_legacy")
    diff = max(np.nanmax(np.abs(sub_result[k].numpy() - reference[k])) for k in ("iou_ap", "pose_ap"))
    print(f"per-pair loop: {loop_per_image * 1e3:.1f} ms/image on {len(subset)} images "
          f"(extrapolated {loop_per_image * args.images:.0f} s for {args.images}); "
          f"max |AP difference| vs vectorised {diff:.1e}")

    seconds = {}
    for mode in args.modes:
        seconds[mode], result = run_metric(images, mode)
        mean = result["iou_ap"][-1, 50].item(), result["pose_ap"][-1, 10, 10].item()
        print(f"{mode:>12}: {seconds[mode]:.2f} s  (IoU50 {mean[0]:.3f}, 10deg5cm {mean[1]:.3f}), "
              f"speed-up vs per-pair loop x{loop_per_image * args.images / seconds[mode]:.0f}")
    headline_mode = "nocs_legacy" if "nocs_legacy" in seconds else args.modes[0]
    print(f"full grids, {args.images} images, {headline_mode}: {seconds[headline_mode]:.2f} s")


if __name__ == "__main__":
    main()
