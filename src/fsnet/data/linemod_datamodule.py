"""LightningDataModule of per-object point samples over a BOP folder: LINEMOD instance-level training.

The NOCS pipeline, instance level: :class:`LinemodDataModule` is :class:`fsnet.data.nocs_datamodule.NocsDataModule`
(the same point configs, augmentation, collate function, sampler and loaders) over
:class:`fsnet.data.components.bop_objects.BopObjectDataset`. What differs:

- the classes are the data set's objects, each with its own size and symmetries, and the images and
  instances of each split are :class:`fsnet.data.components.bop_splits.BopSplits`' (validation: whole training
  scenes held out; test: the instances of ``test_targets_bop19.json``);
- evaluation: ADD(-S) (``evaluation: add``, :class:`fsnet.metrics.add_accuracy.AddAccuracy`), over the vertices
  of ``models_eval/`` (else ``models/``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from fsnet.data.components.bop_objects import BopObjectDataset
from fsnet.data.components.bop_splits import BopSplits, BopSplitsMixin
from fsnet.data.components.object_classes import DEFAULT_CONTINUOUS_STEPS
from fsnet.data.components.points import PointConfig
from fsnet.data.nocs_datamodule import NocsDataModule
from fsnet.formats.bop import BopImage
from fsnet.formats.bop.paths import TEST_TARGETS_FILE
from fsnet.formats.detections import load_detections
from fsnet.utils.config import to_plain


class LinemodDataModule(BopSplitsMixin, NocsDataModule):
    """Per-object point samples of a BOP data set (LINEMOD, or the synthetic LINEMOD-like default).

    Args:
        root: the BOP folder (``models/``, ``camera.json``, split folders).
        objects: the object ids to use, in one-hot order (None: every object of ``models_info.json``).
        train_split, test_split: the split folders (LINEMOD: ``train_pbr`` / ``test``; the synthetic data
            ``train`` / ``test``).
        test_targets: the targets file in the root (None: every visible instance of the test split).
        min_visib_fract: training (and validation) instances visible less than this are left out.
        continuous_steps: turns a continuous symmetry about an axis other than the model's y becomes.
        evaluation: ``add`` (ADD(-S)); ``nocs_map`` would score instance poses with the category metric.
        Every other argument: :class:`fsnet.data.nocs_datamodule.NocsDataModule` (``intrinsics`` are each
        image's ``cam_K``; ``augment.taper_categories`` defaults to none, ``train_points.slab_radius_mm`` to
        300 mm for every object).
    """

    def __init__(self, root: str | Path, objects: Sequence[int] | None = None, train_split: str = "train",
                 test_split: str = "test", test_targets: str | None = TEST_TARGETS_FILE,
                 min_visib_fract: float = 0.1, continuous_steps: int = DEFAULT_CONTINUOUS_STEPS,
                 evaluation: str = "add", batch_size: int = 32, eval_batch_size: int | None = None,
                 num_workers: int = 4, persistent_workers: bool = True, pin_memory: bool = False, seed: int = 0,
                 train_fraction: float = 1.0, subset_seed: int = 0, val_split: str = "train",
                 val_frames: int | None = 100, test_boxes: str = "gt", detections: str | Path | None = None,
                 match_iou: float = 0.5, train_points: Mapping[str, Any] | None = None,
                 test_points: Mapping[str, Any] | None = None, augment: Mapping[str, Any] | None = None,
                 group_by_frame: bool = True, cache_frames: int = 1, drop_last: bool = True) -> None:
        # The NOCS defaults name categories (the bottle's slab, tapered bowls and mugs): here nothing by default.
        augment_cfg = {"taper_categories": [], **(to_plain(augment) or {})}
        train_cfg = {"slab_radius_mm": {"default": 300.0}, **(to_plain(train_points) or {})}
        super().__init__(root, batch_size, eval_batch_size, num_workers, persistent_workers, pin_memory, seed,
                         train_fraction, subset_seed, val_split, val_frames, test_boxes, detections, match_iou,
                         None, train_cfg, test_points, augment_cfg, group_by_frame, cache_frames, drop_last)
        self.save_hyperparameters(logger=False)
        self.splits = BopSplits(root, objects, train_split, test_split, test_targets, min_visib_fract,
                                continuous_steps)
        if evaluation not in ("add", "nocs_map"):
            raise ValueError(f"evaluation: expected 'add' or 'nocs_map', got {evaluation!r}")
        self.evaluation = evaluation

    def evaluation_models(self) -> dict[str, Any]:
        """Per class the evaluation model's vertices, diameter and symmetry (:meth:`BopSplits.evaluation_models`)."""
        return self.splits.evaluation_models()

    def model_surfaces(self, count: int, seed: int = 0) -> list[Any]:
        """Per class ``count`` points on its model's surface, metres (:meth:`BopSplits.model_surfaces`)."""
        return self.splits.model_surfaces(count, seed)

    def build_dataset(self, split: str, frames: list[BopImage], cfg: PointConfig, train: bool,
                      detections: bool = False) -> BopObjectDataset:
        dets = load_detections(self.detections_path, self.classes.ids) if detections else None
        return BopObjectDataset(frames, self.classes, replace(cfg, class_names=self.classes.names), train=train,
                                instances=self.splits.instances(frames), detections=dets, seed=self.seed,
                                match_iou=self.match_iou, cache_frames=self.cache_frames)

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets a stage needs; the augmentation learns the class names first."""
        self.augment_cfg = replace(self.augment_cfg, class_names=self.classes.names)
        super().setup(stage)
