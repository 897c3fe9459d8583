"""The evaluation behind ``fsnet-eval`` on a BOP folder (``data=linemod``, ``data=linemod_synthetic``): every
test image through a :class:`PoseEstimator`, written as a BOP results CSV, scored with ADD(-S), timed and drawn.

Outputs under ``out``::

    results.csv                         BOP results (fsnet.formats.bop.results): one line per estimate
    metrics.json                        fsnet-score --bop ROOT results.csv --objects <the model's>, by construction
    timing.json                         per stage mean / median / p90 ms, frames/s, device, threads
    poses/<split>_<scene>_<image>.png   predicted and ground-truth boxes (the objects' own), for the first images

The images and their targets are the test DataModule's (:class:`fsnet.data.linemod_datamodule.LinemodDataModule`
over the checkpoint's objects: the test split's images that ``test_targets_bop19.json`` names). The 2D boxes are
the targets' ground-truth boxes (``gt``), a detections file on BOP image names (``detections``) or the detector
checkpoint (``detector``). With ground-truth boxes the samples, hence the ADD(-S) numbers, are those of
``fsnet-train +experiment=linemod train=false`` on the same checkpoint. No ``curves.png``: there is no AP here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from fsnet.cli.score_bop import score_bop  # the command's own scorer: metrics.json is what it writes
from fsnet.data.components.bop_objects import BopObjectDataset
from fsnet.data.components.bop_splits import BopSplits
from fsnet.data.linemod_datamodule import LinemodDataModule
from fsnet.formats.bop import BOP_UNIT_M, BopImage
from fsnet.formats.bop.results import BopEstimate, write_results
from fsnet.inference.frame_poses import FramePoses
from fsnet.inference.pose_estimator import PoseEstimator
from fsnet.inference.split_run import BOX_NAMES, EvalResult, StageTimes, run_frames, timing_document, write_overlay
from fsnet.metrics.add_accuracy import format_add_table
from fsnet.utils.atomic import atomic_write_json
from fsnet.utils.config import to_plain

HAS_OBJECT_MODELS = True
"""A BOP folder holds every object's model (``models/``): ``fsnet-eval`` hands it to the ICP refinement."""
TEST_STAGE = "test"
"""The stage the tables name, as ``fsnet-train`` prints them (the split folder is ``data.test_split``)."""


def eval_datamodule(data: DictConfig | dict[str, Any], estimator: PoseEstimator, boxes: str) -> LinemodDataModule:
    """The data config's DataModule over the checkpoint's objects and seed, set up for testing.

    Args:
        data: the ``data`` group (``data=linemod`` or ``linemod_synthetic``; its ``generate`` is fsnet-train's).
        estimator: the networks (their classes are BOP obj ids).
        boxes: ``detections`` tests on ``data.detections``; otherwise the targets' ground-truth boxes.

    Raises:
        ValueError: the folder lacks the targets file (metrics.json scores its targets).
    """
    kwargs = {k: v for k, v in to_plain(data).items() if k not in ("_target_", "generate")}
    kwargs.update(objects=list(estimator.classes.ids), seed=estimator.seed, num_workers=0, persistent_workers=False,
                  test_boxes="detections" if boxes == "detections" else "gt")
    datamodule = LinemodDataModule(**kwargs)
    targets = datamodule.splits.test_targets
    if targets is None or not (datamodule.layout.root / targets).is_file():
        raise ValueError(f"data.test_targets: fsnet-eval scores the targets file of the BOP folder, but "
                         f"{datamodule.layout.root} has no {targets!r} (name one, e.g. test_targets_bop19.json)")
    datamodule.setup("test")
    return datamodule


def image_estimates(image: BopImage, poses: FramePoses, seconds: float) -> list[BopEstimate]:
    """An image's estimates as results lines: translations in millimetres, ``time`` the image's seconds."""
    return [BopEstimate(image.scene.scene_id, image.im_id, o.class_id, o.score, o.R, o.t / BOP_UNIT_M, seconds)
            for o in poses.objects]


def evaluate_split(estimator: PoseEstimator, dataset: BopObjectDataset, splits: BopSplits, boxes: str,
                   out: str | Path, draw_frames: int = 8, progress: bool | None = None) -> EvalResult:
    """Run, write, score and time every image of ``dataset``.

    Args:
        estimator: the networks.
        dataset: the test images' targets (or matched detections for ``boxes='detections'``).
        splits: the BOP folder's splits (root, test split and targets file the score reads).
        boxes: one of :data:`fsnet.inference.split_run.BOX_SOURCES`.
        out: the output folder (see the module docstring).
        draw_frames: how many images (the first ones) get an overlay picture.
        progress: show a progress bar (None: only on a terminal).
    """
    out = Path(out)
    estimates: list[BopEstimate] = []
    times = StageTimes()
    for run in run_frames(estimator, dataset, boxes, times, draw_frames, f"{splits.test_split} images", progress):
        image = dataset.frames[run.index]
        estimates += image_estimates(image, run.poses, times.stages["total"][-1] / 1000)
        if run.color is not None and run.index < draw_frames:
            write_overlay(out / "poses", image.name, run, dataset.frame_targets(run.index))
    results = write_results(out / "results.csv", estimates)
    document = score_bop(splits.root, results, splits.test_targets, splits.test_split, estimator.classes.ids)
    atomic_write_json(out / "metrics.json", document)
    timing = timing_document(estimator, times, boxes)
    atomic_write_json(out / "timing.json", timing)
    text = f"{TEST_STAGE} split, {BOX_NAMES[boxes]} boxes, ADD(-S) (percent)\n{format_add_table(document)}"
    tables = {key: document[key] for key in ("add_s", "add_s_auc")}
    return EvalResult(out, document, timing, tables, text)


def evaluate_config(cfg: DictConfig, estimator: PoseEstimator) -> EvalResult:
    """``conf/eval.yaml``'s evaluation of a BOP data config: the test DataModule's targets, then
    :func:`evaluate_split`.

    Raises:
        ValueError: ``split`` other than ``test`` (a BOP folder is evaluated on its targets' split,
            ``data.test_split``), or no targets file.
    """
    if cfg.split != "test":
        raise ValueError(f"split: a BOP folder is evaluated on its test split (data.test_split={cfg.data.test_split}"
                         f", the targets' split), got split={cfg.split}")
    datamodule = eval_datamodule(cfg.data, estimator, cfg.boxes)
    return evaluate_split(estimator, datamodule.test_set, datamodule.splits, cfg.boxes, cfg.out, cfg.draw_frames,
                          cfg.progress)
