"""Reading, writing and checking the NOCS folder layout (NOCS-REAL and the project's synthetic data).

Both the real NOCS-REAL download and the synthetic data the project generates go through this module, so the
rest of fsnet sees one format::

    ROOT/Real/{train,test}/scene_K/NNNN_color.png   8-bit BGR (as cv2 writes it)
    ROOT/Real/{train,test}/scene_K/NNNN_depth.png   uint16 millimetres (or the 3-channel CAMERA encoding)
    ROOT/Real/{train,test}/scene_K/NNNN_mask.png    uint8 instance ids, 255 = background
    ROOT/Real/{train,test}/scene_K/NNNN_coord.png   NOCS map (optional)
    ROOT/Real/{train,test}/scene_K/NNNN_meta.txt    lines ``instance_id class_id model_name``
    ROOT/Real/{train,test}/scene_K/NNNN_label.pkl   preprocessed labels (restricted unpickler)
    ROOT/Real/{train,test}_list.txt                 frames relative to ROOT/Real (``train/scene_1/0000``)
    ROOT/obj_models/real_{train,test}/<model_name>.obj   normalised models (bounding-box diagonal 1)
    ROOT/dataset_card.json                          optional description written by the generator

The writer makes every file appear atomically (:mod:`fsnet.utils.atomic`) and writes the label pickle
last, so a frame is complete if and only if its label file exists. Writes are deterministic byte for byte
(fixed PNG compression, fixed pickle protocol, canonical label dtypes).
"""

from __future__ import annotations

import json
import pickle
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, NamedTuple

import cv2
import numpy as np

from fsnet.constants import MASK_BACKGROUND, NUM_CATEGORIES
from fsnet.utils.atomic import atomic_write_bytes, atomic_write_files, atomic_write_json
from fsnet.utils.safe_pickle import UnsafePickleError, safe_load, safe_loads

SPLITS: tuple[str, ...] = ("train", "test")
SUBSET_DIR = "Real"
MODELS_DIR = "obj_models"
DATASET_CARD = "dataset_card.json"

SUFFIXES: dict[str, str] = {
    "color": "_color.png",
    "depth": "_depth.png",
    "mask": "_mask.png",
    "coord": "_coord.png",
    "meta": "_meta.txt",
    "label": "_label.pkl",
}
REQUIRED_FILES: tuple[str, ...] = ("color", "depth", "mask", "meta", "label")
"""Files every frame must have; the NOCS map (``coord``) is optional."""

LABEL_BASE_KEYS: tuple[str, ...] = (
    "class_ids", "instance_ids", "bboxes", "scales", "rotations", "translations", "model_list",
)
LABEL_FILLED_KEYS: tuple[str, ...] = ("size", "poses", "handle_visibility")
"""Keys real NOCS train labels lack; :meth:`NocsFrame.load_label` fills them."""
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

PNG_COMPRESSION = 3
PICKLE_PROTOCOL = 4
DEFAULT_BBOX_TOL_PX = 5
"""How far (pixels) a label box may lie from its mask's extent before ``check`` reports it."""
DEFAULT_ROT_TOL = 1e-3
"""Largest accepted entry of ``|R^T R - I|`` (and ``|det R - 1|``) for label rotations."""


class MetaEntry(NamedTuple):
    """One line of ``NNNN_meta.txt``."""

    instance_id: int
    class_id: int
    model_name: str


# --------------------------------------------------------------------------------------------- encoding


def encode_coord(coord_model: np.ndarray) -> np.ndarray:
    """Encode model coordinates as the 8-bit BGR NOCS map NOCS writes.

    ``c = p + 0.5``, then ``c_z = 1 - c_z`` (the NOCS convention), then RGB -> BGR and ``round(255 c)``.
    Non-finite values (background) become 0, the black of NOCS maps.

    Args:
        coord_model: (H, W, 3) float model coordinates p in [-0.5, 0.5] (normalised model frame);
            values outside are clipped.

    Returns:
        (H, W, 3) uint8 BGR image ready for ``cv2.imencode``.
    """
    coord_model = np.asarray(coord_model)
    if coord_model.ndim != 3 or coord_model.shape[2] != 3 or coord_model.dtype.kind != "f":
        raise ValueError(f"coord_model: expected a (H, W, 3) float array, got {coord_model.dtype} "
                         f"{coord_model.shape}")
    c = coord_model.astype(np.float32)  # a copy, worked on in place (this runs once per written frame)
    # (-0.5, -0.5, 0.5) encodes to black, the NOCS background
    c[~np.isfinite(c).all(axis=2)] = (-0.5, -0.5, 0.5)
    c += np.float32(0.5)
    c[..., 2] = np.float32(1.0) - c[..., 2]
    np.clip(c, 0.0, 1.0, out=c)
    c *= np.float32(255.0)
    np.rint(c, out=c)
    return np.ascontiguousarray(c[..., ::-1].astype(np.uint8))


def decode_coord(coord_bgr: np.ndarray) -> np.ndarray:
    """Decode an 8-bit BGR NOCS map (as cv2 reads it) into model coordinates.

    Args:
        coord_bgr: (H, W, 3) or (H, W, 4) uint8, cv2 channel order.

    Returns:
        (H, W, 3) float32 model coordinates ``p = c - 0.5`` in [-0.5, 0.5]. Background pixels (black)
        decode to (-0.5, -0.5, 0.5); select object pixels with the mask.
    """
    coord_bgr = np.asarray(coord_bgr)
    if coord_bgr.ndim != 3 or coord_bgr.shape[2] not in (3, 4) or coord_bgr.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit 3-channel NOCS map, got {coord_bgr.dtype} {coord_bgr.shape}")
    c = coord_bgr[..., 2::-1].astype(np.float32) / np.float32(255.0)
    c[..., 2] = 1.0 - c[..., 2]
    return c - np.float32(0.5)


def decode_color(raw: np.ndarray) -> np.ndarray:
    """(H, W, 3|4) uint8 BGR(A) or (H, W) grey, as cv2 reads them, -> (H, W, 3) uint8 RGB."""
    if raw.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit colour image, got dtype {raw.dtype}")
    if raw.ndim == 2:
        return np.repeat(raw[..., None], 3, axis=2)
    if raw.ndim == 3 and raw.shape[2] in (3, 4):
        return np.ascontiguousarray(raw[..., 2::-1])
    raise ValueError(f"expected a 3-channel colour image, got shape {raw.shape}")


def decode_depth(raw: np.ndarray) -> np.ndarray:
    """Depth image as cv2 reads it -> (H, W) uint16 millimetres.

    Accepts single-channel uint16 and the 3-channel 8-bit CAMERA encoding ``depth = ch1 * 256 + ch2``
    (cv2 channel order).
    """
    if raw.ndim == 2 and raw.dtype == np.uint16:
        return raw
    if raw.ndim == 3 and raw.shape[2] in (3, 4) and raw.dtype == np.uint8:
        return (raw[..., 1].astype(np.uint16) << 8) | raw[..., 2].astype(np.uint16)
    raise ValueError(f"expected uint16 single-channel depth (or 3-channel 8-bit CAMERA encoding), "
                     f"got {raw.dtype} {raw.shape}")


def decode_mask(raw: np.ndarray) -> np.ndarray:
    """Instance mask as cv2 reads it -> (H, W) uint8 ids (255 background); 3-channel masks use channel 2."""
    if raw.dtype != np.uint8:
        raise ValueError(f"expected a uint8 instance mask, got dtype {raw.dtype}")
    if raw.ndim == 2:
        return raw
    if raw.ndim == 3 and raw.shape[2] in (3, 4):
        return np.ascontiguousarray(raw[..., 2])
    raise ValueError(f"expected a single-channel instance mask, got shape {raw.shape}")


def _encode_png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:  # pragma: no cover - cv2 only fails here for unsupported dtypes, which callers exclude
        raise ValueError(f"cv2 could not encode a {image.dtype} {image.shape} image as PNG")
    return buf.tobytes()


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG unchanged (bit depth and channels as stored, cv2 channel order); errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file missing")
    data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    raw = None
    if data.size:
        try:
            raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        except cv2.error:
            raw = None
    if raw is None:
        raise ValueError(f"{path}: not a readable image")
    return raw


# ----------------------------------------------------------------------------------------- meta and models


def parse_meta(text: str) -> list[MetaEntry]:
    """Parse ``NNNN_meta.txt`` text (lines ``instance_id class_id model_name``; blank lines skipped)."""
    entries: list[MetaEntry] = []
    seen: set[int] = set()
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 3 or not re.fullmatch(r"-?\d+", parts[0]) or not re.fullmatch(r"-?\d+", parts[1]):
            raise ValueError(f"line {lineno}: expected 'instance_id class_id model_name', "
                             f"got {line.strip()!r}")
        entry = MetaEntry(int(parts[0]), int(parts[1]), parts[2])
        if entry.instance_id in seen:
            raise ValueError(f"line {lineno}: instance id {entry.instance_id} listed twice")
        seen.add(entry.instance_id)
        entries.append(entry)
    return entries


def format_meta(meta: Iterable[Sequence[Any]]) -> str:
    """Text of a meta file for ``(instance_id, class_id, model_name)`` entries (validated)."""
    lines = []
    seen: set[int] = set()
    for i, entry in enumerate(meta):
        if len(entry) != 3:
            raise ValueError(f"meta[{i}]: expected (instance_id, class_id, model_name), got {entry!r}")
        iid, cid, name = entry
        if not isinstance(name, str) or not name or any(ch.isspace() for ch in name) or "/" in name:
            raise ValueError(f"meta[{i}]: model name must be a non-empty word without '/', got {name!r}")
        iid, cid = _as_int(iid, f"meta[{i}] instance_id"), _as_int(cid, f"meta[{i}] class_id")
        if not 0 <= iid < MASK_BACKGROUND:
            raise ValueError(f"meta[{i}]: instance id must be in 0..{MASK_BACKGROUND - 1} to fit the "
                             f"uint8 mask, got {iid}")
        if iid in seen:
            raise ValueError(f"meta[{i}]: instance id {iid} listed twice")
        seen.add(iid)
        lines.append(f"{iid} {cid} {name}\n")
    return "".join(lines)


def _as_int(value: Any, what: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{what}: expected an integer, got {value!r}")
    return int(value)


def read_obj_vertices(path: str | Path) -> np.ndarray:
    """Vertices of a Wavefront .obj file: (V, 3) float64 model coordinates (only ``v`` lines are read)."""
    path = Path(path)
    rows = []
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith("v "):
                rows.append(line.split()[1:4])
    try:
        vertices = np.asarray(rows, dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"{path}: malformed vertex line ({err})") from None
    if vertices.ndim != 2 or vertices.shape[0] == 0 or vertices.shape[1] != 3:
        raise ValueError(f"{path}: no vertices found")
    if not np.isfinite(vertices).all():
        raise ValueError(f"{path}: non-finite vertex coordinates")
    return vertices


def obj_extents(path: str | Path) -> np.ndarray:
    """Axis-aligned bounding-box extents ``max - min`` of an .obj model: (3,) float64 model units."""
    vertices = read_obj_vertices(path)
    return vertices.max(axis=0) - vertices.min(axis=0)


# --------------------------------------------------------------------------------------------- labels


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
    out = _canonical_label(label)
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


def _canonical_label(label: Mapping[str, Any]) -> dict[str, Any]:
    """Label with canonical dtypes and key order, without filling anything (for deterministic pickles)."""
    out: dict[str, Any] = {}
    for key in LABEL_KEYS:
        if key == "model_list":
            out[key] = [str(m) for m in label["model_list"]]
        elif key in label:
            out[key] = np.array(label[key], dtype=_LABEL_SPEC[key][1])
    for key in sorted((k for k in label if k not in out), key=str):
        out[key] = label[key]
    return out


def consistency_problems(mask: np.ndarray, meta: Sequence[MetaEntry], label: Mapping[str, Any] | None,
                         bbox_tol: int = DEFAULT_BBOX_TOL_PX) -> list[tuple[str, str]]:
    """Disagreements between a frame's mask, meta and (valid) label.

    Every non-background id of the mask must be in meta; every label instance must be in the mask and in
    meta with the same class and model, and its box must match the mask's extent within ``bbox_tol``.

    Args:
        mask: (H, W) uint8 instance ids, 255 background.
        meta: the frame's meta entries.
        label: a label :func:`label_problems` accepts, or None to skip the label checks.
        bbox_tol: pixels.

    Returns:
        ``(kind, message)`` pairs, ``kind`` being ``'mask'`` or ``'label'`` (the file at fault).
    """
    problems: list[tuple[str, str]] = []
    by_id = {e.instance_id: e for e in meta}
    in_mask = np.unique(mask)
    in_mask = set(int(i) for i in in_mask[in_mask != MASK_BACKGROUND])
    unknown = sorted(in_mask - by_id.keys())
    if unknown:
        problems.append(("mask", f"instance id(s) {unknown} not in the meta file"))
    if label is None:
        return problems
    for i, iid in enumerate(np.asarray(label["instance_ids"]).astype(np.int64).tolist()):
        entry = by_id.get(iid)
        if entry is None:
            problems.append(("label", f"instance_ids[{i}] = {iid} not in the meta file"))
        else:
            cid = int(np.asarray(label["class_ids"])[i])
            if cid != entry.class_id:
                problems.append(("label", f"class_ids[{i}] = {cid} but meta gives class {entry.class_id} "
                                          f"for instance {iid}"))
            if str(label["model_list"][i]) != entry.model_name:
                problems.append(("label", f"model_list[{i}] = {label['model_list'][i]!r} but meta gives "
                                          f"{entry.model_name!r} for instance {iid}"))
        if iid not in in_mask:
            problems.append(("label", f"instance_ids[{i}] = {iid} not present in the mask"))
            continue
        on = mask == iid
        rows, cols = np.flatnonzero(on.any(axis=1)), np.flatnonzero(on.any(axis=0))
        extent = [int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1]
        box = np.asarray(label["bboxes"])[i].astype(np.int64).tolist()
        off = int(np.abs(np.subtract(box, extent)).max())
        if off > bbox_tol:
            problems.append(("label", f"bboxes[{i}] = {box} is {off} px from the mask extent {extent} of "
                                      f"instance {iid} (tolerance {bbox_tol} px)"))
    return problems


# --------------------------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class NocsFrame:
    """One frame of the NOCS layout.

    Attributes:
        prefix: path without suffix, e.g. ``ROOT/Real/train/scene_1/0000``.
        split: ``'train'`` or ``'test'`` ('' when unknown).
        name: the frame relative to ``ROOT/Real`` as the split lists write it, e.g. ``train/scene_1/0000``.
        layout: the dataset the frame belongs to (needed to fill ``size`` from the models).
    """

    prefix: Path
    split: str = ""
    name: str = ""
    layout: NocsLayout | None = field(default=None, repr=False, compare=False)

    def path(self, kind: str) -> Path:
        """Path of one of the frame's files; ``kind`` is a key of :data:`SUFFIXES`."""
        if kind not in SUFFIXES:
            raise ValueError(f"unknown frame file kind {kind!r}; expected one of {tuple(SUFFIXES)}")
        return self.prefix.with_name(self.prefix.name + SUFFIXES[kind])

    color_path = property(lambda self: self.path("color"))
    depth_path = property(lambda self: self.path("depth"))
    mask_path = property(lambda self: self.path("mask"))
    coord_path = property(lambda self: self.path("coord"))
    meta_path = property(lambda self: self.path("meta"))
    label_path = property(lambda self: self.path("label"))

    def is_complete(self) -> bool:
        """Whether the frame was fully written (the writer writes the label last)."""
        return self.label_path.is_file()

    def has_coord(self) -> bool:
        """Whether the frame has a NOCS map."""
        return self.coord_path.is_file()

    def load_color(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return _decoded(self.color_path, decode_color)

    def load_depth(self) -> np.ndarray:
        """(H, W) uint16 millimetres (0 = no measurement)."""
        return _decoded(self.depth_path, decode_depth)

    def load_mask(self) -> np.ndarray:
        """(H, W) uint8 instance ids, 255 = background."""
        return _decoded(self.mask_path, decode_mask)

    def load_coord(self) -> np.ndarray:
        """(H, W, 3) float32 model coordinates ``p = c - 0.5`` (normalised model frame)."""
        return _decoded(self.coord_path, decode_coord)

    def load_meta(self) -> list[MetaEntry]:
        """The meta entries ``(instance_id, class_id, model_name)`` in file order."""
        path = self.meta_path
        if not path.is_file():
            raise FileNotFoundError(f"{path}: file missing")
        try:
            return parse_meta(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: {err}") from None

    def load_label(self, complete: bool = True) -> dict[str, Any]:
        """The label pickle, read with the restricted unpickler, validated and (by default) completed.

        Returns:
            dict with ``class_ids`` (N,) int64 1..6, ``instance_ids`` (N,) int64, ``bboxes`` (N, 4) int64
            [y1, x1, y2, x2] pixels (y2, x2 exclusive), ``scales`` (N,) float32 model -> metres,
            ``rotations`` (N, 3, 3) float32, ``translations`` (N, 3) float32 metres (camera frame),
            ``model_list`` list[str], ``size`` (N, 3) float32 model-space extents (metric size is
            ``scales[:, None] * size``), ``poses`` (N, 4, 4) float32 ``[sR | T]`` and
            ``handle_visibility`` (N,) int64. Missing filled keys are computed: size from the models'
            .obj extents (needs ``layout``), poses from scale, rotation and translation, handle
            visibility 1. With ``complete=False`` the raw validated dict is returned.

        Raises:
            UnsafePickleError: the pickle asks for anything but numpy arrays and builtin containers.
            ValueError: the label is malformed (the message names the file and every problem).
        """
        path = self.label_path
        if not path.is_file():
            raise FileNotFoundError(f"{path}: file missing")
        label = safe_load(path)
        problems = label_problems(label)
        if problems:
            raise ValueError(f"{path}: " + "; ".join(problems))
        if not complete:
            return dict(label)
        extents_fn = None
        if self.layout is not None:
            layout, split = self.layout, self.split
            extents_fn = lambda name: layout.model_extents(split, name)  # noqa: E731
        try:
            return complete_label(label, extents_fn)
        except (ValueError, FileNotFoundError) as err:
            raise type(err)(f"{path}: cannot fill the label: {err}") from None


def _decoded(path: Path, decode: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    raw = read_png(path)
    try:
        return decode(raw)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def _natural_key(text: str) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return split


def _relative_parts(name: str, where: str) -> tuple[str, ...]:
    pure = PurePosixPath(name.replace("\\", "/"))
    if pure.is_absolute() or not pure.parts or any(p in ("..", ".") for p in pure.parts):
        raise ValueError(f"{where}: frame {name!r} must be a relative path like 'train/scene_1/0000'")
    return pure.parts


class NocsLayout:
    """A dataset folder in the NOCS layout (NOCS-REAL or the project's synthetic data).

    Args:
        root: the folder holding ``Real/`` and ``obj_models/``.

    Raises:
        FileNotFoundError: ``root`` or ``root/Real`` does not exist.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: dataset root not found (expected a folder holding "
                                    f"{SUBSET_DIR}/ and {MODELS_DIR}/)")
        self.real_dir = self.root / SUBSET_DIR
        if not self.real_dir.is_dir():
            raise FileNotFoundError(f"{self.real_dir}: missing; expected the NOCS layout "
                                    f"ROOT/{SUBSET_DIR}/{{train,test}}/scene_K/NNNN_*.png")
        self._extents: dict[tuple[str, str], np.ndarray] = {}

    def __repr__(self) -> str:
        return f"NocsLayout({str(self.root)!r})"

    def list_candidates(self, split: str) -> list[Path]:
        """Split list files looked for, in order of preference."""
        _check_split(split)
        return [self.real_dir / f"{split}_list.txt", self.real_dir / f"{split}_list_all.txt"]

    def list_path(self, split: str) -> Path | None:
        """The split list in use, or None when the frames are found by globbing."""
        return next((p for p in self.list_candidates(split) if p.is_file()), None)

    def frame(self, name: str, split: str | None = None) -> NocsFrame:
        """The frame ``name`` (relative to ``ROOT/Real``, e.g. ``test/scene_1/0000``)."""
        parts = _relative_parts(name, str(self.real_dir))
        split = _check_split(split if split is not None else parts[0])
        return NocsFrame(self.real_dir.joinpath(*parts), split, "/".join(parts), self)

    def split_frames(self, split: str) -> list[NocsFrame]:
        """Frames of a split: from ``{split}_list.txt`` (or ``{split}_list_all.txt``), else by globbing.

        Listed frames are returned in list order and not checked for existence (``fsnet-data check`` does
        that); globbed frames (every ``*_color.png`` under ``Real/{split}/*/``) in natural order.

        Raises:
            ValueError: unknown split or a list entry that is not a relative frame path.
            FileNotFoundError: neither a list nor the split folder exists.
        """
        list_path = self.list_path(split)
        if list_path is not None:
            frames = []
            for lineno, line in enumerate(list_path.read_text(encoding="utf-8").splitlines(), start=1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                parts = _relative_parts(line, f"{list_path}: line {lineno}")
                frames.append(NocsFrame(self.real_dir.joinpath(*parts), split, "/".join(parts), self))
            return frames
        split_dir = self.real_dir / split
        if not split_dir.is_dir():
            tried = " or ".join(str(p) for p in self.list_candidates(split))
            raise FileNotFoundError(f"{split_dir}: split folder missing (and no list {tried})")
        suffix = SUFFIXES["color"]
        names = sorted((f"{split}/{p.parent.name}/{p.name[: -len(suffix)]}"
                        for p in split_dir.glob(f"*/*{suffix}")), key=_natural_key)
        return [self.frame(name, split) for name in names]

    def model_dirs(self, split: str) -> list[Path]:
        """Folders searched for the models of a split, in order."""
        _check_split(split)
        return [self.root / MODELS_DIR / f"real_{split}", self.root / MODELS_DIR / split]

    def model_path(self, split: str, name: str) -> Path:
        """Path of the .obj of model ``name`` (``obj_models/real_{split}/`` or ``obj_models/{split}/``)."""
        if not name or "/" in name or "\\" in name or name in (".", ".."):
            raise ValueError(f"model name must be a plain file stem, got {name!r}")
        candidates = [d / f"{name}.obj" for d in self.model_dirs(split)]
        for path in candidates:
            if path.is_file():
                return path
        raise FileNotFoundError(f"model {name!r} not found: looked for " + " and ".join(map(str, candidates)))

    def model_extents(self, split: str, name: str) -> np.ndarray:
        """(3,) float64 bounding-box extents of a normalised model (read once, then cached)."""
        key = (split, name)
        if key not in self._extents:
            self._extents[key] = obj_extents(self.model_path(split, name))
        return self._extents[key].copy()

    def dataset_card(self) -> dict[str, Any] | None:
        """The parsed ``dataset_card.json``, or None when there is none."""
        path = self.root / DATASET_CARD
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None


def frame_prefix(root: str | Path, split: str, scene: int, index: int) -> Path:
    """``ROOT/Real/{split}/scene_{scene}/{index:04d}``, the prefix the writer takes."""
    return Path(root) / SUBSET_DIR / _check_split(split) / f"scene_{int(scene)}" / f"{int(index):04d}"


# --------------------------------------------------------------------------------------------- checking


@dataclass
class FrameCheck:
    """Result of :func:`check_frame`.

    Attributes:
        problems: one ``"<file>: <what is wrong>"`` line per problem.
        class_counts: (NUM_CATEGORIES,) int64 labelled instances per category (from a valid label).
        has_coord: whether the frame has a NOCS map.
    """

    problems: list[str]
    class_counts: np.ndarray
    has_coord: bool


def check_frame(frame: NocsFrame, bbox_tol: int = DEFAULT_BBOX_TOL_PX,
                rot_tol: float = DEFAULT_ROT_TOL) -> FrameCheck:
    """Check one frame: files, image sizes and dtypes, mask vs meta, label vs mask and meta, models.

    Args:
        frame: the frame (its ``layout`` is needed to check the models).
        bbox_tol: pixels a label box may lie from its mask's extent.
        rot_tol: tolerance of the rotation checks.
    """
    problems: list[str] = []
    counts = np.zeros(NUM_CATEGORIES, dtype=np.int64)

    def report(kind: str, what: str) -> None:
        problems.append(f"{frame.path(kind)}: {what}")

    for kind in REQUIRED_FILES:
        if not frame.path(kind).is_file():
            report(kind, "file missing")
    has_coord = frame.has_coord()

    images: dict[str, np.ndarray] = {}
    decoders = {"color": decode_color, "depth": decode_depth, "mask": decode_mask, "coord": decode_coord}
    for kind, decode in decoders.items():
        if not frame.path(kind).is_file():
            continue
        try:
            raw = read_png(frame.path(kind))  # its errors name the file already
        except ValueError as err:
            problems.append(str(err))
            continue
        try:
            decode(raw)  # raises for a wrong dtype or channel count
        except ValueError as err:
            report(kind, str(err))
            continue
        images[kind] = raw
    image_hw = None
    if images:
        ref = "color" if "color" in images else next(iter(images))
        image_hw = images[ref].shape[:2]
        for kind, raw in images.items():
            if raw.shape[:2] != image_hw:
                report(kind, f"size {raw.shape[1]}x{raw.shape[0]} differs from the {ref} image "
                             f"{image_hw[1]}x{image_hw[0]}")
        if "mask" in images and images["mask"].shape[:2] != image_hw:
            del images["mask"]  # comparing labels with a mask of the wrong size would only add noise

    meta = None
    if frame.meta_path.is_file():
        try:
            meta = frame.load_meta()
        except ValueError as err:
            problems.append(str(err))
    if meta is not None and frame.layout is not None and frame.split in SPLITS:
        for entry in meta:
            try:
                frame.layout.model_extents(frame.split, entry.model_name)  # cached after the first frame
            except FileNotFoundError as err:
                report("meta", f"instance {entry.instance_id}: {err}")
            except (ValueError, OSError) as err:
                report("meta", f"instance {entry.instance_id}: model {entry.model_name!r} unusable ({err})")

    label = None
    if frame.label_path.is_file():
        try:
            label = safe_loads(frame.label_path.read_bytes())
        except UnsafePickleError as err:
            report("label", f"pickle refused by the restricted unpickler ({err})")
        except Exception as err:  # truncated or not a pickle at all
            report("label", f"not a readable pickle ({type(err).__name__}: {err})")
        else:
            label_issues = label_problems(label, image_hw, rot_tol)
            for issue in label_issues:
                report("label", issue)
            if label_issues:
                label = None
            else:
                ids = np.asarray(label["class_ids"]).astype(np.int64)
                counts += np.bincount(ids - 1, minlength=NUM_CATEGORIES)
    mask = decode_mask(images["mask"]) if "mask" in images else None
    if mask is not None and meta is not None:
        for kind, what in consistency_problems(mask, meta, label, bbox_tol):
            report(kind, what)
    return FrameCheck(problems, counts, has_coord)


# --------------------------------------------------------------------------------------------- writing


def _check_image(arr: Any, name: str, shape_tail: tuple[int, ...], dtype: type,
                 hw: tuple[int, int] | None) -> np.ndarray:
    arr = np.asarray(arr)
    want = "(H, W" + "".join(f", {d}" for d in shape_tail) + ")"
    if arr.ndim != 2 + len(shape_tail) or arr.shape[2:] != shape_tail or arr.dtype != dtype:
        raise ValueError(f"{name}: expected a {want} {np.dtype(dtype).name} array, "
                         f"got {arr.dtype} {arr.shape}")
    if hw is not None and arr.shape[:2] != hw:
        raise ValueError(f"{name}: expected size (H, W) = {hw} like color_rgb, got {arr.shape[:2]}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{name}: empty image {arr.shape}")
    return arr


def write_frame(frame_prefix: str | Path, color_rgb: np.ndarray, depth_mm: np.ndarray, mask: np.ndarray,
                coord_model: np.ndarray | None, meta: Iterable[Sequence[Any]], label: Mapping[str, Any],
                *, validate: bool = True, bbox_tol: int = DEFAULT_BBOX_TOL_PX) -> NocsFrame:
    """Write one frame of the NOCS layout, atomically and deterministically.

    Every file is first written under a temporary name in the target folder and then renamed into
    place; the label pickle comes last, so the frame is complete iff its label exists. An existing label
    is removed before anything is replaced, so a failed rewrite leaves an incomplete frame, never a mix.

    Args:
        frame_prefix: e.g. ``ROOT/Real/train/scene_1/0000`` (see :func:`frame_prefix`); folders are created.
        color_rgb: (H, W, 3) uint8 RGB.
        depth_mm: (H, W) uint16 millimetres.
        mask: (H, W) uint8 instance ids, 255 = background.
        coord_model: (H, W, 3) float model coordinates in [-0.5, 0.5] (NaN = background), or None to
            write no NOCS map (an old one is removed).
        meta: ``(instance_id, class_id, model_name)`` per instance, visible or not.
        label: the label dict (see :meth:`NocsFrame.load_label`); size, poses and handle_visibility are
            optional. It is stored with canonical dtypes.
        validate: also check the mask and label against meta (as ``fsnet-data check`` does).
        bbox_tol: pixels, for the box check of ``validate``.

    Returns:
        The written frame (without a layout).

    Raises:
        ValueError: an input has the wrong shape or dtype, the label is invalid or (``validate``) the
            mask, meta and label disagree; nothing is written then.
    """
    prefix = Path(frame_prefix)
    if not prefix.name:
        raise ValueError(f"frame_prefix: expected a path like ROOT/Real/train/scene_1/0000, "
                         f"got {frame_prefix!r}")
    color_rgb = _check_image(color_rgb, "color_rgb", (3,), np.uint8, None)
    hw = color_rgb.shape[:2]
    depth_mm = _check_image(depth_mm, "depth_mm", (), np.uint16, hw)
    mask = _check_image(mask, "mask", (), np.uint8, hw)
    if coord_model is not None:
        coord_model = np.asarray(coord_model)
        if coord_model.dtype.kind != "f":
            raise ValueError(f"coord_model: expected a float array, got {coord_model.dtype}")
        coord_model = _check_image(coord_model, "coord_model", (3,), coord_model.dtype.type, hw)
    meta_text = format_meta(meta)
    entries = parse_meta(meta_text)
    problems = label_problems(label, hw)
    if not problems and validate:
        problems = [f"{kind}: {what}" for kind, what in consistency_problems(mask, entries, label, bbox_tol)]
    if problems:
        raise ValueError(f"{prefix}: refusing to write an inconsistent frame: " + "; ".join(problems))
    label_bytes = pickle.dumps(_canonical_label(label), protocol=PICKLE_PROTOCOL)
    try:
        safe_loads(label_bytes)
    except UnsafePickleError as err:
        raise ValueError(f"label: holds objects the restricted unpickler refuses ({err})") from None

    frame = NocsFrame(prefix)
    items = [
        (frame.color_path, _encode_png(np.ascontiguousarray(color_rgb[..., ::-1]))),
        (frame.depth_path, _encode_png(depth_mm)),
        (frame.mask_path, _encode_png(mask)),
    ]
    if coord_model is not None:
        items.append((frame.coord_path, _encode_png(encode_coord(coord_model))))
    items += [(frame.meta_path, meta_text.encode("utf-8")), (frame.label_path, label_bytes)]

    frame.label_path.unlink(missing_ok=True)  # incomplete from here until the new label lands
    if coord_model is None:
        frame.coord_path.unlink(missing_ok=True)
    atomic_write_files(items)
    return frame


def write_split_list(root: str | Path, split: str, frames: Iterable[str | NocsFrame]) -> Path:
    """Write ``ROOT/Real/{split}_list.txt`` atomically, one frame per line, in the given order.

    Args:
        root: dataset root.
        split: ``'train'`` or ``'test'``.
        frames: names relative to ``ROOT/Real`` (``train/scene_1/0000``) or frames (their ``name``, or their
            prefix relative to ``ROOT/Real``).

    Returns:
        The list's path.
    """
    _check_split(split)
    real_dir = Path(root) / SUBSET_DIR
    lines = []
    for item in frames:
        if isinstance(item, NocsFrame):
            name = item.name
            if not name:
                try:
                    name = item.prefix.relative_to(real_dir).as_posix()
                except ValueError:
                    raise ValueError(f"frame {item.prefix} is not under {real_dir}") from None
        else:
            name = str(item)
        lines.append("/".join(_relative_parts(name, "frames")) + "\n")
    return atomic_write_bytes(real_dir / f"{split}_list.txt", "".join(lines).encode("utf-8"))


def write_dataset_card(root: str | Path, card: Mapping[str, Any]) -> Path:
    """Write ``ROOT/dataset_card.json`` atomically (sorted keys, 2-space indent: deterministic)."""
    return atomic_write_json(Path(root) / DATASET_CARD, card, indent=2, sort_keys=True)
