"""What an object dataset's item is made of, whatever the file format: the query (box, class, score, centre,
ground truth), the per-item evaluation generator, and :class:`ObjectItemDataset`, the items-over-frames
indexing that :class:`fsnet.data.components.nocs_objects.NocsObjectDataset` and
:class:`fsnet.data.components.bop_objects.BopObjectDataset` share.

An item is one object of one frame: ``_item_frame[i]`` its frame, ``_item_slot[i]`` its position among the
frame's objects (ground-truth row or detection rank). Evaluation samples draw from
:func:`evaluation_generator` of ``(seed, frame, slot)``, so the test DataModule and
:class:`fsnet.inference.PoseEstimator` build the same sample of an object.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from fsnet.constants import DEPTH_UNIT_M
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.points import ObjectTarget, PointConfig, make_object_sample


@dataclass(frozen=True)
class ObjectQuery:
    """What one object's point sample is made from: a 2D box and a class (a ground-truth instance's or a
    detection's), its score, the detector's centre pixel and, where known, the instance's ground truth.

    Attributes:
        box: (y1, x1, y2, x2) pixels, y2 and x2 exclusive.
        class_id: 1..6, the category the sample is processed as.
        score: confidence (1 for ground-truth boxes).
        centre: (row, col) pixel of the detector's most confident location, or None.
        target: the instance's ground truth (labels and regression targets), or None.
    """

    box: tuple[int, int, int, int]
    class_id: int
    score: float = 1.0
    centre: tuple[int, int] | None = None
    target: ObjectTarget | None = None


def evaluation_generator(seed: int, frame_index: int, slot: int) -> torch.Generator:
    """The random generator of one evaluation sample, a function of ``(seed, frame index, slot)`` only.

    ``slot`` is the object's position among the frame's objects (the ground-truth row, or the detection's
    rank within its frame in file order). The test DataModule and :class:`fsnet.inference.PoseEstimator`
    both draw from it, so a frame gives the same samples whichever of the two reads it, whatever else the
    split holds.
    """
    state = np.random.SeedSequence([int(seed), int(frame_index), int(slot)]).generate_state(1, dtype=np.uint64)
    return torch.Generator().manual_seed(int(state[0]) >> 1)


def frame_slots(item_frame: np.ndarray, num_frames: int) -> np.ndarray:
    """(n,) int64 position of every item among its frame's items (stable, so in row / file order): the ``slot``
    of :func:`evaluation_generator`.

    Args:
        item_frame: (n,) int64 frame index of every item.
        num_frames: how many frames there are.
    """
    order = np.argsort(item_frame, kind="stable")
    counts = np.bincount(item_frame, minlength=num_frames)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    slots = np.empty(len(order), dtype=np.int64)
    slots[order] = np.arange(len(order)) - np.repeat(first, counts)
    return slots


def object_item(depth: np.ndarray, mask: np.ndarray | None, K: torch.Tensor, query: ObjectQuery,
                cfg: PointConfig, frame_index: int, frame_name: str = "",
                frame_gt: Mapping[str, np.ndarray] | None = None, jitter: bool = False,
                generator: torch.Generator | None = None,
                depth_scale: float = DEPTH_UNIT_M, classes: ObjectClasses | None = None) -> dict[str, Any] | None:
    """One dataset item: :func:`fsnet.data.components.points.make_object_sample` of the query, plus the
    bookkeeping entries of :data:`fsnet.data.components.nocs_objects.SAMPLE_SPEC` and
    :data:`~fsnet.data.components.nocs_objects.LIST_KEYS`; None when the sample is dropped.

    Args:
        depth: (H, W) depth map (``depth_scale`` metres per unit).
        mask: (H, W) uint8 instance mask, or None (no labels).
        K: (3, 3) intrinsics (pixels).
        query: the object.
        cfg: the stage's :class:`PointConfig`.
        frame_index: index of the frame in its split (or the caller's frame counter).
        frame_name: the frame's name (``test/scene_1/0000``), kept as ``sample["frame"]``.
        frame_gt: the frame's ground truth for the metric (``sample["frame_gt"]``), or None.
        jitter: training box jitter.
        generator: the sample's random source (:func:`evaluation_generator` outside training).
        depth_scale: metres per depth unit.
        classes: the classes ``query.class_id`` belongs to (default: the NOCS categories).
    """
    target = query.target
    sample, _ = make_object_sample(depth, mask, K, query.box, query.class_id, cfg, target, query.centre,
                                   jitter=jitter, generator=generator, depth_scale=depth_scale, classes=classes)
    if sample is None:
        return None
    sample["frame_index"] = torch.tensor(frame_index, dtype=torch.int64)
    sample["instance_id"] = torch.tensor(target.instance_id if target is not None else -1, dtype=torch.int64)
    sample["score"] = torch.tensor(query.score, dtype=torch.float32)
    sample["frame"] = frame_name
    sample["frame_gt"] = frame_gt
    return sample


class ObjectItemDataset(Dataset):
    """Items (objects) over frames. A subclass sets ``frames`` (each with a ``name``), ``cfg``
    (:class:`PointConfig`), ``train``, ``seed``, ``_item_frame``, ``_item_slot`` (:func:`frame_slots`),
    ``_images`` (a :class:`fsnet.data.components.frame_cache.FrameCache` of ``(depth, mask)``) and ``classes``
    (None: the NOCS categories), and implements :meth:`frame_camera`, :meth:`frame_targets` and
    :meth:`object_query`."""

    classes: ObjectClasses | None = None

    def frame_camera(self, frame_index: int) -> tuple[torch.Tensor, float]:
        """``(K (3, 3) float64 intrinsics, metres per depth unit)`` of a frame."""
        raise NotImplementedError

    def frame_targets(self, frame_index: int) -> dict[str, np.ndarray]:
        """A frame's ground truth for the metric."""
        raise NotImplementedError

    def object_query(self, index: int) -> ObjectQuery:
        """What item ``index``'s sample is made from."""
        raise NotImplementedError

    @property
    def item_frames(self) -> np.ndarray:
        """(len,) int64 frame index of every item."""
        return self._item_frame.copy()

    def __len__(self) -> int:
        return int(self._item_frame.shape[0])

    def items_of_frame(self, frame_index: int) -> np.ndarray:
        """(k,) int64 indices of a frame's items, in slot order (ground-truth rows, or detections in file order)."""
        items = np.flatnonzero(self._item_frame == frame_index)
        return items[np.argsort(self._item_slot[items], kind="stable")]

    def frame_images(self, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        """``(depth (H, W) uint16 depth units, instance mask (H, W) uint8)`` of a frame (through the cache)."""
        return self._images(frame_index)

    def _generator(self, index: int) -> torch.Generator | None:
        if self.train:
            return None
        return evaluation_generator(self.seed, int(self._item_frame[index]), int(self._item_slot[index]))

    def __getitem__(self, index: int) -> dict[str, Any] | None:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} objects")
        index = index % len(self)
        f = int(self._item_frame[index])
        depth, mask = self._images(f)
        K, depth_scale = self.frame_camera(f)
        return object_item(depth, mask, K, self.object_query(index), self.cfg, f, self.frames[f].name,
                           self.frame_targets(f), jitter=self.train, generator=self._generator(index),
                           depth_scale=depth_scale, classes=self.classes)
