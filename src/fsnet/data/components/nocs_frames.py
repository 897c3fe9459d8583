"""Whole RGB frames of a NOCS-layout folder with their 2D boxes, for the YOLOv3 detector.

Each item is one frame letterboxed to the network input size (see :mod:`fsnet.data.components.letterbox`),
or, for training, warped by one random affine and colour-jittered (see
:mod:`fsnet.data.components.image_augment`). The label boxes (``[y1, x1, y2, x2]`` with exclusive ends) become
continuous xyxy pixels ``[x1, y1, x2, y2]`` (an exclusive end is the right / bottom edge of the last pixel);
class indices are ``class_id - 1`` (0..5). Items also carry the affine and the original size, to map
predictions back to the frame, and the un-augmented ground truth in original pixels, for evaluation.

Randomness: an augmented item draws one integer from torch's global generator and seeds a numpy Generator
with ``(seed, that integer)``, so ``L.seed_everything(seed, workers=True)`` (which seeds each DataLoader
worker's torch generator) makes runs repeatable.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from fsnet.data.components.image_augment import (
    ImageAugmentConfig,
    box_areas,
    clip_boxes,
    hsv_jitter,
    mosaic_affines,
    random_affine,
)
from fsnet.data.components.letterbox import (
    FILL_VALUE,
    input_tensor,
    letterbox_affine,
    letterbox_input,
    transform_boxes,
    warp_image,
)
from fsnet.formats.nocs import NocsFrame, NocsLayout

STRIDE: int = 32
"""The detector's largest stride: input sizes must be multiples of it."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_image_size(image_size: Any) -> tuple[int, int]:
    """Validate a network input size.

    Args:
        image_size: (H, W) pixels (tuple, list or ListConfig), each a positive multiple of :data:`STRIDE`.

    Returns:
        ``(H, W)`` as ints.

    Raises:
        ValueError: not two positive multiples of 32.
    """
    try:
        values = list(image_size)
    except TypeError:
        values = None
    if (values is None or len(values) != 2
            or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values)
            or not all(v > 0 and v % STRIDE == 0 for v in values)):
        raise ValueError(f"image_size: expected (H, W), two positive multiples of {STRIDE}, got {image_size!r}")
    return int(values[0]), int(values[1])


def label_boxes_xyxy(bboxes: np.ndarray) -> np.ndarray:
    """NOCS ``bboxes`` (N, 4) int ``[y1, x1, y2, x2]`` (exclusive ends) -> (N, 4) float32 xyxy pixels."""
    b = np.asarray(bboxes).reshape(-1, 4).astype(np.float32)
    return b[:, [1, 0, 3, 2]]


def image_hw(path: str | Path) -> tuple[int, int]:
    """(H, W) of an image file; PNGs from their header (no decode), anything else decoded."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) == 24 and head[:8] == _PNG_SIGNATURE and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return int(h), int(w)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return int(image.shape[0]), int(image.shape[1])


class NocsFrameDataset(Dataset):
    """RGB frames of one split with their 2D boxes.

    Args:
        layout: the dataset folder (a :class:`NocsLayout` or its root).
        split: ``'train'`` or ``'test'``.
        frames: the frames to use (default: every frame of the split list).
        image_size: (H, W) network input, multiples of 32.
        augment: training augmentation (an :class:`ImageAugmentConfig` or its fields); None: none, every
            item is the plain letterbox (validation / test).
        seed: mixed into every item's random stream.

    Attributes:
        frames: list[NocsFrame] of the items.
        frame_boxes: per frame, (G, 4) float32 xyxy original pixels.
        frame_labels: per frame, (G,) int64 class indices 0..5.

    Raises:
        ValueError: bad ``image_size`` or ``augment``, or a malformed label (the message names the file).
        FileNotFoundError: a missing label.
    """

    def __init__(self, layout: NocsLayout | str | Path, split: str, frames: Sequence[NocsFrame] | None = None,
                 image_size: Sequence[int] = (480, 640),
                 augment: ImageAugmentConfig | Mapping[str, Any] | None = None, seed: int = 0) -> None:
        self.layout = layout if isinstance(layout, NocsLayout) else NocsLayout(layout)
        self.split = split
        self.image_size = check_image_size(image_size)
        self.augment = None if augment is None else ImageAugmentConfig.from_mapping(augment)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
        self.seed = int(seed)
        self.frames: list[NocsFrame] = list(self.layout.split_frames(split) if frames is None else frames)
        self.frame_boxes: list[np.ndarray] = []
        self.frame_labels: list[np.ndarray] = []
        for frame in self.frames:
            label = frame.load_label(complete=False)  # validated; only ids and boxes are needed
            self.frame_boxes.append(label_boxes_xyxy(label["bboxes"]))
            self.frame_labels.append(np.asarray(label["class_ids"]).reshape(-1).astype(np.int64) - 1)
        self._orig_hw: list[tuple[int, int]] | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        return (f"NocsFrameDataset({self.layout.root!s}, split={self.split!r}, frames={len(self)}, "
                f"image_size={self.image_size}, augment={self.augment is not None})")

    def __getitem__(self, index: int) -> dict[str, Any]:
        """One frame.

        Returns:
            dict with ``image`` (3, H, W) float32 RGB in [0, 1]; ``boxes`` (N, 4) float32 xyxy input pixels;
            ``labels`` (N,) int64 0..5; ``frame_index`` () int64; ``frame`` str (e.g. ``'test/scene_1/0000'``);
            ``affine`` (2, 3) float32 original -> input pixels; ``orig_size`` (2,) int64 (H, W);
            ``gt_boxes`` (G, 4) float32 xyxy original pixels and ``gt_labels`` (G,) int64 (un-augmented).
        """
        index = int(index)
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames")
        index %= len(self)
        frame = self.frames[index]
        color = frame.load_color()
        orig_hw = (int(color.shape[0]), int(color.shape[1]))
        gt_boxes, gt_labels = self.frame_boxes[index], self.frame_labels[index]
        if self.augment is None:
            tensor, affine = letterbox_input(color, self.image_size)
            boxes = transform_boxes(gt_boxes, affine)
            th, tw = self.image_size
            boxes[:, 0::2] = boxes[:, 0::2].clip(0.0, tw)
            boxes[:, 1::2] = boxes[:, 1::2].clip(0.0, th)
            labels = gt_labels
        else:
            draw = int(torch.randint(2**31, ()).item())
            rng = np.random.default_rng((self.seed, draw))
            if rng.random() < self.augment.mosaic:
                image, mapped, mapped_labels = self._mosaic(index, color, rng)
                affine = letterbox_affine(orig_hw, self.image_size)  # not a map of the mosaic; kept for shape
            else:
                affine = random_affine(orig_hw, self.image_size, self.augment, rng)
                image = warp_image(color, affine, self.image_size)
                mapped, mapped_labels = transform_boxes(gt_boxes, affine), gt_labels
            image = hsv_jitter(image, self.augment, rng)
            boxes, labels = clip_boxes(mapped, mapped_labels, self.image_size, self.augment, box_areas(mapped))
            tensor = input_tensor(image)
        return {
            "image": tensor,
            "boxes": torch.from_numpy(np.ascontiguousarray(boxes, dtype=np.float32).reshape(-1, 4)),
            "labels": torch.from_numpy(np.asarray(labels, dtype=np.int64).reshape(-1)),
            "frame_index": torch.tensor(index, dtype=torch.int64),
            "frame": frame.name,
            "affine": torch.from_numpy(affine.astype(np.float32)),
            "orig_size": torch.tensor(orig_hw, dtype=torch.int64),
            "gt_boxes": torch.from_numpy(gt_boxes.copy()),
            "gt_labels": torch.from_numpy(gt_labels.copy()),
        }

    def _mosaic(self, index: int, color: np.ndarray, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A 2x2 mosaic of frame ``index`` and three random frames: image, mapped boxes, labels."""
        others = rng.integers(0, len(self), size=3).tolist()
        colors = [color] + [self.frames[i].load_color() for i in others]
        affines = mosaic_affines([c.shape[:2] for c in colors], self.image_size, self.augment, rng)
        th, tw = self.image_size
        image = np.full((th, tw, 3), FILL_VALUE, dtype=np.uint8)
        boxes, labels = [], []
        for frame_index, c, affine in zip([index, *others], colors, affines, strict=True):
            warped = warp_image(c, affine, self.image_size)
            inside = warp_image(np.full(c.shape[:2], 255, np.uint8), affine, self.image_size, fill=0) > 127
            image[inside] = warped[inside]
            boxes.append(transform_boxes(self.frame_boxes[frame_index], affine))
            labels.append(self.frame_labels[frame_index])
        return image, np.concatenate(boxes).reshape(-1, 4), np.concatenate(labels)

    def original_sizes(self) -> list[tuple[int, int]]:
        """(H, W) of every frame's colour image (read from the PNG headers once, then cached)."""
        if self._orig_hw is None:
            self._orig_hw = [image_hw(frame.color_path) for frame in self.frames]
        return self._orig_hw

    def all_boxes_wh(self) -> np.ndarray:
        """Widths and heights of every ground-truth box after the plain letterbox to ``image_size``.

        Returns:
            (M, 2) float32 (w, h) input pixels, frames in order (for k-means anchors).
        """
        out = [np.zeros((0, 2), dtype=np.float64)]
        for boxes, hw in zip(self.frame_boxes, self.original_sizes(), strict=True):
            mapped = transform_boxes(boxes, letterbox_affine(hw, self.image_size))
            out.append(mapped[:, 2:] - mapped[:, :2])
        return np.concatenate(out).astype(np.float32)


def collate_frames(samples: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Batch items of :class:`NocsFrameDataset` (all of one input size).

    Returns:
        dict with ``images`` (B, 3, H, W) float32; ``targets`` (M, 6) float32 rows ``[image index in the
        batch, class index, x1, y1, x2, y2]`` input pixels; ``frame_index`` (B,) int64; ``frame`` list[str];
        ``affine`` (B, 2, 3) float32; ``orig_size`` (B, 2) int64; ``gt_boxes`` and ``gt_labels``: lists of
        B tensors (G_b, 4) float32 original pixels and (G_b,) int64.
    """
    if len(samples) == 0:
        raise ValueError("collate_frames: expected at least one sample, got none")
    sizes = {tuple(s["image"].shape) for s in samples}
    if len(sizes) != 1:
        raise ValueError(f"collate_frames: images of different sizes {sorted(sizes)}")
    rows = []
    for b, s in enumerate(samples):
        boxes, labels = s["boxes"].reshape(-1, 4).float(), s["labels"].reshape(-1)
        index = torch.full((boxes.shape[0], 1), float(b))
        rows.append(torch.cat([index, labels.float()[:, None], boxes], dim=1))
    return {
        "images": torch.stack([s["image"] for s in samples]),
        "targets": torch.cat(rows).reshape(-1, 6),
        "frame_index": torch.stack([torch.as_tensor(s["frame_index"], dtype=torch.int64) for s in samples]),
        "frame": [s["frame"] for s in samples],
        "affine": torch.stack([s["affine"] for s in samples]),
        "orig_size": torch.stack([s["orig_size"] for s in samples]),
        "gt_boxes": [s["gt_boxes"] for s in samples],
        "gt_labels": [s["gt_labels"] for s in samples],
    }


__all__ = ["STRIDE", "NocsFrameDataset", "check_image_size", "collate_frames", "image_hw", "label_boxes_xyxy"]
