"""``models/models_info.json``: per object id (a string key), its diameter, extents and symmetries, in mm.

::

    {"1": {"diameter": 102.099, "min_x": -37.93, "min_y": -38.80, "min_z": -45.88,
           "size_x": 75.87, "size_y": 77.60, "size_z": 91.77},
     "10": {..., "symmetries_discrete": [[r11, r12, r13, t1, r21, ..., 0, 0, 0, 1]]},
     "3": {..., "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}

:class:`ModelInfo` is one entry, read (:func:`read_models_info`) or computed from a model's vertices and
written (:meth:`ModelInfo.from_vertices`, :meth:`ModelInfo.to_json`; the writer writes the file).
``symmetries_discrete`` lists 4x4 transforms, row-major, flattened to 16 numbers (translation in mm), that
map the model onto itself (the identity is not listed); ``symmetries_continuous`` lists axes (through
``offset``, mm) about which any rotation maps the model onto itself. The rotations of published files are
rounded to a few digits, so they are orthonormal only to about 1e-5; :data:`ROTATION_TOL` allows for that.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError

ROTATION_TOL = 1e-3
"""Largest |R^T R - I| and |det R - 1| of a rotation in a BOP file (symmetries, poses, estimates): the files
round them to about six digits."""


def rotation_deviation(R: np.ndarray) -> float:
    """How far a (3, 3) matrix is from a rotation: the larger of max |R^T R - I| and |det R - 1| (compared with
    :data:`ROTATION_TOL`)."""
    return max(float(np.abs(R.T @ R - np.eye(3)).max()), abs(float(np.linalg.det(R)) - 1.0))


def json_floats(values: Any, shape: tuple[int, ...], name: str) -> list[float]:
    """``values`` as a flat list of JSON floats, checked for ``shape`` and finiteness (``name`` in the error);
    ``-0.0`` becomes ``0.0``."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values of shape {shape}, got {np.shape(values)}")
    return (arr.reshape(-1) + 0.0).tolist()  # + 0.0: no "-0.0" in the files



def max_pairwise_distance(points: np.ndarray, chunk: int = 2048) -> float:
    """Largest distance between two of the (N, 3) points (bop_toolkit's model diameter), exactly.

    The farthest pair are vertices of the convex hull, so only those are compared (all points when the set
    is flat and has no 3D hull).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points: expected finite (N >= 1, 3) coordinates, got shape {pts.shape}")
    try:
        pts = pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        pass  # coplanar or too few points: compare them all
    best = 0.0
    for i in range(0, len(pts), chunk):
        d2 = ((pts[i:i + chunk, None, :] - pts[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


@dataclass(frozen=True)
class ModelInfo:
    """One entry of ``models_info.json`` (millimetres).

    Attributes:
        diameter: largest distance between two model vertices.
        min: (3,) smallest x, y, z of the vertices.
        size: (3,) extent along x, y, z.
        symmetries_discrete: (4, 4) transforms (rotation, translation in mm) that map the model onto
            itself, identity left out.
        symmetries_continuous: ``(axis, offset)`` pairs, (3,) each: the model is unchanged by any rotation
            about the line through ``offset`` (mm) along ``axis``.
    """

    diameter: float
    min: tuple[float, float, float]
    size: tuple[float, float, float]
    symmetries_discrete: tuple[np.ndarray, ...] = ()
    symmetries_continuous: tuple[tuple[np.ndarray, np.ndarray], ...] = ()

    @classmethod
    def from_vertices(cls, vertices_mm: np.ndarray, symmetries_discrete: Sequence[np.ndarray] = (),
                      symmetries_continuous: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> ModelInfo:
        """Diameter and extents of (V, 3) model vertices in millimetres, with the given symmetries."""
        v = np.asarray(vertices_mm, dtype=np.float64)
        lo, hi = v.min(axis=0), v.max(axis=0)
        return cls(max_pairwise_distance(v), tuple(lo.tolist()), tuple((hi - lo).tolist()),
                   tuple(np.asarray(s, dtype=np.float64) for s in symmetries_discrete),
                   tuple((np.asarray(a, dtype=np.float64), np.asarray(o, dtype=np.float64))
                         for a, o in symmetries_continuous))

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``models_info.json`` (symmetry keys only when there are symmetries)."""
        out: dict[str, Any] = {"diameter": float(self.diameter)}
        for axis, lo, size in zip("xyz", json_floats(self.min, (3,), "min"), json_floats(self.size, (3,), "size"),
                                  strict=True):
            out[f"min_{axis}"], out[f"size_{axis}"] = lo, size
        if self.symmetries_discrete:
            out["symmetries_discrete"] = [json_floats(s, (4, 4), "symmetries_discrete")
                                          for s in self.symmetries_discrete]
        if self.symmetries_continuous:
            out["symmetries_continuous"] = [
                {"axis": json_floats(a, (3,), "axis"), "offset": json_floats(o, (3,), "offset")}
                for a, o in self.symmetries_continuous]
        return out

    @property
    def symmetric(self) -> bool:
        """Whether the object has any symmetry (ADD-S evaluates it, ``docs/evaluation.md``)."""
        return bool(self.symmetries_discrete or self.symmetries_continuous)

    @property
    def centre(self) -> tuple[float, float, float]:
        """(3,) centre of the model's axis-aligned bounding box (mm)."""
        return tuple(lo + 0.5 * s for lo, s in zip(self.min, self.size, strict=True))


def _numbers(value: Any, n: int, where: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value):
        raise ValueError(f"{where}: expected a list of {n} finite numbers, got {value!r}")
    return [float(v) for v in value]


def _number(entry: Mapping[str, Any], key: str, where: str, positive: bool = False) -> float:
    value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and not value > 0):
        raise ValueError(f"{where}: field {key!r}: expected a {'positive' if positive else 'finite'} number, "
                         f"got {value!r}")
    return float(value)


def parse_model_info(entry: Any, where: str) -> ModelInfo:
    """One object's entry of ``models_info.json`` (parsed JSON) as a :class:`ModelInfo`.

    Raises:
        ValueError: a missing or malformed field, naming ``where`` and the field.
    """
    if not isinstance(entry, Mapping):
        raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
    diameter = _number(entry, "diameter", where, positive=True)
    lo = tuple(_number(entry, f"min_{a}", where) for a in "xyz")
    size = tuple(_number(entry, f"size_{a}", where) for a in "xyz")
    if min(size) < 0:
        raise ValueError(f"{where}: sizes must be >= 0, got {list(size)}")
    discrete = []
    raw = entry.get("symmetries_discrete", [])
    if not isinstance(raw, list):
        raise ValueError(f"{where}: field 'symmetries_discrete': expected a list, got {type(raw).__name__}")
    for k, item in enumerate(raw):
        field = f"{where}: symmetries_discrete[{k}]"
        T = np.asarray(_numbers(item, 16, field), dtype=np.float64).reshape(4, 4)
        R = T[:3, :3]
        if not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError(f"{field}: last row {T[3].tolist()}, expected [0, 0, 0, 1]")
        off = rotation_deviation(R)
        if off > ROTATION_TOL:
            raise ValueError(f"{field}: the 3x3 part is not a rotation (off by {off:.2g}, tolerance "
                             f"{ROTATION_TOL})")
        discrete.append(T)
    continuous = []
    raw = entry.get("symmetries_continuous", [])
    if not isinstance(raw, list):
        raise ValueError(f"{where}: field 'symmetries_continuous': expected a list, got {type(raw).__name__}")
    for k, item in enumerate(raw):
        field = f"{where}: symmetries_continuous[{k}]"
        if not isinstance(item, Mapping) or "axis" not in item:
            raise ValueError(f"{field}: expected an object with 'axis' (and 'offset'), got {item!r}")
        axis = np.asarray(_numbers(item["axis"], 3, f"{field}.axis"))
        offset = np.asarray(_numbers(item.get("offset", [0, 0, 0]), 3, f"{field}.offset"))
        if not np.linalg.norm(axis) > 0:
            raise ValueError(f"{field}.axis: expected a non-zero vector, got {axis.tolist()}")
        continuous.append((axis / np.linalg.norm(axis), offset))
    return ModelInfo(diameter, lo, size, tuple(discrete), tuple(continuous))


def read_models_info(path: str | Path) -> dict[int, ModelInfo]:
    """Read ``models_info.json``.

    Returns:
        object id -> :class:`ModelInfo`, in ascending id order.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not JSON, keys that are not object ids, or a malformed entry (the message names the file,
            the object and the field).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file missing")
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, Mapping) or not data:
        raise ValueError(f"{path}: expected a non-empty object keyed by object id")
    out = {}
    for key, entry in data.items():
        if not (isinstance(key, str) and key.isdigit() and int(key) > 0):
            raise ValueError(f"{path}: key {key!r}: expected an object id (a positive integer as a string)")
        out[int(key)] = parse_model_info(entry, f"{path}: object {key}")
    return dict(sorted(out.items()))
