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

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from fsnet.data.components.nocs_objects import NocsObjectDataset
from fsnet.formats.detections import load_detections
from fsnet.formats.nocs import SUBSET_DIR, NocsLayout
from fsnet.formats.nocs_results import GT_PREFIX, PRED_PREFIX, result_file_name, result_image, write_result_file
from fsnet.inference.frame_poses import FramePoses
from fsnet.inference.pose_estimator import PoseEstimator
from fsnet.inference.split_run import BOX_NAMES, EvalResult, StageTimes, run_frames, timing_document, write_overlay
from fsnet.metrics.metrics_document import DEFAULT_IOU_MODES, metrics_document, score_images
from fsnet.metrics.nocs_map import format_tables, headline
from fsnet.utils.atomic import atomic_write_json
from fsnet.visualization.curves import plot_ap_curves

HAS_OBJECT_MODELS = False
"""Category-level data: no model of the test instances (``fsnet-eval`` hands none to the ICP refinement)."""


def evaluate_split(estimator: PoseEstimator, dataset: NocsObjectDataset, boxes: str, out: str | Path,
                   draw_frames: int = 8, iou_modes: Sequence[str] = DEFAULT_IOU_MODES,
                   progress: bool | None = None) -> EvalResult:
    """Run, write, score and time every frame of ``dataset``.

    Args:
        estimator: the networks.
        dataset: the split's objects (ground-truth rows, or matched detections for ``boxes='detections'``) built
            with the estimator's point settings and seed.
        boxes: one of :data:`fsnet.inference.split_run.BOX_SOURCES`.
        out: the output folder (see the module docstring).
        draw_frames: how many frames (the first ones) get an overlay picture.
        iou_modes: the metric's IoU modes.
        progress: show a progress bar (None: only on a terminal).
    """
    out = Path(out)
    images: list[tuple[str, dict]] = []
    times = StageTimes()
    for run in run_frames(estimator, dataset, boxes, times, draw_frames, f"{dataset.split} frames", progress):
        frame, gt = dataset.frames[run.index], dataset.frame_targets(run.index)
        image = result_image(f"{SUBSET_DIR}/{frame.name}", ground_truth_part(dataset, run.index, gt),
                             prediction_part(run.poses))
        path = write_result_file(out / "results" / result_file_name(frame.name), image)
        images.append((f"{path}: image 0", image))
        if run.color is not None and run.index < draw_frames:
            write_overlay(out / "poses", frame.name, run, gt)

    results, count = score_images(images, iou_modes, pred_prefix=PRED_PREFIX, gt_prefix=GT_PREFIX)
    document = metrics_document(results, count)
    atomic_write_json(out / "metrics.json", document)
    timing = timing_document(estimator, times, boxes)
    atomic_write_json(out / "timing.json", timing)
    plot_ap_curves(document, out / "curves.png")
    tables = {mode: headline(result) for mode, result in results.items()}
    return EvalResult(out, document, timing, tables, format_tables(tables, dataset.split, BOX_NAMES[boxes]))


def ground_truth_part(dataset: NocsObjectDataset, frame_index: int, gt: dict[str, Any]) -> dict[str, Any]:
    """The ``gt_*`` entries of a frame's result file (:func:`result_image`) from its targets ``gt``."""
    return {"class_ids": gt["class_ids"], "bboxes": dataset.frame_boxes(frame_index), "R": gt["RTs"][:, :3, :3],
            "t": gt["RTs"][:, :3, 3], "size": gt["scales"], "handle_visibility": gt["handle_visibility"]}


def prediction_part(poses: FramePoses) -> dict[str, list]:
    """The ``pred_*`` entries of a frame's result file (:func:`result_image`): boxes as ``[y1, x1, y2, x2]``."""
    objects = poses.objects
    return {"class_ids": [o.class_id for o in objects],
            "bboxes": [[o.box[1], o.box[0], o.box[3], o.box[2]] for o in objects],
            "scores": [o.score for o in objects], "R": [o.R for o in objects], "t": [o.t for o in objects],
            "size": [o.size for o in objects]}


def eval_dataset(cfg: DictConfig, estimator: PoseEstimator) -> NocsObjectDataset:
    """The ``split`` of ``data.root`` with the checkpoint's point settings and seed; the camera is
    ``data.intrinsics``, else the checkpoint's, else the dataset's
    (:func:`fsnet.data.components.nocs_objects.resolve_intrinsics`)."""
    intrinsics = cfg.data.get("intrinsics")
    intrinsics = OmegaConf.to_container(intrinsics) if intrinsics is not None else (
        estimator.camera.to_dict() if estimator.camera is not None else None)
    detections = load_detections(cfg.data.detections) if cfg.boxes == "detections" else None
    return NocsObjectDataset(NocsLayout(cfg.data.root), cfg.split, points=estimator.points, train=False,
                             detections=detections, intrinsics=intrinsics, seed=estimator.seed,
                             match_iou=cfg.data.get("match_iou", 0.5))


def evaluate_config(cfg: DictConfig, estimator: PoseEstimator) -> EvalResult:
    """``conf/eval.yaml``'s evaluation of a NOCS-layout data config: :func:`eval_dataset`, then
    :func:`evaluate_split`."""
    return evaluate_split(estimator, eval_dataset(cfg, estimator), cfg.boxes, cfg.out, cfg.draw_frames,
                          progress=cfg.progress)
