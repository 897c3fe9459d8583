"""What pose estimation returns for one frame: the objects' poses and the time each stage took."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

STAGES: tuple[str, ...] = ("detect", "points", "network", "post")
"""Stages of :meth:`fsnet.inference.PoseEstimator.estimate`, in order: 2D detection (0 with given boxes),
point extraction (crop, back-projection, cut, sampling, batching), the shape network's forward, and
post-processing (rotation from the vectors, translation, size, results)."""


@dataclass(frozen=True)
class ObjectPose:
    """One object's estimate.

    Attributes:
        class_id: the class id (NOCS 1..6, BOP obj_id).
        category: the category name.
        score: the detector's confidence (1 for given boxes without a score).
        box: (x1, y1, x2, y2) pixels of the 2D box the points came from (x2, y2 exclusive: the right / bottom
            edge of the last pixel).
        R: (3, 3) float64 object-to-camera rotation.
        t: (3,) float64 translation, metres, camera frame (x right, y down, z forward).
        size: (3,) float64 metres, the side lengths of the object's box along its x, y, z axes.
    """

    class_id: int
    category: str
    score: float
    box: tuple[float, float, float, float]
    R: np.ndarray
    t: np.ndarray
    size: np.ndarray

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) float64 ``[R | t; 0 0 0 1]`` (metres, no scale)."""
        out = np.eye(4)
        out[:3, :3] = self.R
        out[:3, 3] = self.t
        return out

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values: ``class_id, category, score, box, R (3 rows), t, size, pose (4 rows)``."""
        return {"class_id": self.class_id, "category": self.category, "score": self.score,
                "box": [float(v) for v in self.box], "R": self.R.tolist(), "t": self.t.tolist(),
                "size": self.size.tolist(), "pose": self.pose.tolist()}


@dataclass
class FramePoses:
    """The estimates of one frame.

    Attributes:
        objects: one :class:`ObjectPose` per object that yielded a point sample, in the order of the boxes.
        image_size: (H, W) pixels.
        timings: milliseconds per stage (:data:`STAGES`) and ``total`` (the whole call).
        dropped: boxes without a usable point sample (no valid depth near them), left out of ``objects``.
    """

    objects: list[ObjectPose]
    image_size: tuple[int, int]
    timings: dict[str, float] = field(default_factory=dict)
    dropped: int = 0

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values: ``image_size, objects, dropped, timings_ms``."""
        return {"image_size": list(self.image_size), "objects": [o.to_json() for o in self.objects],
                "dropped": self.dropped, "timings_ms": dict(self.timings)}
