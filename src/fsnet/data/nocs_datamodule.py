"""LightningDataModule of per-object point samples over a NOCS-layout folder (NOCS-REAL or synthetic).

Splits:

- train / val / test frames: :mod:`fsnet.data.components.splits` (validation = whole training scenes held out
  of training, by default).
- test objects: every test frame with the ground-truth boxes (``test_boxes: gt``) or the 2D detections of a
  JSON file (``test_boxes: detections``, see :mod:`fsnet.formats.detections`).

Batches are dicts (see :func:`fsnet.data.components.nocs_objects.collate_samples`); dropped samples are
counted in ``batch["dropped"]``. Training batches are augmented in the collate function, inside the
workers (see :mod:`fsnet.data.components.augment` for why).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
from torch.utils.data import DataLoader

from fsnet.data.components.augment import AugmentConfig
from fsnet.data.components.nocs_objects import (
    FrameGroupedSampler,
    NocsCollate,
    NocsObjectDataset,
    seed_worker,
)
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.points import NOCS_CLASSES, PointConfig, default_test_points
from fsnet.data.components.splits import (
    STAGE_SETS,
    check_train_fraction,
    check_val_settings,
    split_frame_lists,
)
from fsnet.formats.detections import load_detections
from fsnet.formats.nocs import NocsFrame, NocsLayout
from fsnet.utils.config import to_plain

TEST_BOXES: tuple[str, ...] = ("gt", "detections")


class NocsDataModule(L.LightningDataModule):
    """Per-object point samples of a NOCS-layout dataset for training, validation and testing.

    Args:
        root: dataset root (holding ``Real/`` and ``obj_models/``).
        batch_size: objects per training batch.
        eval_batch_size: objects per validation/test batch (default: ``batch_size``).
        num_workers: DataLoader worker processes.
        persistent_workers: keep workers alive between epochs (only with ``num_workers > 0``).
        pin_memory: pin batches (for GPU training).
        seed: base seed of the deterministic validation/test sampling.
        train_fraction: fraction 0 < f <= 1 of the training images used (deterministic subset).
        subset_seed: seed of the ``train_fraction`` permutation.
        val_split: ``'train'`` (default: held-out training scenes) or ``'test'`` (watching only); see
            :mod:`fsnet.data.components.splits`.
        val_frames: at least this many validation frames (None: the whole source split).
        test_boxes: ``'gt'`` or ``'detections'``.
        detections: path of the detections JSON (needed with ``test_boxes='detections'``).
        match_iou: 2D IoU a detection needs to take a ground-truth instance's targets.
        intrinsics: camera (mapping with fx, fy, cx, cy); None: the dataset card's, else NOCS-REAL.
        train_points: training :class:`PointConfig` fields (default: the reference values).
        test_points: test :class:`PointConfig` fields (defaults: :func:`default_test_points`); validation
            uses them too, with the training ``min_object_points`` (validation computes losses).
        augment: :class:`AugmentConfig` fields (training only); None or ``{}``: the defaults, all on.
        group_by_frame: train with :class:`FrameGroupedSampler` (objects of a frame in a row; fewer PNG
            decodes) instead of a plain random order.
        cache_frames: decoded frames each worker keeps.
        drop_last: drop the last incomplete training batch.
    """

    def __init__(self, root: str | Path, batch_size: int = 32, eval_batch_size: int | None = None,
                 num_workers: int = 4, persistent_workers: bool = True, pin_memory: bool = False,
                 seed: int = 0,
                 train_fraction: float = 1.0, subset_seed: int = 0, val_split: str = "train",
                 val_frames: int | None = 100, test_boxes: str = "gt", detections: str | Path | None = None,
                 match_iou: float = 0.5, intrinsics: Mapping[str, float] | None = None,
                 train_points: Mapping[str, Any] | None = None, test_points: Mapping[str, Any] | None = None,
                 augment: Mapping[str, Any] | None = None, group_by_frame: bool = True, cache_frames: int = 1,
                 drop_last: bool = True) -> None:
        super().__init__()
        for name, value, low in (("batch_size", batch_size, 1), ("num_workers", num_workers, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")
        if eval_batch_size is not None and (not isinstance(eval_batch_size, int) or eval_batch_size < 1):
            raise ValueError(f"eval_batch_size: expected an int >= 1 or None, got {eval_batch_size!r}")
        check_train_fraction(train_fraction)
        check_val_settings(val_split, val_frames)
        if test_boxes not in TEST_BOXES:
            raise ValueError(f"test_boxes: expected one of {TEST_BOXES}, got {test_boxes!r}")
        if test_boxes == "detections" and detections is None:
            raise ValueError("test_boxes='detections' needs a detections JSON file (data.detections=PATH)")
        self.save_hyperparameters(logger=False)
        self.root = Path(root)
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.persistent_workers = bool(persistent_workers) and num_workers > 0
        self.pin_memory = pin_memory
        self.seed = seed
        self.train_fraction = float(train_fraction)
        self.subset_seed = subset_seed
        self.val_split = val_split
        self.val_frames = val_frames
        self.test_boxes = test_boxes
        self.detections_path = Path(detections) if detections is not None else None
        self.match_iou = match_iou
        self.intrinsics = to_plain(intrinsics)
        self.train_cfg = PointConfig.from_mapping(to_plain(train_points))
        self.test_cfg = PointConfig.from_mapping(to_plain(test_points), **default_test_points())
        self.val_cfg = replace(self.test_cfg, min_object_points=max(1, self.train_cfg.min_object_points))
        self.augment_cfg = AugmentConfig.from_mapping(to_plain(augment))
        self.group_by_frame = group_by_frame
        self.cache_frames = cache_frames
        self.drop_last = drop_last
        self.train_set: NocsObjectDataset | None = None
        self.val_set: NocsObjectDataset | None = None
        self.test_set: NocsObjectDataset | None = None
        self._layout: NocsLayout | None = None

    evaluation = "nocs_map"
    """The metric of validation and test (:class:`fsnet.models.fsnet_module.FSNetModule`)."""

    @property
    def classes(self) -> ObjectClasses:
        """The classes the network's one-hot runs over: the NOCS categories."""
        return NOCS_CLASSES

    # --------------------------------------------------------------------------------------- frames
    @property
    def layout(self) -> NocsLayout:
        """The dataset folder (opened on first use)."""
        if self._layout is None:
            self._layout = NocsLayout(self.root)
        return self._layout

    def split_frames(self, stage: str | None = None) -> dict[str, list[NocsFrame]]:
        """The frames of the sets a stage needs (:data:`STAGE_SETS`; None: train, val and test); no labels read."""
        return split_frame_lists(self.layout, self.val_split, self.val_frames, self.train_fraction,
                                 self.subset_seed, STAGE_SETS.get(stage, STAGE_SETS[None]))

    def build_dataset(self, split: str, frames: list[NocsFrame], cfg: PointConfig, train: bool,
                      detections: bool = False) -> NocsObjectDataset:
        """The object dataset of given frames of ``split`` (what ``setup`` builds each set with)."""
        dets = load_detections(self.detections_path) if detections else None
        return NocsObjectDataset(self.layout, split, frames, cfg, train=train, detections=dets,
                                 intrinsics=self.intrinsics, seed=self.seed, match_iou=self.match_iou,
                                 cache_frames=self.cache_frames)

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets a stage needs (``fit``, ``validate``, ``test``, ``predict`` or None: all)."""
        frames = self.split_frames(stage)
        if stage in (None, "fit") and self.train_set is None:
            self.train_set = self.build_dataset("train", frames["train"], self.train_cfg, train=True)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self.build_dataset(self.val_split, frames["val"], self.val_cfg, train=False)
        if stage in (None, "test", "predict") and self.test_set is None:
            self.test_set = self.build_dataset("test", frames["test"], self.test_cfg, train=False,
                                          detections=self.test_boxes == "detections")

    # --------------------------------------------------------------------------------------- loaders
    def _loader(self, dataset: NocsObjectDataset | None, train: bool, name: str) -> DataLoader:
        if dataset is None:
            raise RuntimeError(f"{name}: call setup() first")
        cfg = dataset.cfg
        kwargs: dict[str, Any] = {
            "batch_size": self.batch_size if train else self.eval_batch_size,
            "num_workers": self.num_workers,
            "persistent_workers": self.persistent_workers,
            "pin_memory": self.pin_memory,
            "worker_init_fn": seed_worker,
            "collate_fn": NocsCollate(cfg.n_points, self.augment_cfg if train else None),
            "drop_last": self.drop_last and train,
        }
        if train and self.group_by_frame:
            sampler = FrameGroupedSampler(dataset.item_frames, shuffle=True)
            # Lightning builds a fit's first iterator before it calls set_epoch (with the same number), and
            # worker processes take their first indices right then: a resumed run would start with epoch 0's
            # order otherwise. (current_epoch still says 0 here when resuming from the end of epoch 0.)
            if self.trainer is not None:
                sampler.set_epoch(self.trainer.fit_loop.epoch_progress.current.processed)
            kwargs["sampler"] = sampler
        else:
            kwargs["shuffle"] = train
        return DataLoader(dataset, **kwargs)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, True, "train_dataloader")

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, False, "val_dataloader")

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, False, "test_dataloader")

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, False, "predict_dataloader")

    def frame_targets(self, stage: str, frame_index: int) -> dict[str, np.ndarray]:
        """Ground truth of a whole frame of the ``'val'`` or ``'test'`` set (for the NOCS mAP)."""
        dataset = {"val": self.val_set, "test": self.test_set}.get(stage)
        if dataset is None:
            raise ValueError(f"frame_targets: stage must be 'val' or 'test' after setup, got {stage!r}")
        return dataset.frame_targets(frame_index)
