"""LightningDataModule of whole RGB frames of a BOP folder with their 2D boxes, for the YOLOv3 detector.

:class:`fsnet.data.nocs_frame_datamodule.NocsFrameDataModule` (loaders, augmentation, batches) over
:class:`fsnet.data.components.bop_frames.BopFrameDataset`, with the classes, images and instances of
:class:`fsnet.data.components.bop_splits.BopSplits` (the same as
:class:`fsnet.data.linemod_datamodule.LinemodDataModule` uses, so the detector's test detections are the pose
network's test boxes:
``data=linemod data.test_boxes=detections data.detections=<detections_test.json>``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fsnet.data.components.bop_frames import BopFrameDataset
from fsnet.data.components.bop_splits import BopSplits, BopSplitsMixin
from fsnet.data.components.image_augment import ImageAugmentConfig
from fsnet.data.components.object_classes import DEFAULT_CONTINUOUS_STEPS
from fsnet.data.nocs_frame_datamodule import DEFAULT_AUGMENT, NocsFrameDataModule
from fsnet.formats.bop.paths import TEST_TARGETS_FILE


class LinemodFrameDataModule(BopSplitsMixin, NocsFrameDataModule):
    """Whole frames of a BOP data set for the 2D detector.

    Args:
        root: the BOP folder.
        objects, train_split, test_split, test_targets, min_visib_fract, continuous_steps: see
            :class:`fsnet.data.components.bop_splits.BopSplits`.
        Every other argument: :class:`fsnet.data.nocs_frame_datamodule.NocsFrameDataModule`.
    """

    def __init__(self, root: str | Path, objects: Sequence[int] | None = None, train_split: str = "train",
                 test_split: str = "test", test_targets: str | None = TEST_TARGETS_FILE,
                 min_visib_fract: float = 0.1, continuous_steps: int = DEFAULT_CONTINUOUS_STEPS,
                 image_size: Sequence[int] = (480, 640), batch_size: int = 16, eval_batch_size: int | None = None,
                 num_workers: int = 2, persistent_workers: bool = True, pin_memory: bool = False, seed: int = 0,
                 train_fraction: float = 1.0, subset_seed: int = 0, val_split: str = "train",
                 val_frames: int | None = 100,
                 augment: Mapping[str, Any] | ImageAugmentConfig | None = DEFAULT_AUGMENT) -> None:
        super().__init__(root, image_size, batch_size, eval_batch_size, num_workers, persistent_workers, pin_memory,
                         seed, train_fraction, subset_seed, val_split, val_frames, augment)
        self.splits = BopSplits(root, objects, train_split, test_split, test_targets, min_visib_fract,
                                continuous_steps)
        self.hparams.update({"objects": self.splits.objects, "train_split": train_split, "test_split": test_split,
                             "test_targets": test_targets, "min_visib_fract": float(min_visib_fract),
                             "continuous_steps": int(continuous_steps)})

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets a stage needs (``fit``, ``validate``, ``test``, ``predict`` or None: all)."""
        frames = self.split_frames(stage)

        def dataset(name: str, augment: ImageAugmentConfig | None) -> BopFrameDataset:
            images = frames[name]
            split = images[0].scene.split if images else name
            return BopFrameDataset(self.layout, split, images, self.splits.instances(images), self.classes,
                                   self.image_size, augment, self.seed)

        if stage in (None, "fit") and self.train_set is None:
            self.train_set = dataset("train", self.augment_cfg)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = dataset("val", None)
        if stage in (None, "test", "predict") and self.test_set is None:
            self.test_set = dataset("test", None)
