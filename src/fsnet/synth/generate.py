"""Synthetic RGB-D datasets in the NOCS-REAL layout: frame rendering, labelling and dataset writing.

A dataset mirrors NOCS-REAL: ``Real/{train,test}/scene_K/NNNN_*`` with several viewpoints of one table-top
arrangement per scene (train scenes use the library's train models, test scenes its test models), the
preprocessed ``NNNN_label.pkl`` of every frame, ``Real/{train,test}_list.txt``, the models as
``obj_models/real_{train,test}/*.obj`` and a ``dataset_card.json`` holding the generator config, the
seed and the counts. Everything goes through :mod:`fsnet.formats.nocs`.

Per frame: colour (shaded, random light, random object and table colours), depth (uint16 mm after the
sensor model of :mod:`fsnet.synth.sensor`), the instance mask (ids 1.., 255 background), the NOCS map
(model coordinates + 0.5, interpolated by the renderer), meta and label. Objects with fewer than
``min_visible_px`` visible pixels are not annotated: their pixels are background in the mask and they are
absent from meta and label, like the distractors (clutter of no category). A mug's handle counts as
visible when at least ``handle_min_px`` of its pixels show.

Determinism: a scene is a function of ``(seed, split, scene)`` and a frame of ``(seed, split, scene,
frame)`` only (their own ``numpy`` generators), so the files are byte-identical for any number of
workers and a run can be resumed frame by frame. Frames are written by
:func:`fsnet.formats.nocs.write_frame` (atomic files, label last): a frame is complete iff its label
exists, so an interrupted run never leaves a frame that looks complete but is not.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import shutil
import signal
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from fsnet.constants import CATEGORIES, MASK_BACKGROUND, NOCS_REAL_INTRINSICS, category_id
from fsnet.formats.nocs import (
    DATASET_CARD,
    MODELS_DIR,
    SPLITS,
    SUBSET_DIR,
    NocsFrame,
    frame_name,
    frame_prefix,
    models_dir,
    pose_matrices,
    write_dataset_card,
    write_frame,
    write_split_list,
)
from fsnet.geometry.boxes import box_2d_from_mask
from fsnet.synth.render import Camera, Light, RenderOutput, SceneObject, render
from fsnet.synth.scene import PlacedObject, Scene, SceneConfig, sample_scene, sample_view
from fsnet.synth.sensor import DepthSensorConfig, apply_depth_effects
from fsnet.synth.shape_library import ShapeLibrary, export_obj
from fsnet.utils.atomic import TEMP_GLOB
from fsnet.utils.safe_pickle import safe_load

log = logging.getLogger(__name__)

GENERATOR = "fsnet-synth"
FORMAT_VERSION = 1
"""Bumped whenever the same config would give different files."""
HANDLE_LABEL = 1
"""``face_label`` of mug handle faces in the renderer."""
RUN_KEYS: tuple[str, ...] = ("root", "workers", "overwrite", "resume", "progress")
"""Config keys that control a run but not its content (left out of the dataset card)."""
_HYDRA_KEYS = frozenset({"paths", "hydra", "task_name"})
_SCENE_STREAM, _VIEW_STREAM, _RENDER_STREAM = 1, 2, 3


class DatasetExistsError(FileExistsError):
    """The output folder already holds data and the config does not allow touching it."""


# --------------------------------------------------------------------------------------------- config


def _check_keys(values: Mapping[str, Any], cls: type, where: str) -> None:
    allowed = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclass(frozen=True)
class CameraConfig:
    """Image size and intrinsics (pixels). Intrinsics left None are NOCS-REAL's, scaled to the image size.

    Attributes:
        width, height: image size, pixels.
        fx, fy, cx, cy: pinhole intrinsics (pixel centres at integer coordinates); all four or none.
    """

    width: int = int(NOCS_REAL_INTRINSICS["width"])
    height: int = int(NOCS_REAL_INTRINSICS["height"])
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self) -> None:
        if not (_is_int(self.width) and _is_int(self.height) and self.width >= 8 and self.height >= 8):
            raise ValueError(f"camera: width and height must be integers >= 8, got "
                             f"{self.width}x{self.height}")
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise ValueError(f"camera: give all of fx, fy, cx, cy or none (NOCS-REAL scaled), got "
                             f"fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}")

    def camera(self) -> Camera:
        """The :class:`fsnet.synth.render.Camera`."""
        if self.fx is not None:
            return Camera(float(self.fx), float(self.fy), float(self.cx), float(self.cy), self.width,
                          self.height)
        sx = self.width / NOCS_REAL_INTRINSICS["width"]
        sy = self.height / NOCS_REAL_INTRINSICS["height"]
        # Pixel centres at integer coordinates: scaling maps centre (i + 0.5) s - 0.5.
        k = NOCS_REAL_INTRINSICS
        return Camera(k["fx"] * sx, k["fy"] * sy, (k["cx"] + 0.5) * sx - 0.5, (k["cy"] + 0.5) * sy - 0.5,
                      self.width, self.height)


@dataclass(frozen=True)
class ModelsConfig:
    """Where the object models come from.

    Attributes:
        train_per_category, test_per_category: procedural instances per category and split (used for a
            split whose ``*_dir`` is None).
        train_dir, test_dir: folders of the user's meshes (``<dir>/<category>/*.obj|*.ply``, see
            :meth:`fsnet.synth.shape_library.ShapeLibrary.from_folder`), or None.
    """

    train_per_category: int = 8
    test_per_category: int = 3
    train_dir: str | None = None
    test_dir: str | None = None

    def __post_init__(self) -> None:
        for name in ("train_per_category", "test_per_category"):
            if not _is_int(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"models.{name}: expected an integer >= 0, got {getattr(self, name)!r}")
        for name in ("train_dir", "test_dir"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, str(getattr(self, name)))

    def library(self, categories: Sequence[str], seed: int) -> ShapeLibrary:
        """The models of both splits, restricted to ``categories``."""
        counts = {s: 0 if getattr(self, f"{s}_dir") else getattr(self, f"{s}_per_category") for s in SPLITS}
        models = []
        if sum(counts.values()):
            models += list(ShapeLibrary.generate(categories, counts["train"], counts["test"], seed))
        for split in SPLITS:
            folder = getattr(self, f"{split}_dir")
            if folder:
                models += [m for m in ShapeLibrary.from_folder(folder, split) if m.category in categories]
        return ShapeLibrary(sorted(models, key=lambda m: (SPLITS.index(m.split), category_id(m.category),
                                                          m.name)))


def _sensor_from(values: Mapping[str, Any]) -> DepthSensorConfig:
    _check_keys(values, DepthSensorConfig, "sensor")
    values = dict(values)
    if "blob_radius_px" in values:
        values["blob_radius_px"] = tuple(float(v) for v in values["blob_radius_px"])
    return DepthSensorConfig(**values)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic dataset, plus how to run the generator.

    Attributes:
        root: output folder (the dataset root, holding ``Real/`` and ``obj_models/``).
        train_frames, test_frames: frames per split (>= 0, not both 0).
        frames_per_scene: viewpoints per arrangement (the last scene of a split may have fewer).
        seed: non-negative integer; with the config it determines every byte of the output.
        categories: categories to draw (subset of ``fsnet.constants.CATEGORIES``).
        models: model library settings.
        camera: image size and intrinsics.
        scene: scene and viewpoint sampling.
        effects: apply the depth sensor model (False: clean depth, only quantised to mm).
        sensor: the depth sensor model (each effect has its own switch).
        min_visible_px: objects with fewer visible pixels are not annotated (background in the mask).
        view_tries: viewpoints drawn per frame until one shows an annotated object (else the last is kept).
        handle_min_px: visible handle pixels needed for ``handle_visibility = 1`` of a mug.
        color_noise_std: Gaussian noise added to the colour image, 8-bit levels (0: none).
        smooth_shading: interpolate vertex normals (split at creases) instead of flat facets.
        crease_angle_deg: faces meeting at a larger angle keep separate normals (smooth shading).
        write_coord: write the NOCS maps (``NNNN_coord.png``).
        workers: processes (None: every available core; 1: in this process).
        overwrite: replace an existing dataset written by fsnet-synth.
        resume: complete an interrupted run (same config), skipping complete frames.
        progress: show a tqdm bar (None: only on a terminal).
    """

    root: str
    train_frames: int = 1000
    test_frames: int = 250
    frames_per_scene: int = 20
    seed: int = 0
    categories: tuple[str, ...] = CATEGORIES
    models: ModelsConfig = field(default_factory=ModelsConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    effects: bool = True
    sensor: DepthSensorConfig = field(default_factory=DepthSensorConfig)
    min_visible_px: int = 150
    view_tries: int = 10
    handle_min_px: int = 20
    color_noise_std: float = 0.0
    smooth_shading: bool = True
    crease_angle_deg: float = 40.0
    write_coord: bool = True
    workers: int | None = None
    overwrite: bool = False
    resume: bool = False
    progress: bool | None = None

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        put("root", str(self.root))
        cats = (self.categories,) if isinstance(self.categories, str) else tuple(self.categories)
        put("categories", tuple(str(c) for c in cats))
        for name, cls in (("models", ModelsConfig), ("camera", CameraConfig), ("scene", SceneConfig)):
            value = getattr(self, name)
            if isinstance(value, Mapping):
                _check_keys(value, cls, name)
                put(name, cls(**value))
            elif not isinstance(value, cls):
                raise ValueError(f"{name}: expected a {cls.__name__} or a mapping, got "
                                 f"{type(value).__name__}")
        if isinstance(self.sensor, Mapping):
            put("sensor", _sensor_from(self.sensor))
        elif not isinstance(self.sensor, DepthSensorConfig):
            raise ValueError(f"sensor: expected a DepthSensorConfig or a mapping, got "
                             f"{type(self.sensor).__name__}")
        checks = {
            "root": bool(self.root),
            "train_frames": _is_int(self.train_frames) and self.train_frames >= 0,
            "test_frames": _is_int(self.test_frames) and self.test_frames >= 0
            and self.train_frames + self.test_frames > 0,
            "frames_per_scene": _is_int(self.frames_per_scene) and 1 <= self.frames_per_scene <= 10000,
            "seed": _is_int(self.seed) and self.seed >= 0,
            "categories": bool(self.categories) and len(set(self.categories)) == len(self.categories)
            and all(c in CATEGORIES for c in self.categories),
            "min_visible_px": _is_int(self.min_visible_px) and self.min_visible_px >= 1,
            "view_tries": _is_int(self.view_tries) and self.view_tries >= 1,
            "handle_min_px": _is_int(self.handle_min_px) and self.handle_min_px >= 1,
            "color_noise_std": self.color_noise_std >= 0,
            "crease_angle_deg": 0 <= self.crease_angle_deg <= 180,
            "workers": self.workers is None or (_is_int(self.workers) and self.workers >= 1),
            "resume": not (self.overwrite and self.resume),
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
            raise ValueError(f"SynthConfig: invalid {values} (frame counts and pixel counts are integers "
                             f">= 0 resp. >= 1, not both splits empty; categories a subset of {CATEGORIES}; "
                             f"overwrite and resume exclude each other)")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | SynthConfig) -> SynthConfig:
        """From a (Hydra) mapping such as the composed ``conf/synth.yaml``; Hydra's own keys are ignored."""
        if isinstance(cfg, SynthConfig):
            return cfg
        try:
            from omegaconf import DictConfig, OmegaConf
        except ImportError:  # pragma: no cover - omegaconf is a dependency
            DictConfig = ()  # noqa: N806
        if not isinstance(cfg, Mapping | DictConfig):
            raise ValueError(f"expected a SynthConfig, a mapping or a DictConfig, got {type(cfg).__name__}")
        values: dict[str, Any] = {}
        for key in cfg:
            if key in _HYDRA_KEYS:
                continue
            value = cfg[key]
            if isinstance(cfg, DictConfig) and OmegaConf.is_config(value):
                value = OmegaConf.to_container(value, resolve=True)
            values[str(key)] = value
        _check_keys(values, cls, "synth config")
        if "root" not in values:
            raise ValueError("synth config: 'root' (the output folder) is required")
        return cls(**values)

    def identity(self) -> dict[str, Any]:
        """The content-defining config as plain JSON data (no run keys): stored in the dataset card."""
        data = asdict(self)
        for key in RUN_KEYS:
            data.pop(key)
        return json.loads(json.dumps(data))

    def sensor_config(self) -> DepthSensorConfig:
        """The sensor model in effect (all off when ``effects`` is False)."""
        return self.sensor if self.effects else DepthSensorConfig.none()


# --------------------------------------------------------------------------------------------- seeding


def _split_index(split: str) -> int:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return SPLITS.index(split)


def scene_rng(seed: int, split: str, scene: int) -> np.random.Generator:
    """Generator of one arrangement, from ``(seed, split, scene)`` only."""
    return np.random.default_rng([int(seed), _SCENE_STREAM, _split_index(split), int(scene)])


def frame_rngs(seed: int, split: str, scene: int,
               frame: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(viewpoint, rendering) generators of one frame, from ``(seed, split, scene, frame)`` only."""
    key = [int(seed), _split_index(split), int(scene), int(frame)]
    return (np.random.default_rng([key[0], _VIEW_STREAM, *key[1:]]),
            np.random.default_rng([key[0], _RENDER_STREAM, *key[1:]]))


def scene_plan(n_frames: int, frames_per_scene: int) -> list[tuple[int, int]]:
    """``(scene number, frames in it)`` for a split: scenes numbered from 1, the last one possibly shorter."""
    n_scenes = -(-int(n_frames) // int(frames_per_scene))
    return [(s + 1, min(frames_per_scene, n_frames - s * frames_per_scene)) for s in range(n_scenes)]


def frame_tasks(cfg: SynthConfig) -> list[tuple[str, int, int]]:
    """Every frame as ``(split, scene, index)`` in output order (train first)."""
    tasks = []
    for split, n in (("train", cfg.train_frames), ("test", cfg.test_frames)):
        for scene, count in scene_plan(n, cfg.frames_per_scene):
            tasks += [(split, scene, i) for i in range(count)]
    return tasks


def build_scene(cfg: SynthConfig, library: ShapeLibrary, split: str, scene: int) -> Scene:
    """The arrangement of scene ``scene`` of ``split`` (drawn from that split's models)."""
    models = library.split(split)
    if not models:
        raise ValueError(f"the model library has no {split} models, but {split} frames were requested")
    return sample_scene(models, scene_rng(cfg.seed, split, scene), cfg.scene)


# --------------------------------------------------------------------------------------------- rendering


@dataclass(frozen=True, eq=False)
class _Part:
    """One part of a model, unindexed (3 vertices per face) so creases keep their own normals."""

    part: int
    vertices: np.ndarray  # (3F, 3) model coordinates
    faces: np.ndarray  # (F, 3)
    normals: np.ndarray | None  # (3F, 3) or None (flat shading)
    labels: np.ndarray  # (F,) int32, HANDLE_LABEL on handle faces


def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    owner = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(len(owner), dtype=np.int64) - (np.cumsum(counts) - counts)[owner]
    return owner, local


def crease_normals(vertices: np.ndarray, faces: np.ndarray, angle_deg: float) -> np.ndarray:
    """Per-corner normals: the area-weighted mean of the normals of faces around the corner's vertex that
    lie within ``angle_deg`` of the corner's own face (so sharp edges stay sharp).

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int vertex indices.
        angle_deg: crease angle, degrees.

    Returns:
        (F, 3, 3) float64 unit normals of every face corner (zero for degenerate faces).
    """
    v = np.asarray(vertices, dtype=np.float64)[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # length = twice the area
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    unit = np.divide(fn, length, out=np.zeros_like(fn), where=length > 0)
    vc = np.asarray(faces, dtype=np.int64).reshape(-1)
    fc = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(vc, kind="stable")
    sv = vc[order]
    start = np.searchsorted(sv, sv, side="left")
    size = np.searchsorted(sv, sv, side="right") - start
    # Every (corner, corner sharing its vertex) pair.
    owner_pos, local = _expand(size)
    owner, partner = order[owner_pos], order[start[owner_pos] + local]
    close = np.einsum("ij,ij->i", unit[fc[owner]], unit[fc[partner]]) >= np.cos(np.deg2rad(angle_deg)) - 1e-9
    acc = np.zeros((len(vc), 3))
    np.add.at(acc, owner[close], fn[fc[partner[close]]])
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0).reshape(-1, 3, 3)


def model_parts(obj: PlacedObject, smooth: bool, crease_angle_deg: float) -> list[_Part]:
    """The render parts of an object's mesh (one per part index, in order)."""
    verts = np.asarray(obj.mesh.vertices, dtype=np.float64)
    faces = np.asarray(obj.mesh.faces, dtype=np.int64)
    corners = verts[faces]  # (F, 3, 3)
    normals = crease_normals(verts, faces, crease_angle_deg) if smooth else None
    handle = np.zeros(len(faces), dtype=np.int32)
    if "handle" in obj.part_names:
        handle[obj.face_parts == obj.part_names.index("handle")] = HANDLE_LABEL
    parts = []
    for k in range(len(obj.part_names)):
        sel = np.flatnonzero(obj.face_parts == k)
        if not len(sel):
            continue
        parts.append(_Part(k, corners[sel].reshape(-1, 3), np.arange(3 * len(sel)).reshape(-1, 3),
                           None if normals is None else normals[sel].reshape(-1, 3), handle[sel]))
    return parts


@dataclass(frozen=True, eq=False)
class SynthFrame:
    """One rendered and labelled frame, ready for :func:`fsnet.formats.nocs.write_frame`.

    Attributes:
        color_rgb: (H, W, 3) uint8.
        depth_mm: (H, W) uint16 millimetres (0 = missing).
        mask: (H, W) uint8 instance ids of annotated visible objects, 255 elsewhere.
        coord_model: (H, W, 3) float32 model coordinates at annotated pixels, NaN elsewhere.
        meta: ``(instance_id, class_id, model_name)`` of the annotated objects.
        label: the label dict (all keys of :data:`fsnet.formats.nocs.LABEL_KEYS`).
        table_to_camera: (4, 4) float64 extrinsics of the view.
        rendered: the raw render (depth in metres, all instances including distractors).
        visible_px: instance id -> visible pixel count of every annotated object of the scene.
    """

    color_rgb: np.ndarray
    depth_mm: np.ndarray
    mask: np.ndarray
    coord_model: np.ndarray
    meta: list[tuple[int, int, str]]
    label: dict[str, Any]
    table_to_camera: np.ndarray
    rendered: RenderOutput
    visible_px: dict[int, int]


def _empty_label() -> dict[str, Any]:
    return {"class_ids": np.zeros(0, np.int64), "instance_ids": np.zeros(0, np.int64),
            "bboxes": np.zeros((0, 4), np.int64), "scales": np.zeros(0, np.float32),
            "rotations": np.zeros((0, 3, 3), np.float32), "translations": np.zeros((0, 3), np.float32),
            "size": np.zeros((0, 3), np.float32), "poses": np.zeros((0, 4, 4), np.float32),
            "handle_visibility": np.zeros(0, np.int64), "model_list": []}


def render_frame(cfg: SynthConfig, scene: Scene, table_to_camera: np.ndarray, rng: np.random.Generator,
                 parts_cache: dict[str, list[_Part]] | None = None) -> SynthFrame:
    """Render, simulate the sensor and label one view of a scene.

    Args:
        cfg: supplies the camera, sensor model, visibility thresholds and shading settings.
        scene: the arrangement.
        table_to_camera: (4, 4) extrinsics (e.g. from :func:`fsnet.synth.scene.sample_view`).
        rng: source of the light, sensor noise and colour noise.
        parts_cache: optional model name -> render parts cache (annotated models only).

    Returns:
        The frame.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
    T = np.asarray(table_to_camera, dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"table_to_camera: expected a (4, 4) rigid transform, got shape {T.shape}")
    camera = cfg.camera.camera()
    light_rng, sensor_rng, noise_rng = (np.random.default_rng(s) for s in
                                        rng.integers(0, 2**63 - 1, size=3, dtype=np.int64))
    objects = []
    for obj in scene.all_objects:
        key = obj.name
        if parts_cache is not None and not obj.is_distractor and key in parts_cache:
            parts = parts_cache[key]
        else:
            parts = model_parts(obj, cfg.smooth_shading, cfg.crease_angle_deg)
            if parts_cache is not None and not obj.is_distractor:
                parts_cache[key] = parts
        pose = T @ obj.pose
        for part in parts:
            objects.append(SceneObject(vertices=part.vertices, faces=part.faces, instance_id=obj.instance_id,
                                       pose=pose, attributes=part.vertices,
                                       color=tuple(obj.part_colors[part.part]), face_labels=part.labels,
                                       vertex_normals=part.normals))
    out = render(objects, camera, scene.table_plane(T), Light.random(light_rng),
                 background_color=scene.background_color)

    # Visible pixels per instance (index id + 1: -1 is empty, 0 the table).
    n_ids = len(scene.all_objects) + 2
    key_img = (out.instance + 1).ravel()
    counts = np.bincount(key_img, minlength=n_ids)
    handle_counts = np.bincount(key_img[out.face_label.ravel() == HANDLE_LABEL], minlength=n_ids)
    kept = [o for o in scene.objects if counts[o.instance_id + 1] >= cfg.min_visible_px]
    lut = np.full(n_ids, MASK_BACKGROUND, dtype=np.uint8)
    for o in kept:
        lut[o.instance_id + 1] = o.instance_id
    mask = lut[out.instance + 1]
    annotated = mask != MASK_BACKGROUND
    coord = np.where(annotated[..., None], out.attributes, np.float32(np.nan)).astype(np.float32)

    depth_mm = apply_depth_effects(out.depth, out.normals, camera.K, sensor_rng, cfg.sensor_config())
    color = out.color
    if cfg.color_noise_std > 0:
        noise = noise_rng.standard_normal(color.shape, dtype=np.float32) * np.float32(cfg.color_noise_std)
        color = np.clip(color.astype(np.float32) + noise, 0.0, 255.0)
        color = np.rint(color).astype(np.uint8)

    label = _empty_label()
    if kept:
        R = np.stack([T[:3, :3] @ o.rotation for o in kept])
        t = np.stack([T[:3, :3] @ o.translation + T[:3, 3] for o in kept])
        s = np.array([o.scale for o in kept])
        boxes = [box_2d_from_mask(mask == o.instance_id) for o in kept]  # [y1, x1, y2, x2), exclusive ends
        handle = [int(handle_counts[o.instance_id + 1] >= cfg.handle_min_px) if "handle" in o.part_names
                  else 1 for o in kept]
        label = {
            "class_ids": np.array([category_id(o.category) for o in kept], np.int64),
            "instance_ids": np.array([o.instance_id for o in kept], np.int64),
            "bboxes": np.array(boxes, np.int64),
            "scales": s.astype(np.float32),
            "rotations": R.astype(np.float32),
            "translations": t.astype(np.float32),
            "size": np.stack([o.extents for o in kept]).astype(np.float32),
            "poses": pose_matrices(s, R, t),
            "handle_visibility": np.array(handle, np.int64),
            "model_list": [o.name for o in kept],
        }
    meta = [(o.instance_id, category_id(o.category), o.name) for o in kept]
    return SynthFrame(color_rgb=color, depth_mm=depth_mm, mask=mask, coord_model=coord, meta=meta,
                      label=label, table_to_camera=T, rendered=out,
                      visible_px={o.instance_id: int(counts[o.instance_id + 1]) for o in scene.objects})


# --------------------------------------------------------------------------------------------- workers


@dataclass(frozen=True)
class FrameSummary:
    """What the dataset card needs from one frame."""

    split: str
    name: str
    class_ids: tuple[int, ...]
    skipped: bool


class FrameWorker:
    """Renders and writes frames; keeps the last scenes and the models' render parts cached.

    Args:
        cfg: the dataset config.
        library: the model library (both splits).
    """

    def __init__(self, cfg: SynthConfig, library: ShapeLibrary):
        self.cfg = cfg
        self.library = library
        self._scenes: dict[tuple[str, int], Scene] = {}
        self._parts: dict[str, list[_Part]] = {}

    def scene(self, split: str, scene: int) -> Scene:
        key = (split, scene)
        if key not in self._scenes:
            if len(self._scenes) >= 2:
                self._scenes.pop(next(iter(self._scenes)))
            self._scenes[key] = build_scene(self.cfg, self.library, split, scene)
        return self._scenes[key]

    def frame(self, split: str, scene: int, index: int) -> SynthFrame:
        """Frame ``index`` of scene ``scene`` of ``split`` (not written)."""
        arrangement = self.scene(split, scene)
        view_rng, render_rng = frame_rngs(self.cfg.seed, split, scene, index)
        for _ in range(self.cfg.view_tries):
            view = sample_view(arrangement, view_rng, self.cfg.scene)
            frame = render_frame(self.cfg, arrangement, view, render_rng, self._parts)
            if frame.meta:  # at least one annotated object in view
                break
        return frame

    def __call__(self, task: tuple[str, int, int]) -> FrameSummary:
        split, scene, index = task
        prefix = frame_prefix(self.cfg.root, split, scene, index)
        name = frame_name(split, scene, index)
        done = NocsFrame(prefix)
        if self.cfg.resume and done.is_complete():
            ids = np.asarray(safe_load(done.label_path)["class_ids"]).astype(np.int64)
            return FrameSummary(split, name, tuple(int(i) for i in ids), True)
        f = self.frame(split, scene, index)
        write_frame(prefix, f.color_rgb, f.depth_mm, f.mask, f.coord_model if self.cfg.write_coord else None,
                    f.meta, f.label)
        return FrameSummary(split, name, tuple(int(i) for i in f.label["class_ids"]), False)


_PROCESS_WORKER: FrameWorker | None = None
"""The worker of a pool process (set by its initializer; unused in the parent process)."""


def _init_process(cfg: SynthConfig, library: ShapeLibrary) -> None:
    global _PROCESS_WORKER
    cv2.setNumThreads(1)  # one frame per process: no nested thread pools competing for the cores
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it terminates the pool
    _PROCESS_WORKER = FrameWorker(cfg, library)


def _process_task(task: tuple[str, int, int]) -> FrameSummary:
    assert _PROCESS_WORKER is not None, "pool process without initializer"
    return _PROCESS_WORKER(task)


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


# --------------------------------------------------------------------------------------------- dataset


def _read_card(root: Path) -> dict[str, Any] | None:
    path = root / DATASET_CARD
    if not path.is_file():
        return None
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return card if isinstance(card, dict) else None


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: data}


def _config_differences(old: Any, new: dict[str, Any]) -> list[str]:
    a, b = _flat(old if isinstance(old, dict) else {}), _flat(new)
    return [f"{k}: {a.get(k, '<missing>')!r} -> {b.get(k, '<missing>')!r}" for k in sorted(set(a) | set(b))
            if a.get(k, "<missing>") != b.get(k, "<missing>")]


def _fsnet_version() -> str:
    try:
        from importlib.metadata import version

        return version("fsnet")
    except Exception:  # pragma: no cover - not installed as a distribution
        return "unknown"


def _remove_generated(root: Path) -> None:
    """Remove what fsnet-synth writes (nothing else) from ``root``."""
    shutil.rmtree(root / SUBSET_DIR, ignore_errors=True)
    for split in SPLITS:
        shutil.rmtree(models_dir(root, split), ignore_errors=True)
    if (root / MODELS_DIR).is_dir() and not any((root / MODELS_DIR).iterdir()):
        (root / MODELS_DIR).rmdir()
    (root / DATASET_CARD).unlink(missing_ok=True)


def _remove_temp_files(root: Path) -> int:
    """Delete temporary files an interrupted writer left behind; returns how many."""
    n = 0
    for base in (root / SUBSET_DIR, *(models_dir(root, s) for s in SPLITS)):
        if base.is_dir():
            for path in base.rglob(TEMP_GLOB):  # the atomic writer's hidden temporary names
                path.unlink(missing_ok=True)
                n += 1
    return n


def _prepare_root(root: Path, cfg: SynthConfig) -> None:
    """Refuse, clear (overwrite) or accept (fresh, resume) the output folder; see :func:`generate_dataset`."""
    if root.exists() and not root.is_dir():
        raise DatasetExistsError(f"{root}: exists and is not a folder; choose another root=")
    entries = sorted(p.name for p in root.iterdir()) if root.is_dir() else []
    if not entries:
        return
    card = _read_card(root)
    ours = card is not None and card.get("generator") == GENERATOR
    ours_layout = any((root / name).exists() for name in (SUBSET_DIR, MODELS_DIR, DATASET_CARD))
    listing = ", ".join(entries[:6]) + (", ..." if len(entries) > 6 else "")
    if cfg.overwrite:
        if ours_layout and not ours:
            raise DatasetExistsError(
                f"{root} holds data that fsnet-synth did not write (no {DATASET_CARD} from it: {listing}); "
                f"refusing to delete it even with overwrite=true. Remove it yourself or choose another root=")
        log.info("overwrite=true: removing the previous dataset in %s", root)
        _remove_generated(root)
        return
    if cfg.resume:
        if not ours:
            raise DatasetExistsError(f"{root} is not empty ({listing}) but holds no {DATASET_CARD} written "
                                     f"by fsnet-synth: nothing to resume; choose another root= or remove it")
        diffs = _config_differences(card.get("config"), cfg.identity())
        for key, now in (("format_version", FORMAT_VERSION), ("fsnet_version", _fsnet_version())):
            if card.get(key) != now:
                diffs.append(f"{key}: {card.get(key)!r} -> {now!r}")
        if diffs:
            raise DatasetExistsError(
                f"{root} was generated with a different config, so resume=true would mix two datasets: "
                + "; ".join(diffs[:10]) + ("; ..." if len(diffs) > 10 else "")
                + ". Use the same config to resume, or overwrite=true to start over")
        removed = _remove_temp_files(root)
        if removed:
            log.info("resume: removed %d temporary file(s) of the interrupted run", removed)
        return
    raise DatasetExistsError(
        f"{root} already exists and is not empty ({listing}). Pass overwrite=true to regenerate it, "
        f"resume=true to complete an interrupted run with the same config, or choose another root=")


def _card(cfg: SynthConfig, library: ShapeLibrary,
          summaries: Sequence[FrameSummary] | None) -> dict[str, Any]:
    cam = cfg.camera.camera()
    card: dict[str, Any] = {
        "generator": GENERATOR,
        "format_version": FORMAT_VERSION,
        "fsnet_version": _fsnet_version(),
        "description": "Synthetic table-top RGB-D frames in the NOCS-REAL layout with the preprocessed "
                       "labels (procedurally generated category models, z-buffer rendering, simulated "
                       "depth sensor).",
        "complete": summaries is not None,
        "seed": cfg.seed,
        "config": cfg.identity(),
        "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width,
                   "height": cam.height},
        "depth_unit_m": 0.001,
    }
    counts: dict[str, Any] = {}
    for split, n in (("train", cfg.train_frames), ("test", cfg.test_frames)):
        entry: dict[str, Any] = {
            "frames": n,
            "scenes": len(scene_plan(n, cfg.frames_per_scene)),
            "models": {c: len(library.of_category(c, split)) for c in cfg.categories},
        }
        if summaries is not None:
            ids = np.array([i for s in summaries if s.split == split for i in s.class_ids], dtype=np.int64)
            per = np.bincount(ids - 1, minlength=len(CATEGORIES)) if len(ids) else np.zeros(len(CATEGORIES))
            entry["instances"] = {c: int(per[category_id(c) - 1]) for c in cfg.categories}
            entry["instances_total"] = int(len(ids))
            entry["frames_without_instances"] = sum(1 for s in summaries
                                                    if s.split == split and not s.class_ids)
        counts[split] = entry
    card["counts"] = counts
    return card


def generate_dataset(cfg: SynthConfig | Mapping[str, Any]) -> Path:
    """Generate (or complete, or regenerate) a synthetic dataset in the NOCS-REAL layout.

    An existing non-empty ``root`` is refused unless ``overwrite`` (removes what fsnet-synth wrote there
    before; data it did not write is never deleted) or ``resume`` (same config required; complete frames
    are kept, the others are written) is set.

    With ``workers > 1`` the frames are rendered by a process pool (forkserver or spawn start method), so
    a script that calls this must guard its entry point with ``if __name__ == "__main__":``.

    Args:
        cfg: a :class:`SynthConfig`, or a mapping / DictConfig shaped like ``conf/synth.yaml``.

    Returns:
        The dataset root.

    Raises:
        DatasetExistsError: the output folder may not be used as configured (the message says why and what
            to pass).
        ValueError: an invalid config, or a split with frames but no models.
    """
    cfg = SynthConfig.from_mapping(cfg)
    root = Path(cfg.root)
    library = cfg.models.library(cfg.categories, cfg.seed)
    for split, n in (("train", cfg.train_frames), ("test", cfg.test_frames)):
        if n and not library.split(split):
            raise ValueError(f"{n} {split} frames requested but there are no {split} models "
                             f"(models.{split}_per_category = 0 and no models.{split}_dir)")
    cfg.camera.camera()  # validates the intrinsics before anything is touched
    _prepare_root(root, cfg)
    root.mkdir(parents=True, exist_ok=True)
    write_dataset_card(root, _card(cfg, library, None))  # marks the folder as ours, incomplete
    export_obj(library, root)

    tasks = frame_tasks(cfg)
    workers = min(cfg.workers or available_cores(), len(tasks))
    summaries: list[FrameSummary] = []
    bar = tqdm(total=len(tasks), desc=GENERATOR, unit="frame", file=sys.stderr, dynamic_ncols=True,
               disable=None if cfg.progress is None else not cfg.progress)
    try:
        if workers <= 1:
            worker = FrameWorker(cfg, library)
            for task in tasks:
                summaries.append(worker(task))
                bar.update()
        else:
            # Not fork: the caller may hold threads (tqdm's monitor, torch) that a forked child inherits
            # mid-lock. Like spawn, forkserver needs the caller's script to guard its entry point.
            if "forkserver" in mp.get_all_start_methods():
                ctx = mp.get_context("forkserver")
                ctx.set_forkserver_preload([__name__])  # workers fork with numpy, cv2, trimesh loaded
            else:  # pragma: no cover - not on POSIX
                ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_process, initargs=(cfg, library)) as pool:
                # In order, one frame per message: frames are independent, so results match workers=1.
                for summary in pool.imap(_process_task, tasks, chunksize=1):
                    summaries.append(summary)
                    bar.update()
    finally:
        bar.close()
    for split in SPLITS:
        write_split_list(root, split, [s.name for s in summaries if s.split == split])
    write_dataset_card(root, _card(cfg, library, summaries))
    skipped = sum(s.skipped for s in summaries)
    log.info("%s: %d frames (%d kept from before) in %s", GENERATOR, len(summaries), skipped, root)
    return root
