"""The per-object dataset over the frames of a NOCS-layout folder, its collate function and sampler.

One item is one object: a ground-truth instance (training, validation, ground-truth-box tests) or one 2D
detection (tests with a detector). ``__getitem__`` returns the dict of
:func:`fsnet.data.components.points.make_object_sample` plus bookkeeping, or None when the sample is
dropped (too few object points, nothing left after the cut); :func:`collate_samples` filters the Nones and
reports their number as ``batch["dropped"]``.

Only the depth and the instance mask of a frame are decoded (colour and NOCS maps are never needed for
point samples); labels are read once, when the dataset is built. The last decoded frame(s) are kept per
worker (``cache_frames``), and :class:`FrameGroupedSampler` visits the objects of a frame one after the
other, so a frame's PNGs are decoded about once per epoch instead of once per object.
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Sampler

from fsnet.constants import DEPTH_UNIT_M
from fsnet.data.components.augment import AugmentConfig, augment_batch
from fsnet.data.components.frame_cache import FrameCache
from fsnet.data.components.object_items import ObjectItemDataset, ObjectQuery, frame_slots
from fsnet.data.components.points import ObjectTarget, PointConfig, box_iou_2d
from fsnet.formats.detections import Detection
from fsnet.formats.nocs import NocsFrame, NocsLayout
from fsnet.geometry.camera import intrinsics_from_dict

LIST_KEYS: tuple[str, ...] = ("frame", "frame_gt")
"""Batch entries kept as Python lists (one per sample) instead of stacked tensors."""

# Trailing shape (``"N"`` = points per sample) and dtype of every stacked batch entry.
SAMPLE_SPEC: dict[str, tuple[tuple[int | str, ...], torch.dtype]] = {
    "points": (("N", 3), torch.float32),
    "labels": (("N",), torch.int64),
    "category": ((), torch.int64),
    "R": ((3, 3), torch.float32),
    "T": ((3,), torch.float32),
    "size": ((3,), torch.float32),
    "mean_size": ((3,), torch.float32),
    "symmetric": ((), torch.bool),
    "handle_visibility": ((), torch.int64),
    "green": ((3,), torch.float32),
    "red": ((3,), torch.float32),
    "t_residual": ((3,), torch.float32),
    "size_residual": ((3,), torch.float32),
    "recon_target": (("N", 3), torch.float32),
    "has_target": ((), torch.bool),
    "centre": ((3,), torch.float32),
    "radius": ((), torch.float32),
    "box": ((4,), torch.int64),
    "resampled": ((), torch.bool),
    "num_object_points": ((), torch.int64),
    "frame_index": ((), torch.int64),
    "instance_id": ((), torch.int64),
    "score": ((), torch.float32),
}


def resolve_intrinsics(layout: NocsLayout,
                       intrinsics: Mapping[str, float] | torch.Tensor | None) -> torch.Tensor:
    """(3, 3) float64 intrinsics: the given ones, else the dataset's (:meth:`NocsLayout.intrinsics`: its card's,
    else NOCS-REAL's).

    Args:
        layout: the dataset.
        intrinsics: a mapping with fx, fy, cx, cy, a (3, 3) matrix, or None.
    """
    if intrinsics is None:
        return intrinsics_from_dict(layout.intrinsics(), dtype=torch.float64)
    if isinstance(intrinsics, Mapping):
        return intrinsics_from_dict(intrinsics, dtype=torch.float64)
    K = torch.as_tensor(np.asarray(intrinsics, dtype=np.float64))
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics: expected a mapping with fx, fy, cx, cy or a (3, 3) matrix, "
                         f"got shape {tuple(K.shape)}")
    return K


def match_detections(detections: Sequence[Detection], frame_names: Sequence[str], gt_boxes: Sequence[np.ndarray],
                     gt_class_ids: Sequence[np.ndarray], match_iou: float,
                     split: str = "test") -> tuple[np.ndarray, np.ndarray]:
    """Which ground-truth instance each detection takes the targets of: the one of its class with the best 2D
    IoU, if that is at least ``match_iou``.

    Args:
        detections: the detections (their ``frame`` must be one of ``frame_names``).
        frame_names: the frames' names.
        gt_boxes: per frame (G, 4) ``[y1, x1, y2, x2]`` ground-truth boxes.
        gt_class_ids: per frame (G,) class ids.
        match_iou: the IoU needed.
        split: named in the error for unknown frames.

    Returns:
        item_frame: (D,) int64 frame index of each detection; item_row: (D,) int64 ground-truth row, -1 when
        unmatched.
    """
    index = {name: i for i, name in enumerate(frame_names)}
    unknown = sorted({d.frame for d in detections} - index.keys())
    if unknown:
        raise ValueError(f"detections for {len(unknown)} frame(s) not in the {split} frames, e.g. "
                         f"{unknown[:3]}")
    item_frame = np.array([index[d.frame] for d in detections], dtype=np.int64)
    item_row = np.full(len(detections), -1, dtype=np.int64)
    for f in np.unique(item_frame):
        det_idx = np.flatnonzero(item_frame == f)
        if not len(gt_class_ids[f]):
            continue
        boxes = np.array([detections[i].box for i in det_idx])
        iou = box_iou_2d(boxes, gt_boxes[f])
        classes = np.array([detections[i].class_id for i in det_idx])
        iou[classes[:, None] != np.asarray(gt_class_ids[f])[None, :]] = -1.0
        best = iou.argmax(axis=1)
        ok = iou[np.arange(len(det_idx)), best] >= match_iou
        item_row[det_idx[ok]] = best[ok]
    return item_frame, item_row


class NocsObjectDataset(ObjectItemDataset):
    """Per-object point samples over frames of a NOCS-layout folder.

    Args:
        layout: the dataset folder (or its root path).
        split: ``'train'`` or ``'test'`` (which split's model folder fills label sizes).
        frames: the frames to use (default: every frame of the split list).
        points: the stage's :class:`PointConfig` (or a mapping of its fields).
        train: training mode: jittered ground-truth boxes and draws from torch's global generator (seeded per
            worker); otherwise every item draws from its own generator (:func:`evaluation_generator` of
            ``(seed, frame index, slot in the frame)``), so evaluation samples are the same in every run, with
            any number of workers, and in :class:`fsnet.inference.PoseEstimator`.
        detections: test with these 2D detections instead of the ground-truth boxes. A detection gets the
            targets of the ground-truth instance of its class with the best 2D IoU >= ``match_iou`` (for
            losses and debugging); unmatched ones have ``has_target`` False.
        intrinsics: see :func:`resolve_intrinsics`.
        seed: base seed of the evaluation generators.
        match_iou: 2D IoU a detection needs to take a ground-truth instance's targets.
        cache_frames: decoded frames kept per process (0: none).
    """

    def __init__(self, layout: NocsLayout | str | Path, split: str, frames: Sequence[NocsFrame] | None = None,
                 points: PointConfig | Mapping[str, Any] | None = None, train: bool = False,
                 detections: Sequence[Detection] | None = None,
                 intrinsics: Mapping[str, float] | torch.Tensor | None = None, seed: int = 0,
                 match_iou: float = 0.5, cache_frames: int = 1) -> None:
        self.layout = layout if isinstance(layout, NocsLayout) else NocsLayout(layout)
        self.split = split
        self.frames = list(frames) if frames is not None else self.layout.split_frames(split)
        self.cfg = PointConfig.from_mapping(points)
        self.train = bool(train)
        self.seed = int(seed)
        self._images = FrameCache(cache_frames, self._load_images)
        self.K = resolve_intrinsics(self.layout, intrinsics)
        self._gt = [self._frame_gt(frame) for frame in self.frames]
        self.detections = list(detections) if detections is not None else None
        if self.detections is None:
            self._item_frame = np.concatenate(
                [np.full(len(g["class_ids"]), i, dtype=np.int64) for i, g in enumerate(self._gt)]
                or [np.zeros(0, np.int64)])
            self._item_row = np.concatenate([np.arange(len(g["class_ids"])) for g in self._gt]
                                            or [np.zeros(0, np.int64)]).astype(np.int64)
        else:
            self._item_frame, self._item_row = self._match(self.detections, match_iou)
        self._item_slot = frame_slots(self._item_frame, len(self.frames))

    # ------------------------------------------------------------------------------------------ index
    def _frame_gt(self, frame: NocsFrame) -> dict[str, np.ndarray]:
        label = frame.load_label()
        return {
            "class_ids": label["class_ids"],
            "instance_ids": label["instance_ids"],
            "bboxes": label["bboxes"],
            "R": label["rotations"].astype(np.float32),
            "T": label["translations"].astype(np.float32),
            "size": (label["scales"][:, None] * label["size"]).astype(np.float32),
            "handle_visibility": label["handle_visibility"],
        }

    def _match(self, detections: Sequence[Detection], match_iou: float) -> tuple[np.ndarray, np.ndarray]:
        return match_detections(detections, [f.name for f in self.frames], [g["bboxes"] for g in self._gt],
                                [g["class_ids"] for g in self._gt], match_iou, self.split)

    def frame_targets(self, frame_index: int) -> dict[str, np.ndarray]:
        """Ground truth of a whole frame, as :class:`fsnet.metrics.nocs_map.NocsPoseMAP` takes it.

        numpy arrays, not tensors: a batch carries one such dict per sample, and small tensors would each
        cost a shared-memory handle on their way out of a DataLoader worker.

        Returns:
            ``RTs (G, 4, 4)`` float32 ``[R | T]`` (metres, no scale), ``scales (G, 3)`` metric box extents,
            ``class_ids (G,)`` int64 1..6, ``handle_visibility (G,)`` int64.
        """
        gt = self._gt[frame_index]
        g = len(gt["class_ids"])
        RT = np.zeros((g, 4, 4), dtype=np.float32)
        RT[:, :3, :3] = gt["R"]
        RT[:, :3, 3] = gt["T"]
        RT[:, 3, 3] = 1.0
        return {"RTs": RT, "scales": gt["size"].copy(), "class_ids": gt["class_ids"].copy(),
                "handle_visibility": gt["handle_visibility"].copy()}

    # ------------------------------------------------------------------------------------------ items
    def _load_images(self, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        frame = self.frames[frame_index]
        return frame.load_depth(), frame.load_mask()

    def frame_boxes(self, frame_index: int) -> np.ndarray:
        """(G, 4) int64 ground-truth boxes ``[y1, x1, y2, x2]`` of a frame."""
        return self._gt[frame_index]["bboxes"].copy()

    def frame_camera(self, frame_index: int) -> tuple[torch.Tensor, float]:
        """``(K (3, 3) float64 intrinsics, metres per depth unit)`` of a frame (one camera for the split)."""
        return self.K, DEPTH_UNIT_M

    def object_query(self, index: int) -> ObjectQuery:
        """What item ``index`` is made from: its box, class, score, centre pixel and matched ground truth."""
        f, row = int(self._item_frame[index]), int(self._item_row[index])
        gt = self._gt[f]
        target = None
        if row >= 0:
            target = ObjectTarget(int(gt["instance_ids"][row]), int(gt["class_ids"][row]), gt["R"][row],
                                  gt["T"][row], gt["size"][row], int(gt["handle_visibility"][row]))
        if self.detections is None:
            return ObjectQuery(tuple(int(v) for v in gt["bboxes"][row]), int(gt["class_ids"][row]), 1.0, None,
                               target)
        det = self.detections[index]
        return ObjectQuery(det.box, det.class_id, det.score, det.centre, target)


def empty_batch(n_points: int) -> dict[str, Any]:
    """A batch of zero samples (every stacked entry has leading size 0)."""
    batch: dict[str, Any] = {
        key: torch.zeros((0, *(n_points if d == "N" else d for d in shape)), dtype=dtype)
        for key, (shape, dtype) in SAMPLE_SPEC.items()
    }
    batch.update({key: [] for key in LIST_KEYS})
    return batch


def collate_samples(samples: Sequence[Mapping[str, Any] | None], n_points: int | None = None,
                    augment: AugmentConfig | None = None,
                    generator: torch.Generator | None = None) -> dict[str, Any]:
    """Stack per-object samples into a batch, dropping the Nones.

    Args:
        samples: dataset items (None for dropped samples).
        n_points: points per sample, for the shape of an all-dropped batch (default: 0).
        augment: training augmentation applied to the stacked batch (None: none).
        generator: optional torch generator for the augmentation.

    Returns:
        dict of stacked tensors (B first; keys of :data:`SAMPLE_SPEC`), lists for :data:`LIST_KEYS`, and
        ``dropped`` (int), the number of dropped samples. When every sample was dropped B is 0: skip such
        a batch in the training step (no loss over zero samples, hence never a NaN).
    """
    kept = [s for s in samples if s is not None]
    dropped = len(samples) - len(kept)
    if not kept:
        batch = empty_batch(n_points or 0)
    else:
        batch = {key: torch.stack([s[key] for s in kept]) for key in SAMPLE_SPEC}
        batch.update({key: [s[key] for s in kept] for key in LIST_KEYS})
    if augment is not None:
        batch = augment_batch(batch, augment, generator)
    batch["dropped"] = dropped
    return batch


class NocsCollate:
    """Picklable collate function: :func:`collate_samples` with fixed ``n_points`` and augmentation."""

    def __init__(self, n_points: int, augment: AugmentConfig | None = None) -> None:
        self.n_points = int(n_points)
        self.augment = augment if augment is not None and augment.any else None

    def __call__(self, samples: Sequence[Mapping[str, Any] | None]) -> dict[str, Any]:
        return collate_samples(samples, self.n_points, self.augment)


class FrameGroupedSampler(Sampler[int]):
    """Shuffles frames and yields the objects of each frame one after the other (in shuffled order).

    Consecutive objects then share a frame, so the dataset's frame cache decodes each frame about once.
    With ``item_frames = arange(n)`` (every object its own group) it is a plain random order. The
    permutation of an epoch is a function of the seed and the epoch number (Lightning calls
    :meth:`set_epoch`) only; nothing is drawn from a running generator, neither when the sampler is built
    nor when it is iterated, so a run resumed from a checkpoint sees the same orders as an uninterrupted
    one and the global RNG stream is left alone.

    Args:
        item_frames: (n,) frame index (group) of each item.
        shuffle: shuffle frames and the objects within them (False: dataset order).
        seed: base seed; None: ``torch.initial_seed()`` when an epoch's iteration starts, i.e. the seed
            that ``L.seed_everything`` (or ``torch.manual_seed``) set last; it is part of the RNG state
            that a resumed run restores.
    """

    def __init__(self, item_frames: Sequence[int] | np.ndarray, shuffle: bool = True,
                 seed: int | None = None) -> None:
        self.item_frames = np.asarray(item_frames, dtype=np.int64)
        if self.item_frames.ndim != 1:
            raise ValueError(f"item_frames: expected a 1-D sequence, got shape {self.item_frames.shape}")
        if seed is not None and int(seed) < 0:
            raise ValueError(f"seed: expected an int >= 0 or None, got {seed}")
        self.shuffle = shuffle
        self.seed = None if seed is None else int(seed)
        self.epoch = 0
        groups = np.unique(self.item_frames, return_inverse=True)[1].reshape(-1)
        self._groups = torch.from_numpy(groups.astype(np.int64))  # (n,) frame rank 0..F-1 of each item
        self._num_groups = int(groups.max()) + 1 if groups.size else 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return int(self.item_frames.shape[0])

    def __iter__(self) -> Iterator[int]:
        n = len(self)
        if not self.shuffle:
            yield from range(n)
            return
        seed = torch.initial_seed() if self.seed is None else self.seed
        # SeedSequence mixes (seed, epoch) so that this stream is unrelated to the global one seeded alike.
        state = np.random.SeedSequence([seed, self.epoch]).generate_state(1, dtype=np.uint64)[0]
        g = torch.Generator().manual_seed(int(state) >> 1)
        rank = torch.randperm(self._num_groups, generator=g)  # position of each frame in the epoch
        within = torch.randperm(n, generator=g)  # distinct keys: a random order inside each frame
        yield from torch.argsort(rank[self._groups] * n + within).tolist()


def seed_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: seeds numpy and ``random`` from the worker's torch seed.

    DataLoader gives each worker the torch seed ``base_seed + worker_id`` with ``base_seed`` drawn from the
    main process's generator, so after ``L.seed_everything(seed, workers=True)`` every run gets the same
    streams. The global rank (``RANK`` of torchrun / Lightning) is mixed in so that DDP ranks differ.
    """
    rank = int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", 0)) or 0)
    seed = (torch.initial_seed() + 1_000_003 * rank) % (2**63 - 1)
    if rank:
        torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


__all__ = [
    "LIST_KEYS", "SAMPLE_SPEC", "FrameGroupedSampler", "NocsCollate", "NocsObjectDataset", "collate_samples",
    "empty_batch", "match_detections", "resolve_intrinsics", "seed_worker",
]
