"""Writing the BOP layout (:mod:`.paths`): models, ``models_info.json``, ``camera.json``, images, masks, the
per-scene JSON files and ``test_targets_bop19.json``.

Every file appears atomically (:mod:`fsnet.utils.atomic`) and its bytes are a function of the arguments only
(fixed PNG compression, JSON with a fixed layout), so the same data give the same files. The conventions are
those of bop_toolkit (``docs/data_formats.md``): rotations row-major, translations and models in millimetres,
boxes ``[x, y, w, h]`` with ``w = x_max - x_min`` over the pixel indices (``[-1, -1, -1, -1]`` when
nothing is visible), masks 255 inside and 0 outside, depth PNG values times ``depth_scale`` = millimetres.

Within a scene, :func:`write_scene_annotations` writes ``scene_gt_info.json`` last: a writer that adds the
images of a scene one by one (as ``fsnet-synth`` does) can treat an image as complete once its id is listed
there.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsnet.formats.bop.layout import NO_BOX, bbox_xywh
from fsnet.formats.bop.models_info import ModelInfo, json_floats
from fsnet.formats.bop.paths import (
    CAMERA_FILE,
    DEPTH_DIR,
    MASK_DIR,
    MASK_VISIB_DIR,
    MODELS_DIR,
    MODELS_INFO_FILE,
    RGB_DIR,
    SCENE_CAMERA_FILE,
    SCENE_GT_FILE,
    SCENE_GT_INFO_FILE,
    TEST_TARGETS_FILE,
    check_id,
    image_path,
    mask_path,
    model_path,
)
from fsnet.formats.bop.ply import ply_bytes
from fsnet.formats.images import encode_png
from fsnet.utils.atomic import atomic_write_bytes, atomic_write_files

MASK_INSIDE = 255
"""Mask value of the pixels of an instance (0 elsewhere)."""
DEFAULT_MIN_VISIB_FRACT = 0.1
"""BOP19's estimation targets: instances with at least this visible fraction of their silhouette."""

SCENE_CAMERA_KEYS = frozenset({"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"})
SCENE_GT_KEYS = frozenset({"cam_R_m2c", "cam_t_m2c", "obj_id"})
SCENE_GT_INFO_KEYS = frozenset({"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib",
                                "visib_fract"})


# --------------------------------------------------------------------------------------------- models


def write_model(root: str | Path, obj_id: int, vertices_mm: np.ndarray, faces: np.ndarray,
                normals: np.ndarray | None = None) -> Path:
    """Write ``ROOT/models/obj_OOOOOO.ply`` (binary PLY, millimetres; see :mod:`.ply`)."""
    path = model_path(root, obj_id)
    return atomic_write_bytes(path, ply_bytes(vertices_mm, faces, normals, comment=f"obj_id {obj_id}"))


def write_models_info(root: str | Path, infos: Mapping[int, ModelInfo]) -> Path:
    """Write ``ROOT/models/models_info.json``: object ids (as strings, ascending) -> :class:`ModelInfo`."""
    entries = {check_id(k, "obj_id"): v.to_json() for k, v in infos.items()}
    return atomic_write_bytes(Path(root) / MODELS_DIR / MODELS_INFO_FILE, _json_by_id(entries))


def write_camera(root: str | Path, fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                 depth_scale: float) -> Path:
    """Write ``ROOT/camera.json`` (pixels; ``depth_scale``: millimetres per depth PNG unit)."""
    if not (isinstance(width, int | np.integer) and isinstance(height, int | np.integer) and width > 0
            and height > 0):
        raise ValueError(f"camera: expected positive integer width and height, got {width}x{height}")
    values = json_floats([fx, fy, cx, cy, depth_scale], (5,), "camera intrinsics and depth_scale")
    if values[0] <= 0 or values[1] <= 0 or values[4] <= 0:
        raise ValueError(f"camera: fx, fy and depth_scale must be > 0, got {values}")
    data = dict(zip(("fx", "fy", "cx", "cy", "depth_scale"), values, strict=True))
    data.update(width=int(width), height=int(height))
    text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    return atomic_write_bytes(Path(root) / CAMERA_FILE, text.encode("utf-8"))


# --------------------------------------------------------------------------------------------- images


def depth_to_png_units(depth_mm: np.ndarray, depth_scale: float) -> np.ndarray:
    """(H, W) depth in millimetres (0 = missing) -> the uint16 values of the depth PNG (``x depth_scale`` =
    mm), rounded; ValueError when a value does not fit into 16 bits."""
    if not depth_scale > 0:
        raise ValueError(f"depth_scale: expected > 0, got {depth_scale}")
    d = np.asarray(depth_mm, dtype=np.float64)
    units = np.rint(d if depth_scale == 1.0 else d / depth_scale)
    if units.size and (units.min() < 0 or units.max() > 65535 or not np.all(np.isfinite(units))):
        raise ValueError(f"depth: {units.max():.0f} units of {depth_scale} mm do not fit into a uint16 PNG; "
                         f"use a larger depth_scale")
    return units.astype(np.uint16)


@dataclass(frozen=True)
class GroundTruthInfo:
    """One entry of ``scene_gt_info.json``.

    Attributes:
        bbox_obj: box of the whole silhouette, including any part outside the image.
        bbox_visib: box of the visible part.
        px_count_all: silhouette pixels inside the image.
        px_count_valid: of those, pixels with a depth measurement.
        px_count_visib: visible pixels.
        visib_fract: ``px_count_visib / px_count_all`` (0 when the silhouette misses the image).
    """

    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float

    @classmethod
    def from_masks(cls, silhouette: np.ndarray, visible: np.ndarray, depth: np.ndarray,
                   bbox_obj: tuple[int, int, int, int] | None = None) -> GroundTruthInfo:
        """From boolean (H, W) masks of the silhouette and its visible part and the (H, W) depth image.

        ``bbox_obj`` defaults to the box of ``silhouette`` (pass the box of an uncropped silhouette when the
        object reaches beyond the image). As in bop_toolkit both boxes are :data:`NO_BOX` when nothing is
        visible.
        """
        sil, vis = np.asarray(silhouette, dtype=bool), np.asarray(visible, dtype=bool)
        if sil.shape != vis.shape or sil.shape != np.shape(depth):
            raise ValueError(f"silhouette, visible and depth: expected one (H, W) shape, got {sil.shape}, "
                             f"{vis.shape} and {np.shape(depth)}")
        n_all, n_vis = int(sil.sum()), int(vis.sum())
        n_valid = int((np.asarray(depth)[sil] > 0).sum())
        if n_vis == 0:
            return cls(NO_BOX, NO_BOX, n_all, n_valid, 0, 0.0)
        box = bbox_xywh(sil) if bbox_obj is None else tuple(int(b) for b in bbox_obj)
        return cls(box, bbox_xywh(vis), n_all, n_valid, n_vis, n_vis / n_all if n_all else 0.0)

    def to_json(self) -> dict[str, Any]:
        return {"bbox_obj": [int(b) for b in self.bbox_obj], "bbox_visib": [int(b) for b in self.bbox_visib],
                "px_count_all": int(self.px_count_all), "px_count_valid": int(self.px_count_valid),
                "px_count_visib": int(self.px_count_visib), "visib_fract": float(self.visib_fract)}


def gt_entry(obj_id: int, R: np.ndarray, t_mm: np.ndarray) -> dict[str, Any]:
    """One entry of ``scene_gt.json``: model -> camera rotation (3, 3), translation (3,) millimetres."""
    return {"cam_R_m2c": json_floats(R, (3, 3), "cam_R_m2c"), "cam_t_m2c": json_floats(t_mm, (3,), "cam_t_m2c"),
            "obj_id": check_id(obj_id, "obj_id")}


def camera_entry(K: np.ndarray, depth_scale: float, R_w2c: np.ndarray | None = None,
                 t_w2c_mm: np.ndarray | None = None) -> dict[str, Any]:
    """One entry of ``scene_camera.json``: intrinsics (3, 3), depth scale and optionally the world ->
    camera pose (world = the scene's table frame; translation in millimetres)."""
    out: dict[str, Any] = {"cam_K": json_floats(K, (3, 3), "cam_K"),
                           "depth_scale": json_floats([depth_scale], (1,), "depth_scale")[0]}
    if (R_w2c is None) != (t_w2c_mm is None):
        raise ValueError("camera_entry: give both R_w2c and t_w2c_mm or neither")
    if R_w2c is not None:
        out["cam_R_w2c"] = json_floats(R_w2c, (3, 3), "cam_R_w2c")
        out["cam_t_w2c"] = json_floats(t_w2c_mm, (3,), "cam_t_w2c")
    return out


def _check_image(arr: Any, name: str, tail: tuple[int, ...], dtype: type, hw: tuple[int, int] | None) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim != 2 + len(tail) or arr.shape[2:] != tail or arr.dtype != dtype or 0 in arr.shape:
        want = "(H, W" + "".join(f", {d}" for d in tail) + ")"
        raise ValueError(f"{name}: expected a non-empty {want} {np.dtype(dtype).name} array, got {arr.dtype} "
                         f"{arr.shape}")
    if hw is not None and arr.shape[:2] != hw:
        raise ValueError(f"{name}: expected size (H, W) = {hw} like rgb, got {arr.shape[:2]}")
    return arr


def write_image(scene: str | Path, im_id: int, rgb: np.ndarray, depth: np.ndarray,
                masks_visib: Sequence[np.ndarray], masks: Sequence[np.ndarray] | None = None) -> list[Path]:
    """Write one image of a scene: ``rgb/``, ``depth/``, ``mask_visib/`` (and ``mask/``) PNGs.

    Args:
        scene: the scene folder (:func:`.paths.scene_dir`).
        im_id: image id.
        rgb: (H, W, 3) uint8 RGB.
        depth: (H, W) uint16 depth PNG values (see :func:`depth_to_png_units`).
        masks_visib: per ground-truth instance of the image, in ``scene_gt`` order: (H, W) bool visible part.
        masks: the same for the whole silhouettes (``mask/``), or None to write none.

    Returns:
        The written paths (colour, depth, then the masks).
    """
    rgb = _check_image(rgb, "rgb", (3,), np.uint8, None)
    hw = rgb.shape[:2]
    depth = _check_image(depth, "depth", (), np.uint16, hw)
    items = [(image_path(scene, RGB_DIR, im_id), encode_png(np.ascontiguousarray(rgb[..., ::-1]))),
             (image_path(scene, DEPTH_DIR, im_id), encode_png(depth))]
    groups = [(MASK_VISIB_DIR, masks_visib)] + ([(MASK_DIR, masks)] if masks is not None else [])
    if masks is not None and len(masks) != len(masks_visib):
        raise ValueError(f"masks: expected one per instance like masks_visib ({len(masks_visib)}), got "
                         f"{len(masks)}")
    for kind, group in groups:
        for k, m in enumerate(group):
            m = _check_image(np.asarray(m), f"{kind}[{k}]", (), np.bool_, hw)
            items.append((mask_path(scene, kind, im_id, k), encode_png(m.astype(np.uint8) * MASK_INSIDE)))
    return atomic_write_files(items)


# --------------------------------------------------------------------------------------------- JSON files


def _json_by_id(entries: Mapping[int, Any]) -> bytes:
    """A JSON object keyed by ids as strings in ascending order, one id per line (like bop_toolkit)."""
    lines = [f'  "{k}": {json.dumps(entries[k], sort_keys=True, allow_nan=False)}' for k in sorted(entries)]
    return ("{\n" + ",\n".join(lines) + "\n}\n").encode("utf-8") if lines else b"{}\n"


def _check_entries(entries: Any, keys: frozenset[str], required: frozenset[str], where: str) -> None:
    for e in entries:
        if not isinstance(e, Mapping) or not required <= set(e) or not set(e) <= keys:
            got = sorted(e) if isinstance(e, Mapping) else type(e).__name__
            raise ValueError(f"{where}: expected an object with keys {sorted(required)} (optional "
                             f"{sorted(keys - required)}), got {got}")


def write_scene_annotations(scene: str | Path, cameras: Mapping[int, Mapping[str, Any]],
                            gts: Mapping[int, Sequence[Mapping[str, Any]]],
                            infos: Mapping[int, Sequence[Mapping[str, Any]]]) -> list[Path]:
    """Write ``scene_camera.json``, ``scene_gt.json`` and, last, ``scene_gt_info.json`` of a scene.

    Args:
        scene: the scene folder.
        cameras: image id -> :func:`camera_entry`.
        gts: image id -> list of :func:`gt_entry`, one per ground-truth instance.
        infos: image id -> list of ``GroundTruthInfo.to_json()``, aligned with ``gts`` by index.

    Returns:
        The three paths.

    Raises:
        ValueError: the three mappings do not cover the same image ids, an image's gt and info lists
            differ in length, or an entry lacks keys (nothing is written then).
    """
    ids = set(cameras)
    if set(gts) != ids or set(infos) != ids:
        raise ValueError(f"{scene}: scene_camera, scene_gt and scene_gt_info must list the same image ids, "
                         f"got {sorted(ids)}, {sorted(gts)} and {sorted(infos)}")
    for im_id in sorted(ids):
        check_id(im_id, "im_id")
        where = f"{scene} image {im_id}"
        if len(gts[im_id]) != len(infos[im_id]):
            raise ValueError(f"{where}: {len(gts[im_id])} scene_gt entries but {len(infos[im_id])} "
                             f"scene_gt_info entries (they align by index)")
        _check_entries([cameras[im_id]], SCENE_CAMERA_KEYS, frozenset({"cam_K", "depth_scale"}), where)
        _check_entries(gts[im_id], SCENE_GT_KEYS, SCENE_GT_KEYS, where)
        _check_entries(infos[im_id], SCENE_GT_INFO_KEYS, SCENE_GT_INFO_KEYS, where)
    scene = Path(scene)
    return atomic_write_files([
        (scene / SCENE_CAMERA_FILE, _json_by_id({k: dict(v) for k, v in cameras.items()})),
        (scene / SCENE_GT_FILE, _json_by_id({k: [dict(e) for e in v] for k, v in gts.items()})),
        (scene / SCENE_GT_INFO_FILE, _json_by_id({k: [dict(e) for e in v] for k, v in infos.items()})),
    ])


def image_targets(scene_id: int, im_id: int, gts: Sequence[Mapping[str, Any]],
                  infos: Sequence[Mapping[str, Any]],
                  min_visib_fract: float = DEFAULT_MIN_VISIB_FRACT) -> list[dict[str, int]]:
    """The ``test_targets_bop19.json`` entries of one image: per object id (ascending), the number of its
    instances with ``visib_fract >= min_visib_fract``; objects with none are left out."""
    counts: dict[int, int] = {}
    for gt, info in zip(gts, infos, strict=True):
        if float(info["visib_fract"]) >= min_visib_fract:
            counts[int(gt["obj_id"])] = counts.get(int(gt["obj_id"]), 0) + 1
    return [{"im_id": int(im_id), "inst_count": n, "obj_id": obj, "scene_id": int(scene_id)}
            for obj, n in sorted(counts.items())]


def write_test_targets(root: str | Path, targets: Iterable[Mapping[str, int]]) -> Path:
    """Write ``ROOT/test_targets_bop19.json``: a list of ``{scene_id, im_id, obj_id, inst_count}``, one per
    line, in the given order."""
    lines = []
    for t in targets:
        if set(t) != {"scene_id", "im_id", "obj_id", "inst_count"}:
            raise ValueError(f"test target: expected keys im_id, inst_count, obj_id, scene_id, got {sorted(t)}")
        lines.append("  " + json.dumps({k: int(t[k]) for k in sorted(t)}))
    text = "[\n" + ",\n".join(lines) + "\n]\n" if lines else "[]\n"
    return atomic_write_bytes(Path(root) / TEST_TARGETS_FILE, text.encode("utf-8"))
