"""The frame loop every ``fsnet-eval`` evaluation shares: each image of a test split through a
:class:`PoseEstimator`, timed per stage, with the same samples as the test DataModule.

The split is a per-object test dataset (:class:`fsnet.data.components.nocs_objects.NocsObjectDataset`,
:class:`fsnet.data.components.bop_objects.BopObjectDataset`); :class:`EvalDataset` names what the loop reads
of it. With ground-truth boxes or a detections file the objects are the dataset's items of each image, in slot
order, so :meth:`PoseEstimator.estimate_objects` draws each sample from the generator the dataset draws it from
(:func:`fsnet.data.components.object_items.evaluation_generator`); with the detector they are its boxes.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm import tqdm

from fsnet.data.components.object_items import ObjectQuery
from fsnet.formats.images import encode_png
from fsnet.inference.frame_poses import STAGES, FramePoses
from fsnet.inference.pose_estimator import BATCH_POLICY, PoseEstimator
from fsnet.utils.atomic import atomic_write_bytes
from fsnet.visualization.pose_drawing import draw_frame_poses

BOX_SOURCES: tuple[str, ...] = ("gt", "detections", "detector")
"""Where the 2D boxes of ``fsnet-eval`` come from."""
BOX_NAMES: dict[str, str] = {"gt": "ground-truth", "detections": "detector", "detector": "detector"}
"""How the printed tables name the boxes (as ``fsnet-train`` does)."""


class EvalDataset(Protocol):
    """What the loop reads of a per-object test dataset."""

    frames: Sequence[Any]  # each with ``name`` and ``load_color() -> (H, W, 3) uint8 RGB``

    def frame_images(self, frame_index: int) -> tuple[np.ndarray, np.ndarray]: ...
    def frame_camera(self, frame_index: int) -> tuple[torch.Tensor, float]: ...
    def frame_targets(self, frame_index: int) -> dict[str, np.ndarray]: ...
    def items_of_frame(self, frame_index: int) -> np.ndarray: ...
    def object_query(self, index: int) -> ObjectQuery: ...


@dataclass(frozen=True)
class EvalResult:
    """What an evaluation of a split wrote and computed.

    Attributes:
        out: the output folder.
        metrics: the ``metrics.json`` document.
        timing: the ``timing.json`` document.
        tables: the headline numbers (NOCS: ``{iou mode: headline table}``, AP fractions; BOP: the ADD(-S)
            document's ``add_s`` and ``add_s_auc``, fractions per object and ``mean``).
        text: the tables as printed.
    """

    out: Path
    metrics: dict[str, Any]
    timing: dict[str, Any]
    tables: dict[str, Any]
    text: str


@dataclass
class StageTimes:
    """Milliseconds per image: ``stages`` per stage of :data:`STAGES` and ``total``; ``read`` the PNG decoding."""

    stages: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in (*STAGES, "total")})
    read: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class FrameRun:
    """One image's estimates.

    Attributes:
        index: the image's index in the dataset.
        poses: the estimates (metres).
        K: (3, 3) float64 intrinsics of the image.
        color: (H, W, 3) uint8 RGB when decoded (detector boxes, or a frame to draw), else None.
    """

    index: int
    poses: FramePoses
    K: torch.Tensor
    color: np.ndarray | None


def check_box_source(boxes: str, estimator: PoseEstimator) -> None:
    """Raise a ValueError unless ``boxes`` is one of :data:`BOX_SOURCES` the estimator can serve."""
    if boxes not in BOX_SOURCES:
        raise ValueError(f"boxes: expected one of {BOX_SOURCES}, got {boxes!r}")
    if boxes == "detector" and estimator.detector is None:
        raise ValueError("boxes=detector needs a detector checkpoint (detector_ckpt=PATH)")


def run_frames(estimator: PoseEstimator, dataset: EvalDataset, boxes: str, times: StageTimes,
               draw_frames: int = 0, desc: str = "frames", progress: bool | None = None) -> Iterator[FrameRun]:
    """Estimate every image of ``dataset``, appending each image's stage times to ``times``.

    Args:
        estimator: the networks.
        dataset: the split's objects, built with the estimator's point settings and seed.
        boxes: one of :data:`BOX_SOURCES` (``detections``: the dataset's items are the detections).
        times: filled as the images pass.
        draw_frames: the first ``draw_frames`` images also decode their colour image (for pictures).
        desc: the progress bar's label.
        progress: show a progress bar (None: only on a terminal).
    """
    check_box_source(boxes, estimator)
    for f in tqdm(range(len(dataset.frames)), desc=desc, unit="frame", file=sys.stderr,
                  disable=None if progress is None else not progress):
        frame = dataset.frames[f]
        t0 = time.perf_counter()
        depth, mask = dataset.frame_images(f)
        color = frame.load_color() if boxes == "detector" or f < draw_frames else None
        times.read.append(1000 * (time.perf_counter() - t0))
        K, depth_scale = dataset.frame_camera(f)
        start = time.perf_counter()
        if boxes == "detector":
            queries, frame_mask = estimator.detect(color, frame.name), None
        else:
            queries, frame_mask = [dataset.object_query(int(i)) for i in dataset.items_of_frame(f)], mask
        detect_ms = 1000 * (time.perf_counter() - start) if boxes == "detector" else 0.0
        poses = estimator.estimate_objects(depth, K, queries, frame_index=f, depth_scale=depth_scale,
                                           mask=frame_mask, frame_name=frame.name)
        total_ms = 1000 * (time.perf_counter() - start)
        for stage, value in {**poses.timings, "detect": detect_ms, "total": total_ms}.items():
            times.stages[stage].append(value)
        yield FrameRun(f, poses, K, color)


def stage_statistics(values_ms: Sequence[float]) -> dict[str, float]:
    """``{mean, median, p90}`` milliseconds of a stage over the frames (zeros for no frames)."""
    v = np.asarray(values_ms, dtype=np.float64)
    if v.size == 0:
        return {"mean": 0.0, "median": 0.0, "p90": 0.0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p90": float(np.percentile(v, 90))}


def timing_document(estimator: PoseEstimator, times: StageTimes, boxes: str) -> dict[str, Any]:
    """``timing.json``: per stage statistics, frames per second end to end, and how they were measured."""
    total = stage_statistics(times.stages["total"])
    return {
        "frames": len(times.stages["total"]),
        "boxes": boxes,
        "stages_ms": {stage: stage_statistics(times.stages[stage]) for stage in (*STAGES, "total")},
        "frames_per_second": 1000.0 / total["mean"] if total["mean"] > 0 else None,
        "read_ms": stage_statistics(times.read),
        "device": str(estimator.device),
        "torch_threads": torch.get_num_threads(),
        "batch_policy": BATCH_POLICY,
        "fused": estimator.fused,
        "precision": estimator.precision,
        "note": "total = detect + points + network + post, from the decoded images to the poses; reading and "
                "decoding the PNGs (read_ms) is not part of it",
    }


def frame_overlay(run: FrameRun, gt: dict[str, np.ndarray]) -> np.ndarray:
    """The colour image of ``run`` with the ground-truth (white) and predicted boxes and axes, RGB uint8.

    Args:
        run: an image's estimates, its colour image decoded.
        gt: the image's ground truth: ``RTs (G, 4, 4)`` ``[R | t]`` metres, ``scales (G, 3)`` box sides, metres.
    """
    predicted = [(o.R, o.t, o.size, f"{o.category} {o.score:.2f}") for o in run.poses.objects]
    truth = [(rt[:3, :3], rt[:3, 3], size) for rt, size in zip(gt["RTs"], gt["scales"], strict=True)]
    return draw_frame_poses(run.color, run.K.numpy(), predicted, truth)


def write_overlay(folder: Path, frame_name: str, run: FrameRun, gt: dict[str, np.ndarray]) -> Path:
    """Write :func:`frame_overlay` as ``folder/<frame name, / as _>.png``; returns the path."""
    overlay = frame_overlay(run, gt)
    return atomic_write_bytes(folder / (frame_name.replace("/", "_") + ".png"),
                              encode_png(np.ascontiguousarray(overlay[..., ::-1])))
