"""Where each file of the BOP layout lives (LINEMOD / LM-O as distributed by the BOP benchmark)::

    ROOT/camera.json                                  cx, cy, fx, fy, height, width, depth_scale
    ROOT/models/obj_OOOOOO.ply                        object models, millimetres
    ROOT/models/models_info.json                      diameter, extents, symmetries per object id
    ROOT/<split>/<scene SSSSSS>/rgb/IIIIII.png        colour (.jpg in some data sets)
    ROOT/<split>/<scene SSSSSS>/depth/IIIIII.png      uint16; x depth_scale = millimetres
    ROOT/<split>/<scene SSSSSS>/mask/IIIIII_GGGGGG.png        silhouette of ground-truth instance GGGGGG
    ROOT/<split>/<scene SSSSSS>/mask_visib/IIIIII_GGGGGG.png  its visible part (255 inside, 0 outside)
    ROOT/<split>/<scene SSSSSS>/scene_camera.json     per image id: cam_K, depth_scale (+ cam_R_w2c, cam_t_w2c)
    ROOT/<split>/<scene SSSSSS>/scene_gt.json         per image id: list of obj_id, cam_R_m2c, cam_t_m2c (mm)
    ROOT/<split>/<scene SSSSSS>/scene_gt_info.json    per image id: list of boxes and pixel counts
    ROOT/test_targets_bop19.json                      list of scene_id, im_id, obj_id, inst_count

Ids are zero-padded to six digits in names and plain integers (object and image ids as strings) in JSON
keys; see ``docs/data_formats.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

CAMERA_FILE = "camera.json"
MODELS_DIR = "models"
MODELS_INFO_FILE = "models_info.json"
TEST_TARGETS_FILE = "test_targets_bop19.json"
SCENE_CAMERA_FILE = "scene_camera.json"
SCENE_GT_FILE = "scene_gt.json"
SCENE_GT_INFO_FILE = "scene_gt_info.json"
RGB_DIR, DEPTH_DIR, MASK_DIR, MASK_VISIB_DIR = "rgb", "depth", "mask", "mask_visib"
IMAGE_DIRS: tuple[str, ...] = (RGB_DIR, DEPTH_DIR, MASK_DIR, MASK_VISIB_DIR)


def check_id(value: int, name: str) -> int:
    """``value`` as an int when it is an integer in [0, 999999] (six digits), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value <= 999999:
        raise ValueError(f"{name}: expected an integer in [0, 999999], got {value!r}")
    return int(value)


def model_name(obj_id: int) -> str:
    """``obj_000001`` for object id 1 (the model file's stem; also the per-object key of metrics)."""
    return f"obj_{check_id(obj_id, 'obj_id'):06d}"


def model_path(root: str | Path, obj_id: int) -> Path:
    """``ROOT/models/obj_OOOOOO.ply``."""
    return Path(root) / MODELS_DIR / f"{model_name(obj_id)}.ply"


def scene_dir(root: str | Path, split: str, scene_id: int) -> Path:
    """``ROOT/<split>/<scene_id:06d>``."""
    if not split or "/" in split or split.startswith("."):
        raise ValueError(f"split: expected a folder name such as 'test', got {split!r}")
    return Path(root) / split / f"{check_id(scene_id, 'scene_id'):06d}"


def image_path(scene: str | Path, kind: str, im_id: int, suffix: str = ".png") -> Path:
    """``<scene>/<kind>/IIIIII<suffix>`` for ``kind`` ``rgb`` or ``depth``."""
    if kind not in (RGB_DIR, DEPTH_DIR):
        raise ValueError(f"kind: expected {RGB_DIR!r} or {DEPTH_DIR!r}, got {kind!r}")
    return Path(scene) / kind / f"{check_id(im_id, 'im_id'):06d}{suffix}"


def mask_path(scene: str | Path, kind: str, im_id: int, gt_index: int) -> Path:
    """``<scene>/<kind>/IIIIII_GGGGGG.png`` for ``kind`` ``mask`` or ``mask_visib``."""
    if kind not in (MASK_DIR, MASK_VISIB_DIR):
        raise ValueError(f"kind: expected {MASK_DIR!r} or {MASK_VISIB_DIR!r}, got {kind!r}")
    return Path(scene) / kind / f"{check_id(im_id, 'im_id'):06d}_{check_id(gt_index, 'gt_index'):06d}.png"
