"""LightningDataModule of whole RGB frames with 2D boxes over a NOCS-layout folder, for the YOLOv3 detector.

Splits: :mod:`fsnet.data.components.splits` (the same as the per-object DataModule's: validation = whole
training scenes held out of training, by default). Training frames are augmented
(:mod:`fsnet.data.components.image_augment`); validation, test and predict frames never.

Batches: see :func:`fsnet.data.components.nocs_frames.collate_frames`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader

from fsnet.data.components.image_augment import ImageAugmentConfig
from fsnet.data.components.nocs_frames import NocsFrameDataset, check_image_size, collate_frames
from fsnet.data.components.nocs_objects import seed_worker
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.points import NOCS_CLASSES
from fsnet.data.components.splits import (
    STAGE_SETS,
    check_train_fraction,
    check_val_settings,
    split_frame_lists,
)
from fsnet.formats.nocs import SUBSET_DIR, NocsFrame, NocsLayout
from fsnet.utils.config import to_plain

DEFAULT_AUGMENT: Mapping[str, Any] = MappingProxyType(ImageAugmentConfig().to_dict())
"""The default training augmentation: every :class:`ImageAugmentConfig` default (read-only)."""


def _check_int(name: str, value: Any, low: int, optional: bool = False) -> None:
    if optional and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name}: expected an int >= {low}{' or None' if optional else ''}, got {value!r}")


class NocsFrameDataModule(L.LightningDataModule):
    """Whole frames of a NOCS-layout dataset (NOCS-REAL or the synthetic data) for the 2D detector.

    Args:
        root: dataset root (holding ``Real/``).
        image_size: (H, W) network input, multiples of 32 (a list from a config is fine).
        batch_size: frames per training batch.
        eval_batch_size: frames per validation / test batch (default: ``batch_size``).
        num_workers: DataLoader worker processes.
        persistent_workers: keep workers alive between epochs (only with ``num_workers > 0``).
        pin_memory: pin batches (for GPU training).
        seed: seeds the training order and is mixed into every augmented item's random stream.
        train_fraction: fraction 0 < f <= 1 of the training images used (deterministic subset).
        subset_seed: seed of the ``train_fraction`` permutation.
        val_split: ``'train'`` (default: held-out training scenes) or ``'test'`` (watching only); see
            :mod:`fsnet.data.components.splits`.
        val_frames: at least this many validation frames (None: the whole source split).
        augment: :class:`ImageAugmentConfig` fields of the training augmentation (missing ones take the
            defaults; default: all defaults); None: no training augmentation.

    Raises:
        ValueError: a bad argument (the message names it).
        FileNotFoundError: on first use of the data (``setup``, ``layout``), when ``root/Real`` is missing.
    """

    def __init__(self, root: str | Path, image_size: Sequence[int] = (480, 640), batch_size: int = 16,
                 eval_batch_size: int | None = None, num_workers: int = 2, persistent_workers: bool = True,
                 pin_memory: bool = False, seed: int = 0, train_fraction: float = 1.0, subset_seed: int = 0,
                 val_split: str = "train", val_frames: int | None = 100,
                 augment: Mapping[str, Any] | ImageAugmentConfig | None = DEFAULT_AUGMENT) -> None:
        super().__init__()
        image_size = check_image_size(to_plain(image_size))
        _check_int("batch_size", batch_size, 1)
        _check_int("eval_batch_size", eval_batch_size, 1, optional=True)
        _check_int("num_workers", num_workers, 0)
        _check_int("seed", seed, 0)
        _check_int("subset_seed", subset_seed, 0)
        check_train_fraction(train_fraction)
        check_val_settings(val_split, val_frames)
        augment = to_plain(augment)
        self.augment_cfg = None if augment is None else ImageAugmentConfig.from_mapping(augment)
        # Plain values only: checkpoints must load with torch.load(weights_only=True).
        self.save_hyperparameters({
            "root": str(root), "image_size": list(image_size), "batch_size": batch_size,
            "eval_batch_size": eval_batch_size, "num_workers": num_workers,
            "persistent_workers": bool(persistent_workers), "pin_memory": bool(pin_memory), "seed": seed,
            "train_fraction": float(train_fraction), "subset_seed": subset_seed, "val_split": val_split,
            "val_frames": val_frames,
            "augment": None if self.augment_cfg is None else self.augment_cfg.to_dict(),
        }, logger=False)
        self.root = Path(root)
        self.image_size = image_size
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.persistent_workers = bool(persistent_workers) and num_workers > 0
        self.pin_memory = bool(pin_memory)
        self.seed = seed
        self.train_fraction = float(train_fraction)
        self.subset_seed = subset_seed
        self.val_split = val_split
        self.val_frames = val_frames
        self.train_set: NocsFrameDataset | None = None
        self.val_set: NocsFrameDataset | None = None
        self.test_set: NocsFrameDataset | None = None
        self._layout: NocsLayout | None = None

    @property
    def classes(self) -> ObjectClasses:
        """The detector's classes: the NOCS categories."""
        return NOCS_CLASSES

    # --------------------------------------------------------------------------------------- frames
    @property
    def layout(self) -> NocsLayout:
        """The dataset folder (opened on first use).

        Raises:
            FileNotFoundError: ``root/Real`` is missing.
        """
        if self._layout is None:
            if not (self.root / SUBSET_DIR).is_dir():
                raise FileNotFoundError(
                    f"data root {self.root}: no NOCS-layout dataset there ({self.root / SUBSET_DIR} is missing); "
                    f"point data.root at a folder holding {SUBSET_DIR}/ (NOCS-REAL) or write the synthetic "
                    f"data first (fsnet-synth)")
            self._layout = NocsLayout(self.root)
        return self._layout

    def split_frames(self, stage: str | None = None) -> dict[str, list[NocsFrame]]:
        """The frames of the sets a stage needs (:data:`STAGE_SETS`; None: train, val and test); no labels read."""
        return split_frame_lists(self.layout, self.val_split, self.val_frames, self.train_fraction,
                                 self.subset_seed, STAGE_SETS.get(stage, STAGE_SETS[None]))

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets a stage needs (``fit``, ``validate``, ``test``, ``predict`` or None: all)."""
        frames = self.split_frames(stage)

        def dataset(split: str, name: str, augment: ImageAugmentConfig | None) -> NocsFrameDataset:
            return NocsFrameDataset(self.layout, split, frames[name], self.image_size, augment, self.seed)

        if stage in (None, "fit") and self.train_set is None:
            self.train_set = dataset("train", "train", self.augment_cfg)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = dataset(self.val_split, "val", None)
        if stage in (None, "test", "predict") and self.test_set is None:
            self.test_set = dataset("test", "test", None)

    # --------------------------------------------------------------------------------------- loaders
    def _loader(self, dataset: NocsFrameDataset | None, train: bool, name: str) -> DataLoader:
        if dataset is None:
            raise RuntimeError(f"{name}: call setup() first")
        kwargs: dict[str, Any] = {
            "batch_size": self.batch_size if train else self.eval_batch_size,
            "shuffle": train,
            "num_workers": self.num_workers,
            "persistent_workers": self.persistent_workers,
            "pin_memory": self.pin_memory,
            "worker_init_fn": seed_worker,
            "collate_fn": collate_frames,
            "drop_last": False,
        }
        if train:
            # The training order (and the workers' base seed) come from this generator. A run resumed at
            # epoch e builds its loader then: offset the seed so it does not replay epoch 0's order.
            epoch = 0
            if self.trainer is not None:
                epoch = int(self.trainer.fit_loop.epoch_progress.current.processed)
            kwargs["generator"] = torch.Generator().manual_seed(self.seed + 1_000_003 * epoch)
        return DataLoader(dataset, **kwargs)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, True, "train_dataloader")

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, False, "val_dataloader")

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, False, "test_dataloader")

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, False, "predict_dataloader")
