"""Whole RGB frames of a BOP folder with their 2D boxes, for the YOLOv3 detector.

:class:`fsnet.data.components.nocs_frames.NocsFrameDataset`'s items (letterbox, augmentation, mosaic, batches)
over BOP images: the boxes are the visible boxes (``bbox_visib``) of the chosen instances of the dataset's
classes, the labels their class indices.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fsnet.data.components.image_augment import ImageAugmentConfig
from fsnet.data.components.nocs_frames import NocsFrameDataset, check_image_size, label_boxes_xyxy
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.formats.bop import BopImage, BopLayout


class BopFrameDataset(NocsFrameDataset):
    """RGB frames of BOP images with the boxes of some of their instances.

    Args:
        layout: the BOP folder.
        split: the split folder the images come from (for the name).
        images: the images.
        instances: per image the ground-truth indices whose boxes are labels.
        classes: the dataset's classes (labels are their indices).
        image_size: (H, W) network input, multiples of 32.
        augment: training augmentation, or None.
        seed: mixed into every item's random stream.
    """

    def __init__(self, layout: BopLayout, split: str, images: Sequence[BopImage],
                 instances: Sequence[Sequence[int]], classes: ObjectClasses, image_size: Sequence[int] = (480, 640),
                 augment: ImageAugmentConfig | Mapping[str, Any] | None = None, seed: int = 0) -> None:
        if len(instances) != len(images):
            raise ValueError(f"instances: expected one list per image ({len(images)}), got {len(instances)}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
        self.layout, self.split, self.seed = layout, split, int(seed)
        self.image_size = check_image_size(image_size)
        self.augment = None if augment is None else ImageAugmentConfig.from_mapping(augment)
        self.frames = list(images)  # BopImage offers the frame interface the items use (name, load_color)
        self.frame_boxes, self.frame_labels = [], []
        for image, rows in zip(self.frames, instances, strict=True):
            gts = [image.gts[r] for r in rows if image.gts[r].box is not None]
            self.frame_boxes.append(label_boxes_xyxy(np.array([g.box for g in gts]).reshape(-1, 4)))
            self.frame_labels.append(np.array([classes.index_of(g.obj_id) for g in gts], dtype=np.int64))
        self._orig_hw = None
