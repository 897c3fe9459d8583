"""The preprocessed labels (``NNNN_label.pkl``): keys, shapes, canonical dtypes and their checks.

A label is a dict of per-instance arrays (N instances, the annotated objects of a frame)::

    class_ids (N,) int64 1..6, instance_ids (N,) int64, bboxes (N, 4) int64 [y1, x1, y2, x2] pixels
    (y2, x2 exclusive), scales (N,) float32 model -> metres, rotations (N, 3, 3) float32,
    translations (N, 3) float32 metres (camera frame), model_list list[str],
    size (N, 3) float32 model-space extents, poses (N, 4, 4) float32 [sR | T], handle_visibility (N,) int64

The last three (:data:`LABEL_FILLED_KEYS`) are absent from the real NOCS train labels and are filled by
:func:`complete_label`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from fsnet.constants import NUM_CATEGORIES

LABEL_BASE_KEYS: tuple[str, ...] = (
    "class_ids", "instance_ids", "bboxes", "scales", "rotations", "translations", "model_list",
)
LABEL_FILLED_KEYS: tuple[str, ...] = ("size", "poses", "handle_visibility")
"""Keys real NOCS train labels lack; :func:`complete_label` fills them."""
LABEL_KEYS: tuple[str, ...] = LABEL_BASE_KEYS + LABEL_FILLED_KEYS

# Per-instance trailing shape and canonical dtype of every numeric label key.
_LABEL_SPEC: dict[str, tuple[tuple[int, ...], type]] = {
    "class_ids": ((), np.int64),
    "instance_ids": ((), np.int64),
    "bboxes": ((4,), np.int64),
    "scales": ((), np.float32),
    "rotations": ((3, 3), np.float32),
    "translations": ((3,), np.float32),
    "size": ((3,), np.float32),
    "poses": ((4, 4), np.float32),
    "handle_visibility": ((), np.int64),
}
_INTEGER_KEYS = frozenset({"class_ids", "instance_ids", "bboxes", "handle_visibility"})

DEFAULT_ROT_TOL = 1e-3
"""Largest accepted entry of ``|R^T R - I|`` (and ``|det R - 1|``) for label rotations."""


def label_problems(label: Any, image_hw: tuple[int, int] | None = None,
                   rot_tol: float = DEFAULT_ROT_TOL) -> list[str]:
    """Everything wrong with a label dict on its own (no mask or meta needed).

    Checks the keys, the shape of every key for N instances, finiteness, class ids in 1..6, unique
    instance ids, boxes ``[y1, x1, y2, x2]`` non-empty and (given ``image_hw``) inside the image,
    positive scales and sizes, rotations orthonormal with determinant +1, ``poses == [sR | T]`` and
    handle visibility in {0, 1}. The filled keys (size, poses, handle_visibility) may be absent.

    Args:
        label: the unpickled object.
        image_hw: (H, W) of the frame in pixels, to check that boxes lie inside it.
        rot_tol: largest accepted entry of ``|R^T R - I|`` and of ``|det R - 1|``.

    Returns:
        One short message per problem, empty when the label is fine.
    """
    if not isinstance(label, Mapping):
        return [f"expected a dict of label arrays, got {type(label).__name__}"]
    problems: list[str] = []
    missing = [k for k in LABEL_BASE_KEYS if k not in label]
    if missing:
        problems.append(f"missing key(s) {', '.join(missing)}")
    arrays: dict[str, np.ndarray] = {}
    for key in _LABEL_SPEC:
        if key not in label:
            continue
        try:
            arr = np.asarray(label[key])
        except Exception as err:  # ragged lists and the like
            problems.append(f"'{key}' is not an array ({type(err).__name__})")
            continue
        if arr.dtype.kind not in "biuf":
            problems.append(f"'{key}' is not numeric (dtype {arr.dtype})")
            continue
        arrays[key] = arr
    n = _instance_count(label, arrays)
    good: dict[str, np.ndarray] = {}
    for key, arr in arrays.items():
        expected = (n, *_LABEL_SPEC[key][0])
        if arr.shape != expected:
            problems.append(f"'{key}' has shape {arr.shape}, expected {expected} (N = {n} instances)")
        elif arr.dtype.kind == "f" and not np.isfinite(arr).all():
            problems.append(f"'{key}' has non-finite values")
        elif key in _INTEGER_KEYS and arr.dtype.kind == "f" and not np.array_equal(arr, np.rint(arr)):
            problems.append(f"'{key}' has non-integer values")
        else:
            good[key] = arr
    if "model_list" in label:
        models = label["model_list"]
        if (not isinstance(models, (list, tuple, np.ndarray)) or np.ndim(models) != 1
                or not all(isinstance(m, str) for m in models)):
            problems.append(f"'model_list' must be a list of model names, got {type(models).__name__}")
        elif len(models) != n:
            problems.append(f"'model_list' has {len(models)} names, expected {n} (N = {n} instances)")
    problems += _label_value_problems(good, image_hw, rot_tol)
    return problems


def _instance_count(label: Mapping, arrays: Mapping[str, np.ndarray]) -> int:
    for key in ("instance_ids", "class_ids"):
        if key in arrays and arrays[key].ndim == 1:
            return int(arrays[key].shape[0])
    for arr in arrays.values():
        if arr.ndim >= 1:
            return int(arr.shape[0])
    return len(label["model_list"]) if isinstance(label.get("model_list"), (list, tuple)) else 0


def _label_value_problems(a: Mapping[str, np.ndarray], image_hw: tuple[int, int] | None,
                          rot_tol: float) -> list[str]:
    problems = []
    if "class_ids" in a:
        bad = np.flatnonzero((a["class_ids"] < 1) | (a["class_ids"] > NUM_CATEGORIES))
        if bad.size:
            items = ", ".join(f"[{i}] = {a['class_ids'][i]:g}" for i in bad)
            problems.append(f"class_ids outside 1..{NUM_CATEGORIES}: {items}")
    if "instance_ids" in a:
        ids, counts = np.unique(a["instance_ids"], return_counts=True)
        if (counts > 1).any():
            problems.append(f"duplicate instance_ids {[int(i) for i in ids[counts > 1]]}")
    if "bboxes" in a:
        for i, (y1, x1, y2, x2) in enumerate(a["bboxes"].astype(np.int64)):
            box = [int(y1), int(x1), int(y2), int(x2)]
            if y2 <= y1 or x2 <= x1:
                problems.append(f"bboxes[{i}] = {box} is empty or inverted (expected [y1, x1, y2, x2])")
            elif image_hw is not None and (y1 < 0 or x1 < 0 or y2 > image_hw[0] or x2 > image_hw[1]):
                problems.append(f"bboxes[{i}] = {box} [y1, x1, y2, x2] lies outside the "
                                f"{image_hw[1]}x{image_hw[0]} image")
    for key in ("scales", "size"):
        if key in a:
            bad = np.flatnonzero(~(a[key] > 0).reshape(len(a[key]), int(np.prod(a[key].shape[1:]))).all(axis=1))
            if bad.size:
                problems.append(f"'{key}' must be positive, not at index {[int(i) for i in bad]}")
    if "rotations" in a and len(a["rotations"]):
        rot = a["rotations"].astype(np.float64)
        orth = np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(rot)
        for i in np.flatnonzero((orth > rot_tol) | (np.abs(det - 1.0) > rot_tol)):
            problems.append(f"rotations[{i}] is not a rotation (max |R^T R - I| = {orth[i]:.3g}, "
                            f"det = {det[i]:.4g}; expected orthonormal with det +1)")
    if "poses" in a and {"scales", "rotations", "translations"} <= a.keys() and len(a["poses"]):
        expected = pose_matrices(a["scales"], a["rotations"], a["translations"]).astype(np.float64)
        diff = np.abs(a["poses"].astype(np.float64) - expected)
        scale = np.maximum(np.abs(a["scales"].astype(np.float64)), 1e-6)
        bad = ((diff[:, :3, :3].max(axis=(1, 2)) > rot_tol * scale + 1e-6)
               | (diff[:, :3, 3].max(axis=1) > 1e-4) | (diff[:, 3].max(axis=1) > 1e-6))
        for i in np.flatnonzero(bad):
            problems.append(f"poses[{i}] differs from [scale * R | T; 0 0 0 1] "
                            f"(max diff {diff[i].max():.3g})")
    if "handle_visibility" in a:
        bad = np.flatnonzero((a["handle_visibility"] != 0) & (a["handle_visibility"] != 1))
        if bad.size:
            problems.append(f"'handle_visibility' must be 0 or 1, not at index {[int(i) for i in bad]}")
    return problems


def pose_matrices(scales: np.ndarray, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """Stack ``[s R | T; 0 0 0 1]``.

    Args:
        scales: (N,) model -> metres scale factors.
        rotations: (N, 3, 3) model -> camera rotations.
        translations: (N, 3) metres, camera frame.

    Returns:
        (N, 4, 4) float32 similarity transforms model -> camera.
    """
    scales = np.asarray(scales, dtype=np.float32)
    n = scales.shape[0]
    poses = np.zeros((n, 4, 4), dtype=np.float32)
    poses[:, :3, :3] = scales[:, None, None] * np.asarray(rotations, dtype=np.float32)
    poses[:, :3, 3] = np.asarray(translations, dtype=np.float32)
    poses[:, 3, 3] = 1.0
    return poses


def complete_label(label: Mapping[str, Any],
                   extents_fn: Callable[[str], np.ndarray] | None = None) -> dict[str, Any]:
    """Canonical copy of a valid label with the filled keys added where absent.

    Canonical dtypes: int64 ids, boxes and handle visibility; float32 scales, rotations, translations,
    size and poses; ``model_list`` a list of str. Extra keys are kept (after the known ones, sorted).

    Args:
        label: a label for which :func:`label_problems` reports nothing.
        extents_fn: model name -> (3,) model-space extents, used when ``size`` is missing.

    Returns:
        A new dict holding every key of :data:`LABEL_KEYS`.
    """
    out = canonical_label(label)
    n = out["instance_ids"].shape[0]
    if "size" not in out:
        if extents_fn is None:
            raise ValueError("label has no 'size' and no model folder is known to fill it from")
        sizes = [np.asarray(extents_fn(name), dtype=np.float32) for name in out["model_list"]]
        out["size"] = np.stack(sizes).reshape(n, 3) if sizes else np.zeros((0, 3), dtype=np.float32)
    if "poses" not in out:
        out["poses"] = pose_matrices(out["scales"], out["rotations"], out["translations"])
    if "handle_visibility" not in out:
        out["handle_visibility"] = np.ones(n, dtype=np.int64)
    ordered = {key: out[key] for key in LABEL_KEYS}
    ordered.update((key, value) for key, value in out.items() if key not in ordered)
    return ordered


def canonical_label(label: Mapping[str, Any]) -> dict[str, Any]:
    """Label with canonical dtypes and key order, without filling anything (for deterministic pickles).

    Args:
        label: a label for which :func:`label_problems` reports nothing.
    """
    out: dict[str, Any] = {}
    for key in LABEL_KEYS:
        if key == "model_list":
            out[key] = [str(m) for m in label["model_list"]]
        elif key in label:
            out[key] = np.array(label[key], dtype=_LABEL_SPEC[key][1])
    for key in sorted((k for k in label if k not in out), key=str):
        out[key] = label[key]
    return out
