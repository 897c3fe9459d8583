"""The BOP folder layout (LINEMOD, LM-O and every BOP data set; :mod:`.paths` names the files) and its reader.

:class:`BopLayout` opens a root; :class:`BopScene` is one ``ROOT/<split>/<scene>`` folder with its three JSON
files; :class:`BopImage` one image of a scene with its camera and ground truth. Values are returned as the
files hold them (millimetres, the depth PNG's raw units together with ``depth_scale``); the data pipeline
converts with :data:`BOP_UNIT_M`. Boxes are BOP's ``[x, y, w, h]`` with ``w = x_max - x_min`` over pixel
indices (bop_toolkit's ``calc_2d_bbox``); :func:`bop_box_to_yxyx` turns one into fsnet's
``[y1, x1, y2, x2]`` with exclusive ends.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from fsnet.constants import MASK_BACKGROUND
from fsnet.formats.bop.models_info import ModelInfo, read_models_info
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
    image_path,
    mask_path,
    model_name,
)
from fsnet.formats.bop.ply import read_ply
from fsnet.formats.images import decode_color, decode_depth, decode_mask, load_png, read_png

BOP_UNIT_M = 0.001
"""Metres per BOP length unit: models, translations and ``depth x depth_scale`` are millimetres."""
MODELS_EVAL_DIR = "models_eval"
"""Optional folder of the models the evaluation uses (uniformly resampled), preferred for ADD(-S)."""
RGB_SUFFIXES: tuple[str, ...] = (".png", ".jpg")
"""Colour images are PNG in LM / LM-O, JPEG in some other BOP data sets."""
CAMERA_KEYS: tuple[str, ...] = ("fx", "fy", "cx", "cy", "width", "height", "depth_scale")


def _load_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file missing")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None


def _numbers(value: Any, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value):
        raise ValueError(f"{where}: expected a list of {n} finite numbers, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def _int(value: Any, where: str, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{where}: expected an integer >= {low}, got {value!r}")
    return value


def _by_image_id(data: Any, path: Path) -> dict[int, Any]:
    """A scene JSON object keyed by image ids as strings -> {int id: value}, in ascending id order."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: expected an object keyed by image id, got {type(data).__name__}")
    out = {}
    for key, value in data.items():
        if not (isinstance(key, str) and key.isdigit()):
            raise ValueError(f"{path}: key {key!r}: expected an image id (an integer as a string, e.g. \"3\")")
        out[int(key)] = value
    return dict(sorted(out.items()))


NO_BOX: tuple[int, int, int, int] = (-1, -1, -1, -1)
"""``bbox_obj`` / ``bbox_visib`` of an instance with no visible pixel."""


def bbox_xywh(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> tuple[int, int, int, int]:
    """BOP box ``[x, y, w, h]`` of a boolean (H, W) mask: ``w = x_max - x_min`` (bop_toolkit's
    ``calc_2d_bbox`` over the pixel indices), shifted by ``offset`` = (x, y); :data:`NO_BOX` when empty."""
    ys, xs = np.nonzero(np.asarray(mask))
    if not len(xs):
        return NO_BOX
    x0, y0 = int(xs.min()) + int(offset[0]), int(ys.min()) + int(offset[1])
    return (x0, y0, int(xs.max()) - int(xs.min()), int(ys.max()) - int(ys.min()))


def bop_box_to_yxyx(box: tuple[int, int, int, int] | None) -> tuple[int, int, int, int] | None:
    """BOP ``[x, y, w, h]`` (``w = x_max - x_min``, pixel indices) -> ``[y1, x1, y2, x2]`` with exclusive ends;
    None for None or BOP's "not visible" box (``w`` or ``h`` negative)."""
    if box is None:
        return None
    x, y, w, h = (int(v) for v in box)
    if w < 0 or h < 0:
        return None
    return (y, x, y + h + 1, x + w + 1)


@dataclass(frozen=True)
class BopGroundTruth:
    """One ground-truth instance of an image (``scene_gt`` entry with its aligned ``scene_gt_info`` entry).

    Attributes:
        index: its position in the image's list (the ``GGGGGG`` of its mask files).
        obj_id: object id.
        R: (3, 3) float64 model -> camera rotation.
        t: (3,) float64 translation, millimetres.
        bbox_obj, bbox_visib: ``[x, y, w, h]`` of the whole silhouette and of its visible part
            (``[-1, -1, -1, -1]`` when nothing is visible).
        px_count_visib: visible pixels.
        visib_fract: visible fraction of the silhouette.
    """

    index: int
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_visib: int
    visib_fract: float

    @property
    def box(self) -> tuple[int, int, int, int] | None:
        """The visible part's box as ``[y1, x1, y2, x2]`` (exclusive ends), None when nothing is visible."""
        return bop_box_to_yxyx(self.bbox_visib)


def parse_ground_truth(gt: Any, info: Any, index: int, where_gt: str, where_info: str) -> BopGroundTruth:
    """One instance from its ``scene_gt`` and ``scene_gt_info`` entries; errors name the file (``where_gt`` or
    ``where_info``: file, image and instance) and the field."""
    if not isinstance(gt, Mapping):
        raise ValueError(f"{where_gt}: expected an object, got {type(gt).__name__}")
    if not isinstance(info, Mapping):
        raise ValueError(f"{where_info}: expected an object, got {type(info).__name__}")
    for key in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
        if key not in gt:
            raise ValueError(f"{where_gt}: lacks field {key!r}")
    for key in ("bbox_obj", "bbox_visib", "px_count_visib", "visib_fract"):
        if key not in info:
            raise ValueError(f"{where_info}: lacks field {key!r}")
    R = _numbers(gt["cam_R_m2c"], 9, f"{where_gt}: field 'cam_R_m2c'").reshape(3, 3)
    t = _numbers(gt["cam_t_m2c"], 3, f"{where_gt}: field 'cam_t_m2c'")
    obj_id = _int(gt["obj_id"], f"{where_gt}: field 'obj_id'", low=1)
    boxes = []
    for key in ("bbox_obj", "bbox_visib"):
        values = _numbers(info[key], 4, f"{where_info}: field {key!r}")
        if not np.all(values == np.round(values)):
            raise ValueError(f"{where_info}: field {key!r}: expected integer pixels, got {values.tolist()}")
        boxes.append(tuple(int(v) for v in values))
    px = _int(info["px_count_visib"], f"{where_info}: field 'px_count_visib'")
    fract = info["visib_fract"]
    if isinstance(fract, bool) or not isinstance(fract, (int, float)) or not 0 <= fract <= 1:
        raise ValueError(f"{where_info}: field 'visib_fract': expected a number in [0, 1], got {fract!r}")
    return BopGroundTruth(index, obj_id, R, t, boxes[0], boxes[1], px, float(fract))


def parse_camera(entry: Any, where: str) -> tuple[np.ndarray, float]:
    """``(K (3, 3) float64, depth_scale)`` of a ``scene_camera`` entry."""
    if not isinstance(entry, Mapping) or "cam_K" not in entry or "depth_scale" not in entry:
        raise ValueError(f"{where}: scene_camera entry: expected an object with 'cam_K' and 'depth_scale'")
    K = _numbers(entry["cam_K"], 9, f"{where}: field 'cam_K'").reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0):
        raise ValueError(f"{where}: field 'cam_K': expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0, "
                         f"got {K.reshape(-1).tolist()}")
    scale = entry["depth_scale"]
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
        raise ValueError(f"{where}: field 'depth_scale': expected a positive number, got {scale!r}")
    return K, float(scale)


@dataclass(frozen=True)
class BopImage:
    """One image of a BOP scene.

    Attributes:
        scene: its scene.
        im_id: image id.
        K: (3, 3) float64 intrinsics (pixels).
        depth_scale: depth PNG units -> millimetres.
        gts: the ground-truth instances, in file order (empty for unannotated data).
    """

    scene: BopScene = field(repr=False)
    im_id: int
    K: np.ndarray = field(repr=False)
    depth_scale: float
    gts: tuple[BopGroundTruth, ...] = field(default=(), repr=False)

    @property
    def name(self) -> str:
        """``<split>/<scene SSSSSS>/<image IIIIII>``: the image's name in detections files and logs."""
        return f"{self.scene.name}/{self.im_id:06d}"

    @property
    def color_path(self) -> Path:
        """``rgb/IIIIII.png``, or ``.jpg`` when only that exists."""
        for suffix in RGB_SUFFIXES:
            path = image_path(self.scene.path, RGB_DIR, self.im_id, suffix)
            if path.is_file():
                return path
        return image_path(self.scene.path, RGB_DIR, self.im_id, RGB_SUFFIXES[0])

    @property
    def depth_path(self) -> Path:
        return image_path(self.scene.path, DEPTH_DIR, self.im_id)

    def mask_visib_path(self, gt_index: int) -> Path:
        """``mask_visib/IIIIII_GGGGGG.png``: the visible part of instance ``gt_index``."""
        return mask_path(self.scene.path, MASK_VISIB_DIR, self.im_id, gt_index)

    def mask_path(self, gt_index: int) -> Path:
        """``mask/IIIIII_GGGGGG.png``: the whole silhouette of instance ``gt_index``."""
        return mask_path(self.scene.path, MASK_DIR, self.im_id, gt_index)

    def load_color(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return load_png(self.color_path, decode_color)

    def load_depth(self) -> np.ndarray:
        """(H, W) uint16 depth in PNG units (``x depth_scale`` = millimetres; 0 = no measurement)."""
        return load_png(self.depth_path, decode_depth)

    def load_mask_visib(self, gt_index: int) -> np.ndarray:
        """(H, W) bool visible pixels of instance ``gt_index`` (the PNG is 255 inside, 0 outside)."""
        return load_png(self.mask_visib_path(gt_index), decode_mask) > 0

    def load_instance_mask(self) -> np.ndarray:
        """(H, W) uint8 mask of every instance's visible pixels, valued by the instance's index in ``gts``,
        :data:`fsnet.constants.MASK_BACKGROUND` elsewhere (the form the per-object samples take)."""
        if len(self.gts) >= MASK_BACKGROUND:
            raise ValueError(f"{self.name}: {len(self.gts)} instances do not fit an 8-bit instance mask")
        mask = None
        for gt in self.gts:
            visible = self.load_mask_visib(gt.index)
            if mask is None:
                mask = np.full(visible.shape, MASK_BACKGROUND, dtype=np.uint8)
            elif visible.shape != mask.shape:
                raise ValueError(f"{self.mask_visib_path(gt.index)}: size {visible.shape[::-1]} differs from "
                                 f"{self.mask_visib_path(0)} {mask.shape[::-1]}")
            mask[visible] = gt.index
        if mask is None:
            h, w = read_png(self.depth_path).shape[:2]
            mask = np.full((h, w), MASK_BACKGROUND, dtype=np.uint8)
        return mask


class BopScene:
    """One scene folder ``ROOT/<split>/<scene SSSSSS>``; its JSON files are read on first use.

    Args:
        layout: the dataset.
        split: the split folder's name (``test``, ``train_pbr``, ...).
        scene_id: scene id.
    """

    def __init__(self, layout: BopLayout, split: str, scene_id: int) -> None:
        self.layout, self.split, self.scene_id = layout, split, int(scene_id)
        self.path = layout.root / split / f"{self.scene_id:06d}"

    def __repr__(self) -> str:
        return f"BopScene({str(self.path)!r})"

    @property
    def name(self) -> str:
        """``<split>/<scene SSSSSS>``."""
        return f"{self.split}/{self.scene_id:06d}"

    @cached_property
    def images(self) -> list[BopImage]:
        """The scene's images in id order: those of ``scene_camera.json``, with the ground truth of
        ``scene_gt.json`` and ``scene_gt_info.json`` (both absent: no annotations).

        Raises:
            FileNotFoundError: ``scene_camera.json`` is missing, or one of the two ground-truth files.
            ValueError: a malformed file or entry, ground-truth files that disagree with each other or with
                ``scene_camera.json`` about the images or the instances (the message names the file, the
                image and the field).
        """
        cam_path, gt_path, info_path = (self.path / n for n in (SCENE_CAMERA_FILE, SCENE_GT_FILE,
                                                                  SCENE_GT_INFO_FILE))
        cameras = _by_image_id(_load_json(cam_path), cam_path)
        gts: dict[int, Any] = {}
        infos: dict[int, Any] = {}
        if gt_path.is_file() or info_path.is_file():
            gts = _by_image_id(_load_json(gt_path), gt_path)
            infos = _by_image_id(_load_json(info_path), info_path)
            for path, ids in ((gt_path, gts), (info_path, infos)):
                extra = sorted(set(ids) - set(cameras))
                if extra:
                    raise ValueError(f"{path}: image id(s) {extra[:5]} not in {cam_path.name}")
        images = []
        for im_id, entry in cameras.items():
            K, depth_scale = parse_camera(entry, f"{cam_path}: image {im_id}")
            gt_list, info_list = gts.get(im_id, []), infos.get(im_id, [])
            if not isinstance(gt_list, list) or not isinstance(info_list, list):
                raise ValueError(f"{gt_path}: image {im_id}: expected lists of instances in {gt_path.name} and "
                                 f"{info_path.name}")
            if len(gt_list) != len(info_list):
                raise ValueError(f"{info_path}: image {im_id}: {len(info_list)} entries, but {gt_path.name} lists "
                                 f"{len(gt_list)} instances (the two align by index)")
            instances = tuple(parse_ground_truth(g, i, k, f"{gt_path}: image {im_id}, instance {k}",
                                                 f"{info_path}: image {im_id}, instance {k}")
                              for k, (g, i) in enumerate(zip(gt_list, info_list, strict=True)))
            images.append(BopImage(self, im_id, K, depth_scale, instances))
        return images

    def image(self, im_id: int) -> BopImage:
        """The image with id ``im_id`` (KeyError when the scene has none)."""
        for image in self.images:
            if image.im_id == im_id:
                return image
        raise KeyError(f"{self.path}: no image {im_id}")


@dataclass(frozen=True)
class BopTarget:
    """One entry of ``test_targets_bop19.json``: ``inst_count`` instances of ``obj_id`` to estimate."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


def parse_targets(data: Any, path: Path) -> list[BopTarget]:
    """``test_targets_bop19.json`` content (a list of ``{scene_id, im_id, obj_id, inst_count}``)."""
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of targets, got {type(data).__name__}")
    out = []
    for k, entry in enumerate(data):
        where = f"{path}: target {k}"
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
        missing = [key for key in ("scene_id", "im_id", "obj_id", "inst_count") if key not in entry]
        if missing:
            raise ValueError(f"{where}: missing field(s) {missing}")
        out.append(BopTarget(_int(entry["scene_id"], f"{where}: field 'scene_id'"),
                             _int(entry["im_id"], f"{where}: field 'im_id'"),
                             _int(entry["obj_id"], f"{where}: field 'obj_id'", low=1),
                             _int(entry["inst_count"], f"{where}: field 'inst_count'", low=1)))
    return out


def is_bop_root(root: str | Path) -> bool:
    """Whether a folder looks like a BOP data set (``models/models_info.json`` or ``camera.json``)."""
    root = Path(root)
    return (root / MODELS_DIR / MODELS_INFO_FILE).is_file() or (root / CAMERA_FILE).is_file()


class BopLayout:
    """A data set folder in the BOP layout.

    Args:
        root: the folder holding ``models/``, ``camera.json`` and the split folders.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: dataset root not found (expected a BOP folder holding "
                                    f"{MODELS_DIR}/, {CAMERA_FILE} and split folders such as test/)")
        self._scenes: dict[str, list[BopScene]] = {}
        self._points: dict[int, np.ndarray] = {}

    def __repr__(self) -> str:
        return f"BopLayout({str(self.root)!r})"

    # ------------------------------------------------------------------------------------------ root files
    def camera(self) -> dict[str, float] | None:
        """``camera.json`` (``fx, fy, cx, cy, width, height, depth_scale``), or None when there is none."""
        path = self.root / CAMERA_FILE
        if not path.is_file():
            return None
        data = _load_json(path)
        if not isinstance(data, Mapping):
            raise ValueError(f"{path}: expected an object with {list(CAMERA_KEYS)}")
        out = {}
        for key in CAMERA_KEYS:
            value = data.get(key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"{path}: field {key!r}: expected a positive number, got {value!r}")
            out[key] = float(value)
        return out

    @cached_property
    def models_info(self) -> dict[int, ModelInfo]:
        """``models/models_info.json``: object id -> :class:`ModelInfo` (millimetres)."""
        return read_models_info(self.root / MODELS_DIR / MODELS_INFO_FILE)

    def model_path(self, obj_id: int, evaluation: bool = False) -> Path:
        """``models/obj_OOOOOO.ply``; with ``evaluation`` the ``models_eval/`` copy when there is one."""
        name = f"{model_name(obj_id)}.ply"
        if evaluation and (self.root / MODELS_EVAL_DIR / name).is_file():
            return self.root / MODELS_EVAL_DIR / name
        return self.root / MODELS_DIR / name

    def model_points(self, obj_id: int) -> np.ndarray:
        """(N, 3) float64 vertices (mm) of the model the evaluation uses (``models_eval`` else ``models``;
        read once, then cached)."""
        if obj_id not in self._points:
            self._points[obj_id] = read_ply(self.model_path(obj_id, evaluation=True)).vertices
        return self._points[obj_id].copy()

    def targets(self, path: str | Path | None = None) -> list[BopTarget]:
        """The targets of ``test_targets_bop19.json`` (or of the file ``path``, relative to the root)."""
        path = self.root / (TEST_TARGETS_FILE if path is None else path)
        return parse_targets(_load_json(path), path)

    def has_targets(self) -> bool:
        return (self.root / TEST_TARGETS_FILE).is_file()

    # ------------------------------------------------------------------------------------------ splits
    def splits(self) -> list[str]:
        """Split folders: those holding at least one scene folder (six digits) with ``scene_camera.json``."""
        out = []
        for path in sorted(p for p in self.root.iterdir() if p.is_dir()):
            if path.name in (MODELS_DIR, MODELS_EVAL_DIR) or path.name.startswith("."):
                continue
            if any(s.name.isdigit() and (s / SCENE_CAMERA_FILE).is_file() for s in path.iterdir() if s.is_dir()):
                out.append(path.name)
        return out

    def scenes(self, split: str) -> list[BopScene]:
        """The scenes of a split, in id order.

        Raises:
            ValueError: ``split`` is not a plain folder name.
            FileNotFoundError: no such split folder, or it holds no scene.
        """
        if not split or "/" in split or "\\" in split or split.startswith("."):
            raise ValueError(f"split: expected a folder name such as 'test' or 'train_pbr', got {split!r}")
        if split not in self._scenes:
            path = self.root / split
            if not path.is_dir():
                raise FileNotFoundError(f"{path}: split folder missing (this root has {self.splits() or 'none'})")
            ids = sorted(int(p.name) for p in path.iterdir() if p.is_dir() and p.name.isdigit())
            if not ids:
                raise FileNotFoundError(f"{path}: no scene folders (expected six-digit names such as 000001)")
            self._scenes[split] = [BopScene(self, split, i) for i in ids]
        return self._scenes[split]

    def images(self, split: str) -> list[BopImage]:
        """Every image of a split, scene by scene, in id order."""
        return [image for scene in self.scenes(split) for image in scene.images]

    def scene(self, split: str, scene_id: int) -> BopScene:
        for scene in self.scenes(split):
            if scene.scene_id == scene_id:
                return scene
        raise KeyError(f"{self.root / split}: no scene {scene_id}")
