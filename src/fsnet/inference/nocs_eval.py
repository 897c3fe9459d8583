"""The evaluation behind ``fsnet-eval``: every frame of a NOCS-layout split through a :class:`PoseEstimator`,
written as NOCS result files, scored, timed and drawn.

Outputs under ``out``::

    results/results_<split>_<scene>_<frame>.pkl   one per image (fsnet.formats.nocs_results)
    metrics.json                                 fsnet-score's document (nocs_legacy and exact)
    timing.json                                  per stage mean / median / p90 ms, frames/s, device, threads
    curves.png                                   AP against IoU, rotation and translation thresholds
    poses/<split>_<scene>_<frame>.png            predicted and ground-truth boxes, for the first frames

The 2D boxes come from the ground truth (``gt``), a detections file (``detections``, matched to the ground
truth as the test DataModule does) or the detector checkpoint (``detector``); every frame's objects pass the
shape network as one batch. With ground-truth boxes the samples, hence the numbers, are those of
``fsnet-train train=false`` on the same checkpoint.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from fsnet.data.components.nocs_objects import NocsObjectDataset
from fsnet.formats.images import encode_png
from fsnet.formats.nocs import SUBSET_DIR
from fsnet.formats.nocs_results import GT_PREFIX, PRED_PREFIX, result_file_name, result_image, write_result_file
from fsnet.inference.frame_poses import STAGES, FramePoses
from fsnet.inference.pose_estimator import BATCH_POLICY, PoseEstimator
from fsnet.metrics.metrics_document import DEFAULT_IOU_MODES, metrics_document, score_images
from fsnet.metrics.nocs_map import format_tables, headline
from fsnet.utils.atomic import atomic_write_bytes, atomic_write_json
from fsnet.visualization.curves import plot_ap_curves
from fsnet.visualization.pose_drawing import draw_frame_poses

BOX_SOURCES: tuple[str, ...] = ("gt", "detections", "detector")
"""Where the 2D boxes of ``fsnet-eval`` come from."""
BOX_NAMES: dict[str, str] = {"gt": "ground-truth", "detections": "detector", "detector": "detector"}
"""How the printed tables name the boxes (as ``fsnet-train`` does)."""


@dataclass(frozen=True)
class EvalResult:
    """What :func:`evaluate_split` wrote and computed.

    Attributes:
        out: the output folder.
        metrics: the ``metrics.json`` document.
        timing: the ``timing.json`` document.
        tables: ``{iou mode: headline table}`` (AP fractions).
        text: the tables as printed.
    """

    out: Path
    metrics: dict[str, Any]
    timing: dict[str, Any]
    tables: dict[str, dict[str, dict[str, float]]]
    text: str


def stage_statistics(values_ms: Sequence[float]) -> dict[str, float]:
    """``{mean, median, p90}`` milliseconds of a stage over the frames (zeros for no frames)."""
    v = np.asarray(values_ms, dtype=np.float64)
    if v.size == 0:
        return {"mean": 0.0, "median": 0.0, "p90": 0.0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p90": float(np.percentile(v, 90))}


def timing_document(estimator: PoseEstimator, stage_ms: dict[str, list[float]], read_ms: list[float],
                    boxes: str) -> dict[str, Any]:
    """``timing.json``: per stage statistics, frames per second end to end, and how they were measured."""
    total = stage_statistics(stage_ms["total"])
    return {
        "frames": len(stage_ms["total"]),
        "boxes": boxes,
        "stages_ms": {stage: stage_statistics(stage_ms[stage]) for stage in (*STAGES, "total")},
        "frames_per_second": 1000.0 / total["mean"] if total["mean"] > 0 else None,
        "read_ms": stage_statistics(read_ms),
        "device": str(estimator.device),
        "torch_threads": torch.get_num_threads(),
        "batch_policy": BATCH_POLICY,
        "fused": estimator.fused,
        "note": "total = detect + points + network + post, from the decoded images to the poses; reading and "
                "decoding the PNGs (read_ms) is not part of it",
    }


def frame_overlay(color: np.ndarray, K: torch.Tensor, poses: FramePoses, gt: dict[str, np.ndarray]) -> np.ndarray:
    """The colour frame with the ground-truth (white) and predicted boxes and axes, RGB uint8."""
    predicted = [(o.R, o.t, o.size, f"{o.category} {o.score:.2f}") for o in poses.objects]
    truth = [(rt[:3, :3], rt[:3, 3], size) for rt, size in zip(gt["RTs"], gt["scales"], strict=True)]
    return draw_frame_poses(color, K.numpy(), predicted, truth)


def evaluate_split(estimator: PoseEstimator, dataset: NocsObjectDataset, boxes: str, out: str | Path,
                   draw_frames: int = 8, iou_modes: Sequence[str] = DEFAULT_IOU_MODES,
                   progress: bool | None = None) -> EvalResult:
    """Run, write, score and time every frame of ``dataset``.

    Args:
        estimator: the networks.
        dataset: the split's objects (ground-truth rows, or matched detections for ``boxes='detections'``) built
            with the estimator's point settings and seed.
        boxes: one of :data:`BOX_SOURCES`.
        out: the output folder (see the module docstring).
        draw_frames: how many frames (the first ones) get an overlay picture.
        iou_modes: the metric's IoU modes.
        progress: show a progress bar (None: only on a terminal).
    """
    if boxes not in BOX_SOURCES:
        raise ValueError(f"boxes: expected one of {BOX_SOURCES}, got {boxes!r}")
    if boxes == "detector" and estimator.detector is None:
        raise ValueError("boxes=detector needs a detector checkpoint (detector_ckpt=PATH)")
    out = Path(out)
    results_dir = out / "results"
    images: list[tuple[str, dict]] = []
    stage_ms: dict[str, list[float]] = {stage: [] for stage in (*STAGES, "total")}
    read_ms: list[float] = []
    K = dataset.K
    for f in tqdm(range(len(dataset.frames)), desc=f"{dataset.split} frames", unit="frame", file=sys.stderr,
                  disable=None if progress is None else not progress):
        frame = dataset.frames[f]
        t0 = time.perf_counter()
        depth, mask = dataset.frame_images(f)
        color = frame.load_color() if boxes == "detector" or f < draw_frames else None
        read_ms.append(1000 * (time.perf_counter() - t0))
        start = time.perf_counter()
        if boxes == "detector":
            queries, frame_mask = estimator.detect(color, frame.name), None
        else:
            queries, frame_mask = [dataset.object_query(int(i)) for i in dataset.items_of_frame(f)], mask
        detect_ms = 1000 * (time.perf_counter() - start) if boxes == "detector" else 0.0
        poses = estimator.estimate_objects(depth, K, queries, frame_index=f, mask=frame_mask, frame_name=frame.name)
        total_ms = 1000 * (time.perf_counter() - start)
        for stage, value in {**poses.timings, "detect": detect_ms, "total": total_ms}.items():
            stage_ms[stage].append(value)

        gt = dataset.frame_targets(f)
        objects = poses.objects
        image = result_image(
            f"{SUBSET_DIR}/{frame.name}",
            {"class_ids": gt["class_ids"], "bboxes": dataset.frame_boxes(f), "R": gt["RTs"][:, :3, :3],
             "t": gt["RTs"][:, :3, 3], "size": gt["scales"], "handle_visibility": gt["handle_visibility"]},
            {"class_ids": [o.class_id for o in objects],
             "bboxes": [[o.box[1], o.box[0], o.box[3], o.box[2]] for o in objects],
             "scores": [o.score for o in objects], "R": [o.R for o in objects], "t": [o.t for o in objects],
             "size": [o.size for o in objects]})
        path = write_result_file(results_dir / result_file_name(frame.name), image)
        images.append((f"{path}: image 0", image))
        if color is not None and f < draw_frames:
            overlay = frame_overlay(color, K, poses, gt)
            name = frame.name.replace("/", "_") + ".png"
            atomic_write_bytes(out / "poses" / name, encode_png(np.ascontiguousarray(overlay[..., ::-1])))

    results, count = score_images(images, iou_modes, pred_prefix=PRED_PREFIX, gt_prefix=GT_PREFIX)
    document = metrics_document(results, count)
    atomic_write_json(out / "metrics.json", document)
    timing = timing_document(estimator, stage_ms, read_ms, boxes)
    atomic_write_json(out / "timing.json", timing)
    plot_ap_curves(document, out / "curves.png")
    tables = {mode: headline(result) for mode, result in results.items()}
    return EvalResult(out, document, timing, tables, format_tables(tables, dataset.split, BOX_NAMES[boxes]))
