"""LightningDataModule of per-object point samples over a NOCS-layout folder (NOCS-REAL or synthetic).

Splits:

- train: the frames of ``Real/train_list.txt``; ``train_fraction`` keeps a deterministic subset of the
  training IMAGES (a fixed permutation drawn from ``subset_seed``; a smaller fraction gives a subset of a
  larger one), as in the paper's data-efficiency study.
- val: by default ``val_frames`` frames of the TEST split, evenly spaced along ``test_list.txt`` so that
  every scene is represented and the choice is the same in every run. It is meant for watching training
  (losses, a quick mAP), not for tuning on the test set; ``val_split: train`` takes the evenly spaced
  frames from the training list instead and removes them from training (before ``train_fraction``).
  ``val_frames: null`` takes the whole split.
- test: every test frame, with the ground-truth boxes (``test_boxes: gt``) or the 2D detections of a JSON
  file (``test_boxes: detections``, see :mod:`fsnet.formats.detections`).

Batches are dicts (see :func:`fsnet.data.components.nocs_objects.collate_samples`); dropped samples are
counted in ``batch["dropped"]``. Training batches are augmented in the collate function, inside the
workers (see :mod:`fsnet.data.components.augment` for why).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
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
from fsnet.data.components.points import PointConfig
from fsnet.formats.detections import load_detections
from fsnet.formats.nocs import NocsFrame, NocsLayout

TRAIN_POINT_DEFAULTS: dict[str, Any] = {}
"""Training uses the :class:`PointConfig` defaults (reference values)."""

TEST_POINT_DEFAULTS: dict[str, Any] = {
    "slab_radius_mm": {"default": 400.0},
    "max_widen": 3,
    "centre": ("detection", "box_centre", "box_median"),
    "min_object_points": 0,
    "jitter_scale": None,
}
"""Test-time differences: 400 mm slab, widened up to 3 times, centre from the detection's pixel (else the
box centre, else the median of the box points), never dropped for lack of object points (a detector does
not know the mask), no jitter."""

VAL_SPLITS: tuple[str, ...] = ("test", "train")
TEST_BOXES: tuple[str, ...] = ("gt", "detections")


def train_frame_subset(frames: Sequence[NocsFrame], fraction: float, seed: int = 0) -> list[NocsFrame]:
    """A deterministic subset of ``ceil(fraction * n)`` training frames, kept in list order.

    The subset is the first frames of a fixed permutation (``numpy.random.default_rng(seed)``), so a
    smaller fraction's subset lies inside a larger one's.

    Raises:
        ValueError: ``fraction`` outside (0, 1].
    """
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise ValueError(f"train_fraction: expected 0 < f <= 1, got {fraction!r}")
    n = len(frames)
    if fraction == 1 or n == 0:
        return list(frames)
    k = max(1, math.ceil(fraction * n - 1e-9))
    keep = np.sort(np.random.default_rng(seed).permutation(n)[:k])
    return [frames[i] for i in keep]


def evenly_spaced(n: int, k: int | None) -> np.ndarray:
    """Indices of ``min(k, n)`` items evenly spaced over ``0..n-1`` (all of them for ``k`` None)."""
    if k is None or k >= n:
        return np.arange(n)
    if k < 1:
        raise ValueError(f"val_frames: expected >= 1 or null, got {k}")
    return np.unique(np.floor(np.arange(k) * (n / k)).astype(np.int64))


STAGE_SETS: dict[str | None, tuple[str, ...]] = {
    None: ("train", "val", "test"), "fit": ("train", "val"), "validate": ("val",), "test": ("test",),
    "predict": ("test",),
}
"""The frame sets each Lightning stage needs (``setup(stage)``); a stage reads only the splits of its sets."""


def split_frame_lists(layout: NocsLayout, val_split: str, val_frames: int | None, train_fraction: float,
                      subset_seed: int, sets: Sequence[str] = ("train", "val", "test")
                      ) -> dict[str, list[NocsFrame]]:
    """The train, val and test frames of a dataset, by the rules of this module's docstring (shared by the
    per-object and the frame DataModules): val is ``val_frames`` evenly spaced frames of the test list, or of
    the training list (then held out of training); ``train_fraction`` applies after that.

    Only the sets named in ``sets`` are returned and only the splits they need are read, so a folder that
    holds nothing but ``Real/test`` serves the test set.
    """
    lists: dict[str, list[NocsFrame]] = {}

    def split(name: str) -> list[NocsFrame]:
        if name not in lists:
            lists[name] = layout.split_frames(name)
        return lists[name]

    out: dict[str, list[NocsFrame]] = {}
    if "val" in sets or ("train" in sets and val_split == "train"):
        source = split(val_split)
        val_idx = evenly_spaced(len(source), val_frames)
        if "val" in sets:
            out["val"] = [source[i] for i in val_idx]
    if "train" in sets:
        train = split("train")
        if val_split == "train":
            held = set(val_idx.tolist())
            train = [f for i, f in enumerate(train) if i not in held]
        out["train"] = train_frame_subset(train, train_fraction, subset_seed)
    if "test" in sets:
        out["test"] = split("test")
    return out


def _plain(value: Any) -> Any:
    """OmegaConf containers -> plain dicts/lists (Hydra passes DictConfig for nested mappings)."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        return value
    if isinstance(value, (DictConfig, ListConfig)):
        return OmegaConf.to_container(value, resolve=True)
    return value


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
        val_split: ``'test'`` (default) or ``'train'``: where the validation frames come from.
        val_frames: number of evenly spaced validation frames (None: the whole split).
        test_boxes: ``'gt'`` or ``'detections'``.
        detections: path of the detections JSON (needed with ``test_boxes='detections'``).
        match_iou: 2D IoU a detection needs to take a ground-truth instance's targets.
        intrinsics: camera (mapping with fx, fy, cx, cy); None: the dataset card's, else NOCS-REAL.
        train_points: training :class:`PointConfig` fields (defaults: :data:`TRAIN_POINT_DEFAULTS`).
        test_points: test :class:`PointConfig` fields (defaults: :data:`TEST_POINT_DEFAULTS`); validation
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
                 train_fraction: float = 1.0, subset_seed: int = 0, val_split: str = "test",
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
        if isinstance(train_fraction, bool) or not isinstance(train_fraction, (int, float)) \
                or not 0 < train_fraction <= 1:
            raise ValueError(f"train_fraction: expected 0 < f <= 1, got {train_fraction!r}")
        if val_split not in VAL_SPLITS:
            raise ValueError(f"val_split: expected one of {VAL_SPLITS}, got {val_split!r}")
        if val_frames is not None and (isinstance(val_frames, bool) or not isinstance(val_frames, int)
                                       or val_frames < 1):
            raise ValueError(f"val_frames: expected an int >= 1 or null, got {val_frames!r}")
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
        self.intrinsics = _plain(intrinsics)
        self.train_cfg = PointConfig.from_mapping(_plain(train_points), **TRAIN_POINT_DEFAULTS)
        self.test_cfg = PointConfig.from_mapping(_plain(test_points), **TEST_POINT_DEFAULTS)
        self.val_cfg = replace(self.test_cfg, min_object_points=max(1, self.train_cfg.min_object_points))
        self.augment_cfg = AugmentConfig.from_mapping(_plain(augment))
        self.group_by_frame = group_by_frame
        self.cache_frames = cache_frames
        self.drop_last = drop_last
        self.train_set: NocsObjectDataset | None = None
        self.val_set: NocsObjectDataset | None = None
        self.test_set: NocsObjectDataset | None = None
        self._layout: NocsLayout | None = None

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

    def _dataset(self, split: str, frames: list[NocsFrame], cfg: PointConfig, train: bool,
                 detections: bool = False) -> NocsObjectDataset:
        dets = load_detections(self.detections_path) if detections else None
        return NocsObjectDataset(self.layout, split, frames, cfg, train=train, detections=dets,
                                 intrinsics=self.intrinsics, seed=self.seed, match_iou=self.match_iou,
                                 cache_frames=self.cache_frames)

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets a stage needs (``fit``, ``validate``, ``test``, ``predict`` or None: all)."""
        frames = self.split_frames(stage)
        if stage in (None, "fit") and self.train_set is None:
            self.train_set = self._dataset("train", frames["train"], self.train_cfg, train=True)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self._dataset(self.val_split, frames["val"], self.val_cfg, train=False)
        if stage in (None, "test", "predict") and self.test_set is None:
            self.test_set = self._dataset("test", frames["test"], self.test_cfg, train=False,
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
