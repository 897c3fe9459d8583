"""``PoseEstimator``: a trained detector and a trained FS-Net on new RGB-D frames.

One frame goes through four stages (:data:`fsnet.inference.frame_poses.STAGES`): the 2D detector (skipped when
boxes are given), the point extraction of every object (the test DataModule's code:
:func:`fsnet.data.components.object_items.object_item` with the checkpoint's test point settings and the same
per-object generator), the shape network on all objects of the frame as ONE batch, and the post-processing
(:meth:`fsnet.models.fsnet_module.FSNetModule.poses`). The networks run in eval mode under
``torch.inference_mode()``, by default as their ``fused_for_inference()`` copies (BatchNorm folded; same outputs
up to float rounding).

Example::

    estimator = PoseEstimator.from_checkpoints(pose="pose.ckpt", detector="detector.ckpt")
    frame = estimator.estimate(color, depth, Camera.nocs_real())
    for obj in frame.objects:
        print(obj.category, obj.score, obj.t, obj.size)
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fsnet.constants import DEPTH_UNIT_M
from fsnet.data.components.bop_splits import model_surfaces
from fsnet.data.components.letterbox import letterbox_input
from fsnet.data.components.nocs_objects import collate_samples
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.object_items import ObjectQuery, evaluation_generator, object_item
from fsnet.data.components.points import PointConfig
from fsnet.formats.bop import BopLayout
from fsnet.formats.detections import detections_from_prediction
from fsnet.geometry.camera import Camera
from fsnet.geometry.checks import check_intrinsics
from fsnet.inference.checkpoint import CheckpointError, build_module, load_checkpoint, with_test_time_choices
from fsnet.inference.frame_poses import STAGES, FramePoses, ObjectPose
from fsnet.inference.precision import check_precision, network_precision, widened

BATCH_POLICY = "one batch per frame: every object of a frame through the shape network at once"


def check_frame(color: Any, depth: Any) -> tuple[np.ndarray, np.ndarray, float]:
    """Validate an RGB-D frame.

    Args:
        color: (H, W, 3) uint8 RGB.
        depth: (H, W) uint16 millimetres, or float32 / float64 metres (0 or non-finite: no measurement).

    Returns:
        ``(color, depth, default depth scale)``: metres per depth unit, 0.001 for uint16, 1 for floats.

    Raises:
        ValueError: wrong types, shapes, or colour and depth of different sizes.
    """
    color, depth = np.asarray(color), np.asarray(depth)
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ValueError(f"colour image: expected (H, W, 3) uint8 RGB, got shape {color.shape} {color.dtype}")
    if depth.ndim != 2:
        raise ValueError(f"depth image: expected one channel (H, W), got shape {depth.shape}")
    if depth.dtype == np.uint16:
        scale = DEPTH_UNIT_M
    elif depth.dtype in (np.float32, np.float64):
        scale = 1.0
    else:
        raise ValueError(f"depth image: expected uint16 millimetres or float32 metres, got {depth.dtype}")
    if color.shape[:2] != depth.shape:
        raise ValueError(f"colour image is {color.shape[1]}x{color.shape[0]} but the depth image "
                         f"{depth.shape[1]}x{depth.shape[0]} (W x H): they must be registered and of one size")
    return color, depth, scale


def camera_matrix(camera: Camera | Any) -> torch.Tensor:
    """(3, 3) float64 intrinsics of a :class:`Camera`, a 3x3 matrix or a mapping with fx, fy, cx, cy."""
    if isinstance(camera, Camera):
        return camera.matrix()
    if isinstance(camera, Mapping):
        return Camera.from_mapping(camera).matrix()
    K = torch.as_tensor(np.asarray(camera, dtype=np.float64)) if not isinstance(camera, torch.Tensor) else camera
    if tuple(K.shape) != (3, 3):
        raise ValueError(f"camera: expected a Camera or a (3, 3) intrinsics matrix, got shape {tuple(K.shape)}")
    return check_intrinsics(K.to(torch.float64), "camera")


def queries_from_boxes(boxes: Sequence[Any], image_hw: tuple[int, int],
                       classes: ObjectClasses | None = None) -> list[ObjectQuery]:
    """Given 2D boxes as point-sample queries.

    Args:
        boxes: per object a tuple ``(class, (x1, y1, x2, y2), score[, (x, y)])`` or a mapping with keys
            ``class``, ``box``, ``score`` (default 1) and ``centre`` (optional): ``class`` a class id (NOCS
            1..6, BOP obj_id) or a class name of ``classes``; the box in pixels (x2, y2 exclusive edges, clipped
            to the image, rounded outwards); the centre the pixel (x, y) whose depth centres the 3D cut (default:
            the next configured source).
        image_hw: (H, W).
        classes: the model's classes (default: the NOCS categories).

    Raises:
        ValueError: a malformed box or an unknown class (the message names its index).
    """
    classes = ObjectClasses.nocs() if classes is None else classes
    queries = []
    for i, entry in enumerate(boxes):
        try:
            if isinstance(entry, Mapping):
                cls, box, score, centre = entry["class"], entry["box"], entry.get("score", 1.0), entry.get("centre")
            else:
                entry = tuple(entry)
                if not 2 <= len(entry) <= 4:
                    raise ValueError(f"{len(entry)} fields")
                cls, box = entry[:2]
                score = entry[2] if len(entry) > 2 else 1.0
                centre = entry[3] if len(entry) > 3 else None
            if isinstance(cls, str):
                if cls not in classes.names:
                    raise ValueError(f"unknown class name {cls!r}, expected one of {list(classes.names)}")
                index = classes.names.index(cls)
            else:
                index = classes.index_of(cls)
            dets = detections_from_prediction("frame", [box], [score], [index], None if centre is None else [centre],
                                              image_hw, classes.ids)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"boxes[{i}]: expected (class, (x1, y1, x2, y2), score[, (x, y)]), got {entry!r} "
                             f"({err})") from None
        if not dets:
            raise ValueError(f"boxes[{i}]: box {list(box)} lies outside the {image_hw[1]}x{image_hw[0]} image")
        d = dets[0]
        queries.append(ObjectQuery(d.box, d.class_id, d.score, d.centre))
    return queries


class PoseEstimator:
    """Category-level 6D pose and size of the objects of RGB-D frames.

    Args:
        pose_model: the trained :class:`fsnet.models.fsnet_module.FSNetModule`.
        points: the test point settings the model was evaluated with.
        seed: seed of the per-object sampling generators (the test DataModule's ``seed``).
        detector: the trained :class:`fsnet.models.detector_module.DetectorModule`, or None (boxes must be given).
        detector_image_size: (H, W) network input of the detector.
        intrinsics: the camera the checkpoint records (``{fx, fy, cx, cy}``), used when ``estimate`` gets none.
        device: where the networks run (``cpu``, ``cuda``, ...); point extraction always runs on the CPU.
        fuse: run the networks' ``fused_for_inference()`` copies.
        precision: the networks' number format (:data:`fsnet.inference.precision.PRECISIONS`: ``float32``,
            ``bfloat16``, faster on CPUs with AVX512-BF16); the point extraction, the detector's decoding and
            NMS and the post-processing stay float32.
    """

    def __init__(self, pose_model: Any, points: PointConfig, seed: int = 0, detector: Any = None,
                 detector_image_size: Sequence[int] | None = None, intrinsics: Mapping[str, float] | None = None,
                 device: str | torch.device = "cpu", fuse: bool = True, precision: str = "float32") -> None:
        self.precision = check_precision(precision)
        self.device = torch.device(device)
        self.points = PointConfig.from_mapping(points)
        self.seed = int(seed)
        self.fused = bool(fuse)
        self.pose_model = pose_model.eval()
        if fuse:
            self.pose_model.net = self.pose_model.net.fused_for_inference()
        self.pose_model.to(self.device)
        self.detector = detector
        self.detector_image_size = None
        if detector is not None:
            if detector_image_size is None:
                raise ValueError("detector_image_size: needed with a detector ((H, W) network input)")
            self.detector_image_size = tuple(int(v) for v in detector_image_size)
            detector.eval()
            if fuse:
                detector.net = detector.net.fused_for_inference()
            detector.to(self.device)
        self.camera = Camera.from_mapping(intrinsics) if intrinsics else None
        if detector is not None and tuple(detector.classes.ids) != tuple(self.classes.ids):
            raise ValueError(f"the detector's classes {list(detector.classes.names)} are not the pose model's "
                             f"{list(self.classes.names)}")

    @property
    def classes(self) -> ObjectClasses:
        """The pose model's classes (recorded in its checkpoint)."""
        return self.pose_model.classes

    @classmethod
    def from_checkpoints(cls, pose: str | Path, detector: str | Path | None = None,
                         device: str | torch.device = "cpu", fuse: bool = True,
                         test_time: Mapping[str, Any] | None = None,
                         object_models: str | Path | None = None, precision: str = "float32") -> PoseEstimator:
        """An estimator from self-describing checkpoints (:mod:`fsnet.inference.checkpoint`): no config needed.

        Args:
            test_time: test-time choices that replace the pose checkpoint's
                (:data:`fsnet.inference.checkpoint.TEST_TIME_CHOICES`, e.g. ``{"rotation_green_weight": 0.75}``;
                None values keep the recorded ones).
            object_models: a BOP folder whose ``models/`` holds the checkpoint's objects: the models the ICP
                refinement fits (``icp_iterations`` > 0; instance-level checkpoints only). Read only when the
                refinement is on.
            precision: the networks' number format (see the class).

        Raises:
            CheckpointError: a checkpoint is unusable (the message names the file and the problem).
        """
        pose_ckpt = with_test_time_choices(load_checkpoint(pose, "pose"), test_time or {})
        if not isinstance(pose_ckpt.data.get("test_points"), Mapping):
            raise CheckpointError(f"{pose_ckpt.path}: the description lacks the test point settings")
        try:
            points = PointConfig.from_mapping(pose_ckpt.data["test_points"])
        except (TypeError, ValueError) as err:
            raise CheckpointError(f"{pose_ckpt.path}: bad test point settings ({err})") from None
        detector_module, image_size = None, None
        if detector is not None:
            det_ckpt = load_checkpoint(detector, "detector")
            image_size = det_ckpt.data.get("image_size")
            if not isinstance(image_size, (list, tuple)) or len(image_size) != 2:
                raise CheckpointError(f"{det_ckpt.path}: the description lacks the detector's image_size")
            detector_module = build_module(det_ckpt)
        pose_module = build_module(pose_ckpt)
        refinement = getattr(pose_module, "refinement", None)
        if refinement is not None and refinement.enabled:
            ids = list(pose_module.classes.ids)
            source = None if object_models is None else (
                lambda count: model_surfaces(BopLayout(object_models), ids, count))
            pose_module.set_model_surfaces(source, "give object_models, a BOP folder whose models/ holds the "
                                                   "checkpoint's objects, or icp_iterations 0")
        return cls(pose_module, points, pose_ckpt.data.get("seed", 0), detector_module, image_size,
                   pose_ckpt.data.get("intrinsics"), device, fuse, precision)

    # ---------------------------------------------------------------------------------------- stages
    def synchronize(self) -> None:
        """Wait for the device's queued work, so that a clock read afterwards includes it (no-op on the CPU)."""
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def detect(self, color: np.ndarray, frame: str = "frame") -> list[ObjectQuery]:
        """The detector's objects in a colour image (scores >= the checkpoint's ``detections_min_score``).

        Args:
            color: (H, W, 3) uint8 RGB.
            frame: the frame's name (only used in errors).
        """
        if self.detector is None:
            raise ValueError("no detector: load a detector checkpoint or give the boxes")
        image, affine = letterbox_input(color, self.detector_image_size)
        h, w = color.shape[:2]
        batch = {"images": image[None].to(self.device), "affine": torch.from_numpy(affine[None].astype(np.float32)),
                 "orig_size": torch.tensor([[h, w]]), "frame": [frame]}
        with torch.inference_mode():
            with network_precision(self.precision, self.device):
                outputs = self.detector(batch["images"])
            # Decoding and NMS in float32: boxes in bfloat16 would be a pixel or two off.
            outputs = [o.float() for o in outputs]
            preds = self.detector.predict_frames(batch, outputs,
                                                 min_score=self.detector.hparams.detections_min_score)
            detections = self.detector.handover(batch, preds)
        return [ObjectQuery(d.box, d.class_id, d.score, d.centre) for d in detections]

    def estimate(self, color: np.ndarray, depth: np.ndarray, camera: Camera | Any | None = None,
                 boxes: Sequence[Any] | None = None, depth_scale: float | None = None,
                 frame_index: int = 0) -> FramePoses:
        """Poses of the objects of one RGB-D frame.

        Args:
            color: (H, W, 3) uint8 RGB.
            depth: (H, W) uint16 millimetres or float32 metres, registered to the colour image.
            camera: a :class:`Camera`, a (3, 3) intrinsics matrix or ``{fx, fy, cx, cy}``; None: the checkpoint's.
            boxes: the objects' 2D boxes (see :func:`queries_from_boxes`); None: run the detector.
            depth_scale: metres per depth unit (default 0.001 for uint16, 1 for float depth).
            frame_index: seeds the per-object sampling together with the object's position (as the frame's index
                in its split does in the test DataModule).

        Raises:
            ValueError: a malformed frame, camera or box list, or neither boxes nor a detector.
        """
        color, depth, default_scale = check_frame(color, depth)
        if camera is None:
            if self.camera is None:
                raise ValueError("camera: no intrinsics given and the pose checkpoint records none")
            camera = self.camera
        K = camera_matrix(camera)
        timings = {}
        start = time.perf_counter()
        queries = self.detect(color) if boxes is None else queries_from_boxes(boxes, depth.shape, self.classes)
        self.synchronize()
        timings["detect"] = 1000 * (time.perf_counter() - start) if boxes is None else 0.0
        poses = self.estimate_objects(depth, K, queries, frame_index=frame_index,
                                      depth_scale=default_scale if depth_scale is None else float(depth_scale))
        poses.timings = {**timings, **poses.timings}
        poses.timings["total"] = 1000 * (time.perf_counter() - start)
        return poses

    def estimate_objects(self, depth: np.ndarray, K: torch.Tensor, queries: Sequence[ObjectQuery], *,
                         frame_index: int = 0, depth_scale: float = DEPTH_UNIT_M, mask: np.ndarray | None = None,
                         frame_name: str = "") -> FramePoses:
        """Poses of given objects of one frame: point extraction, the network on one batch, post-processing.

        Args:
            depth: (H, W) depth map (``depth_scale`` metres per unit).
            K: (3, 3) intrinsics.
            queries: the objects (boxes, classes, scores, centres; targets where known).
            frame_index: with the object's position in ``queries``, seeds its sampling generator.
            depth_scale: metres per depth unit.
            mask: the frame's instance mask where known (labels only; the estimates never see it).
            frame_name: kept with the samples.

        Returns:
            The poses (``timings`` holds ``points``, ``network`` and ``post`` in ms; ``estimate`` adds the rest).
        """
        timings: dict[str, float] = {}
        start = time.perf_counter()
        with torch.inference_mode():
            items = [object_item(depth, mask, K, q, self.points, frame_index, frame_name, jitter=False,
                                 generator=evaluation_generator(self.seed, frame_index, slot), depth_scale=depth_scale,
                                 classes=self.classes)
                     for slot, q in enumerate(queries)]
            kept = [item for item in items if item is not None]
            batch = collate_samples(kept, self.points.n_points)
            timings["points"] = 1000 * (time.perf_counter() - start)
            objects: list[ObjectPose] = []
            if kept:
                t0 = time.perf_counter()
                inputs = {k: batch[k].to(self.device) for k in ("points", "category", "mean_size")}
                with network_precision(self.precision, self.device):
                    outputs = self.pose_model(inputs)
                outputs = widened(outputs)
                self.synchronize()
                t1 = time.perf_counter()
                timings["network"] = 1000 * (t1 - t0)
                pose = self.pose_model.poses(outputs, inputs)
                pose = {k: v.to("cpu", torch.float64).numpy() for k, v in pose.items()}
                for i, item in enumerate(kept):
                    y1, x1, y2, x2 = (float(v) for v in item["box"])
                    index = int(item["category"])
                    objects.append(ObjectPose(self.classes.ids[index], self.classes.names[index], float(item["score"]),
                                              (x1, y1, x2, y2), pose["R"][i], pose["T"][i], pose["size"][i]))
                timings["post"] = 1000 * (time.perf_counter() - t1)
        for stage in STAGES[1:]:
            timings.setdefault(stage, 0.0)
        return FramePoses(objects, (int(depth.shape[0]), int(depth.shape[1])), timings, len(queries) - len(kept))
