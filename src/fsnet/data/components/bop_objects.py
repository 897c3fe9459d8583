"""The per-object dataset over the images of a BOP folder (LINEMOD, LM-O, the synthetic LINEMOD-like data).

The same items as :class:`fsnet.data.components.nocs_objects.NocsObjectDataset`, from the same sample code
(:func:`fsnet.data.components.points.make_object_sample`; the same collate function, sampler and
augmentation): one item per ground-truth instance of the dataset's classes (its visible box, jittered in
training), or per 2D detection at test time. The instance mask is the image's ``mask_visib`` PNGs valued by
ground-truth index; depth is the PNG times ``depth_scale`` (millimetres), the intrinsics are each image's
``cam_K``. Poses are the files' ``cam_R_m2c`` and ``cam_t_m2c`` (in metres here); an object's size is its own
(instance level, :meth:`fsnet.data.components.object_classes.ObjectClasses.from_models_info`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from fsnet.data.components.frame_cache import FrameCache
from fsnet.data.components.nocs_objects import match_detections
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.object_items import ObjectItemDataset, ObjectQuery, frame_slots
from fsnet.data.components.points import ObjectTarget, PointConfig
from fsnet.formats.bop import BOP_UNIT_M, BopGroundTruth, BopImage
from fsnet.formats.detections import Detection


class BopObjectDataset(ObjectItemDataset):
    """Per-object point samples over BOP images.

    Args:
        images: the images.
        classes: the dataset's classes (instances of other objects are left out).
        points: the stage's :class:`PointConfig` (or a mapping of its fields).
        train: training mode (jittered boxes, torch's global generator); otherwise each item draws from its
            own generator (:func:`fsnet.data.components.object_items.evaluation_generator` of ``(seed, image
            index, slot in the image)``), as :class:`fsnet.inference.PoseEstimator` does.
        instances: per image the ground-truth indices to use (default: every instance of the classes with a
            visible pixel); the evaluation's targets are these.
        detections: test with these 2D detections instead (``frame`` = :attr:`BopImage.name`, ``class_id`` =
            ``obj_id``); a detection takes the targets of the instance of its object with the best 2D IoU
            >= ``match_iou``.
        seed: base seed of the evaluation generators.
        match_iou: 2D IoU a detection needs to take an instance's targets.
        cache_frames: decoded images kept per process.
    """

    def __init__(self, images: Sequence[BopImage], classes: ObjectClasses, points: PointConfig | None = None,
                 train: bool = False, instances: Sequence[Sequence[int]] | None = None,
                 detections: Sequence[Detection] | None = None, seed: int = 0, match_iou: float = 0.5,
                 cache_frames: int = 1) -> None:
        self.frames = list(images)
        self.classes = classes
        self.cfg = PointConfig.from_mapping(points, class_names=classes.names)
        self.train = bool(train)
        self.seed = int(seed)
        self._images = FrameCache(cache_frames, self._load_images)
        known = set(classes.ids)
        if instances is None:
            instances = [[g.index for g in image.gts if g.obj_id in known and g.box is not None]
                         for image in self.frames]
        if len(instances) != len(self.frames):
            raise ValueError(f"instances: expected one list per image ({len(self.frames)}), got {len(instances)}")
        self._instances: list[list[BopGroundTruth]] = []
        for image, rows in zip(self.frames, instances, strict=True):
            gts = [image.gts[r] for r in rows]
            bad = [g.obj_id for g in gts if g.obj_id not in known]
            if bad:
                raise ValueError(f"{image.name}: instances of objects {bad} that are not among the classes "
                                 f"{list(classes.ids)}")
            self._instances.append(gts)
        self.detections = list(detections) if detections is not None else None
        if self.detections is None:
            pairs = [(f, k) for f, gts in enumerate(self._instances) for k, g in enumerate(gts) if g.box is not None]
            self._item_frame = np.array([p[0] for p in pairs], dtype=np.int64)
            self._item_row = np.array([p[1] for p in pairs], dtype=np.int64)
        else:
            bad = sorted({d.class_id for d in self.detections} - known)
            if bad:
                raise ValueError(f"detections of class ids {bad}: expected the objects {list(classes.ids)}")
            boxes = [np.array([g.box if g.box is not None else (0, 0, 0, 0) for g in gts]).reshape(-1, 4)
                     for gts in self._instances]
            ids = [np.array([g.obj_id for g in gts], dtype=np.int64) for gts in self._instances]
            self._item_frame, self._item_row = match_detections(self.detections, [im.name for im in self.frames],
                                                                boxes, ids, match_iou)
        self._item_slot = frame_slots(self._item_frame, len(self.frames))

    # ------------------------------------------------------------------------------------------ index
    @property
    def K(self) -> torch.Tensor:
        """(3, 3) float64 intrinsics of the first image (the pictures' camera; every image has its own)."""
        return torch.as_tensor(self.frames[0].K)

    def _target(self, f: int, gt: BopGroundTruth) -> ObjectTarget:
        c = self.classes.index_of(gt.obj_id)
        return ObjectTarget(gt.index, gt.obj_id, gt.R.astype(np.float32), (gt.t * BOP_UNIT_M).astype(np.float32),
                            self.classes.mean_size(c).numpy(), 1)

    def frame_targets(self, frame_index: int) -> dict[str, np.ndarray]:
        """Ground truth of an image's instances in the form of
        :meth:`fsnet.data.components.nocs_objects.NocsObjectDataset.frame_targets` (sizes: the objects' own)."""
        gts = self._instances[frame_index]
        RT = np.zeros((len(gts), 4, 4), dtype=np.float32)
        for k, g in enumerate(gts):
            RT[k, :3, :3], RT[k, :3, 3], RT[k, 3, 3] = g.R, g.t * BOP_UNIT_M, 1.0
        scales = np.array([self.classes.mean_size(self.classes.index_of(g.obj_id)).numpy() for g in gts],
                          dtype=np.float32).reshape(-1, 3)
        return {"RTs": RT, "scales": scales, "class_ids": np.array([g.obj_id for g in gts], dtype=np.int64),
                "handle_visibility": np.ones(len(gts), dtype=np.int64)}

    def targets(self) -> dict[str, np.ndarray]:
        """Every instance the evaluation scores (those of the ``instances`` lists, sampled or not):
        ``frame_index``, ``instance_id`` (ground-truth index), ``category`` (class index), ``R (n, 3, 3)``,
        ``T (n, 3)`` metres."""
        rows = [(f, g) for f, gts in enumerate(self._instances) for g in gts]
        return {"frame_index": np.array([f for f, _ in rows], dtype=np.int64),
                "instance_id": np.array([g.index for _, g in rows], dtype=np.int64),
                "category": np.array([self.classes.index_of(g.obj_id) for _, g in rows], dtype=np.int64),
                "R": np.array([g.R for _, g in rows], dtype=np.float64).reshape(-1, 3, 3),
                "T": np.array([g.t * BOP_UNIT_M for _, g in rows], dtype=np.float64).reshape(-1, 3)}

    # ------------------------------------------------------------------------------------------ items
    def _load_images(self, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        image = self.frames[frame_index]
        return image.load_depth(), image.load_instance_mask()

    def frame_camera(self, frame_index: int) -> tuple[torch.Tensor, float]:
        """``(K (3, 3) float64 intrinsics, metres per depth PNG unit)`` of an image (its ``cam_K`` and
        ``depth_scale``)."""
        image = self.frames[frame_index]
        return torch.as_tensor(image.K), image.depth_scale * BOP_UNIT_M

    def object_query(self, index: int) -> ObjectQuery:
        """What item ``index`` is made from: its box, object id, score, centre pixel and matched ground truth."""
        f, row = int(self._item_frame[index]), int(self._item_row[index])
        gt = self._instances[f][row] if row >= 0 else None
        target = self._target(f, gt) if gt is not None else None
        if self.detections is None:
            return ObjectQuery(gt.box, gt.obj_id, 1.0, None, target)
        det = self.detections[index]
        return ObjectQuery(det.box, det.class_id, det.score, det.centre, target)
