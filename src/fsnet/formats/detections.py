"""2D detections, the interface between the detector and the test-time point samples.

A detections file is JSON::

    {
      "format": "fsnet-detections",
      "version": 1,
      "detections": [
        {"frame": "test/scene_1/0000", "box": [y1, x1, y2, x2], "class_id": 6, "score": 0.93,
         "centre": [row, col]},
        ...
      ]
    }

``frame`` is the frame name relative to ``ROOT/Real`` as the split lists write it; ``box`` is in pixels
with ``y2``/``x2`` exclusive (the NOCS label convention; fractional values are rounded outwards);
``class_id`` is the class's id (NOCS 1..6 by default; BOP: ``obj_id``); ``score`` the detector's confidence;
``centre`` (optional) the pixel
(row, col) of the detector's most confident location, whose depth centres the 3D cut (without it the
test-time centre falls back to the next configured source). A bare JSON list of detections is accepted
too.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsnet.constants import CATEGORY_ID
from fsnet.utils.atomic import atomic_write_json

FORMAT = "fsnet-detections"
VERSION = 1
NOCS_CLASS_IDS: tuple[int, ...] = tuple(CATEGORY_ID.values())
"""The class ids a file may hold by default (the NOCS categories)."""


@dataclass(frozen=True)
class Detection:
    """One 2D detection.

    Attributes:
        frame: frame name relative to ``ROOT/Real`` (``test/scene_1/0000``; BOP: ``test/000001/000003``).
        box: (y1, x1, y2, x2) int pixels, y2 and x2 exclusive.
        class_id: the class's id, >= 1 (NOCS 1..6, BOP obj_id; the DataModule checks it against its classes).
        score: confidence (finite).
        centre: (row, col) pixel of the most confident location, or None.
    """

    frame: str
    box: tuple[int, int, int, int]
    class_id: int
    score: float = 1.0
    centre: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.frame, str) or not self.frame:
            raise ValueError(f"frame: expected a frame name like 'test/scene_1/0000', got {self.frame!r}")
        box = _numbers(self.box, 4, "box")
        y1, x1 = math.floor(box[0]), math.floor(box[1])
        y2, x2 = math.ceil(box[2]), math.ceil(box[3])
        if y2 <= y1 or x2 <= x1:
            raise ValueError(f"box: expected [y1, x1, y2, x2] with y2 > y1 and x2 > x1, got {list(self.box)}")
        object.__setattr__(self, "box", (y1, x1, y2, x2))
        if isinstance(self.class_id, (bool, np.bool_)) or not isinstance(self.class_id, numbers.Real) \
                or int(self.class_id) != self.class_id \
                or not 1 <= int(self.class_id):
            raise ValueError(f"class_id: expected an integer >= 1, got {self.class_id!r}")
        object.__setattr__(self, "class_id", int(self.class_id))
        score = float(self.score)
        if not math.isfinite(score):
            raise ValueError(f"score: expected a finite number, got {self.score!r}")
        object.__setattr__(self, "score", score)
        if self.centre is not None:
            r, c = _numbers(self.centre, 2, "centre")
            object.__setattr__(self, "centre", (int(round(r)), int(round(c))))

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this detection."""
        out: dict[str, Any] = {"frame": self.frame, "box": list(self.box), "class_id": self.class_id,
                               "score": self.score}
        if self.centre is not None:
            out["centre"] = list(self.centre)
        return out


def detections_from_prediction(frame: str, boxes: Any, scores: Any, labels: Any, centres: Any | None,
                               image_hw: tuple[int, int], class_ids: Sequence[int] | None = None) -> list[Detection]:
    """The hand-over from the 2D detector to the pose network: one frame's detector output as detections.

    Args:
        frame: the frame name (``test/scene_1/0000``).
        boxes: (N, 4) xyxy pixels of the original image, continuous coordinates (x2, y2 = right/bottom edge).
        scores: (N,) confidences.
        labels: (N,) class indices (``class_id = class_ids[label]``).
        centres: (N, 2) ``(x, y)`` pixels of the detector's most confident location, or None.
        image_hw: (H, W) of the image: boxes are clipped to it, centres too.
        class_ids: the class id of each class index (default: ``index + 1``, the NOCS categories).

    Returns:
        Detections with integer boxes ``[y1, x1, y2, x2]`` (y2, x2 exclusive, rounded outwards) and the centre
        as the pixel ``(row, col)`` holding it; boxes empty after clipping are dropped.
    """
    boxes = np.asarray(_to_numpy(boxes), dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(_to_numpy(scores), dtype=np.float64).reshape(-1)
    labels = np.asarray(_to_numpy(labels)).reshape(-1)
    if not len(boxes) == len(scores) == len(labels) or (centres is not None and len(centres) != len(boxes)):
        raise ValueError(f"{frame}: boxes, scores, labels (and centres) need one row per detection, got "
                         f"{len(boxes)}, {len(scores)}, {len(labels)}"
                         + ("" if centres is None else f", {len(centres)}"))
    h, w = int(image_hw[0]), int(image_hw[1])
    xyxy = np.clip(boxes, 0, [w, h, w, h])
    out = []
    for i in range(len(boxes)):
        x1, y1, x2, y2 = xyxy[i]
        if math.ceil(x2) <= math.floor(x1) or math.ceil(y2) <= math.floor(y1):
            continue
        centre = None
        if centres is not None:
            cx, cy = np.asarray(_to_numpy(centres[i]), dtype=np.float64).reshape(2)
            centre = (min(max(int(math.floor(cy)), 0), h - 1), min(max(int(math.floor(cx)), 0), w - 1))
        class_id = int(labels[i]) + 1 if class_ids is None else int(class_ids[int(labels[i])])
        out.append(Detection(frame, (y1, x1, y2, x2), class_id, float(scores[i]), centre))
    return out


def _to_numpy(value: Any) -> Any:
    return value.detach().cpu().numpy() if hasattr(value, "detach") else value


def _numbers(value: Any, n: int, name: str) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}")
    items = list(value)
    if len(items) != n or any(isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real)
                              for v in items):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}")
    if not all(math.isfinite(float(v)) for v in items):
        raise ValueError(f"{name}: expected finite numbers, got {value!r}")
    return tuple(float(v) for v in items)


def parse_detections(data: Any, where: str = "detections",
                     class_ids: Sequence[int] = NOCS_CLASS_IDS) -> list[Detection]:
    """Detections from parsed JSON (the document above or a bare list); errors name the entry.

    Args:
        data: the parsed JSON.
        where: what errors name (the file).
        class_ids: the class ids the data set has (default: the NOCS categories; BOP: its object ids).
    """
    if isinstance(data, Mapping):
        if data.get("format", FORMAT) != FORMAT:
            raise ValueError(f"{where}: format {data.get('format')!r}, expected {FORMAT!r}")
        if "detections" not in data:
            raise ValueError(f"{where}: expected a 'detections' list")
        data = data["detections"]
    if not isinstance(data, list):
        raise ValueError(f"{where}: expected a list of detections, got {type(data).__name__}")
    out = []
    for i, entry in enumerate(data):
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}[{i}]: expected an object, got {type(entry).__name__}")
        missing = [k for k in ("frame", "box", "class_id") if k not in entry]
        unknown = sorted(set(entry) - {"frame", "box", "class_id", "score", "centre"})
        if missing or unknown:
            raise ValueError(f"{where}[{i}]: missing keys {missing}, unknown keys {unknown}")
        try:
            out.append(Detection(entry["frame"], entry["box"], entry["class_id"], entry.get("score", 1.0),
                                 entry.get("centre")))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}[{i}]: {err}") from None
        if out[-1].class_id not in class_ids:
            raise ValueError(f"{where}[{i}]: class_id: expected one of {list(class_ids)}, got {out[-1].class_id}")
    return out


def load_detections(path: str | Path, class_ids: Sequence[int] = NOCS_CLASS_IDS) -> list[Detection]:
    """Read a detections JSON file (see the module docstring; ``class_ids``: :func:`parse_detections`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: detections file missing")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    return parse_detections(data, str(path), class_ids)


def save_detections(path: str | Path, detections: Iterable[Detection]) -> Path:
    """Write detections as JSON, atomically; returns the path."""
    doc = {"format": FORMAT, "version": VERSION, "detections": [d.to_json() for d in detections]}
    return atomic_write_json(path, doc)
