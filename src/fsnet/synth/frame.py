"""One synthetic frame: seeding, rendering, the sensor model, labelling, and the worker that writes frames.

A scene is a function of ``(seed, split, scene)`` and a frame of ``(seed, split, scene, frame)`` only (their
own ``numpy`` generators), so frames can be rendered in any order by any number of workers.

Per frame: colour (shaded, random light, random object and table colours), depth (uint16 mm after the
sensor model of :mod:`fsnet.synth.sensor`), the instance mask (ids 1.., 255 background), the NOCS map
(model coordinates + 0.5, interpolated by the renderer), meta and label. Objects with fewer than
``min_visible_px`` visible pixels are not annotated: their pixels are background in the mask and they are
absent from meta and label, like the distractors (clutter of no category). A mug's handle counts as
visible when at least ``handle_min_px`` of its pixels show.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fsnet.constants import MASK_BACKGROUND, category_id
from fsnet.formats.nocs import SPLITS, NocsFrame, check_split, frame_name, frame_prefix, pose_matrices, write_frame
from fsnet.geometry.boxes import box_2d_from_mask
from fsnet.synth.config import SynthConfig
from fsnet.synth.render import Light, RenderOutput, SceneObject, render
from fsnet.synth.render_parts import HANDLE_LABEL, RenderPart, model_parts
from fsnet.synth.scene import Scene, sample_scene, sample_view
from fsnet.synth.sensor import apply_depth_effects
from fsnet.synth.shape_library import ShapeLibrary
from fsnet.utils.safe_pickle import safe_load

_SCENE_STREAM, _VIEW_STREAM, _RENDER_STREAM = 1, 2, 3


def _split_index(split: str) -> int:
    return SPLITS.index(check_split(split))


def scene_rng(seed: int, split: str, scene: int) -> np.random.Generator:
    """Generator of one arrangement, from ``(seed, split, scene)`` only."""
    return np.random.default_rng([int(seed), _SCENE_STREAM, _split_index(split), int(scene)])


def frame_rngs(seed: int, split: str, scene: int,
               frame: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(viewpoint, rendering) generators of one frame, from ``(seed, split, scene, frame)`` only."""
    key = [int(seed), _split_index(split), int(scene), int(frame)]
    return (np.random.default_rng([key[0], _VIEW_STREAM, *key[1:]]),
            np.random.default_rng([key[0], _RENDER_STREAM, *key[1:]]))


def build_scene(cfg: SynthConfig, library: ShapeLibrary, split: str, scene: int) -> Scene:
    """The arrangement of scene ``scene`` of ``split`` (drawn from that split's models)."""
    models = library.split(split)
    if not models:
        raise ValueError(f"the model library has no {split} models, but {split} frames were requested")
    return sample_scene(models, scene_rng(cfg.seed, split, scene), cfg.scene)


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
                 parts_cache: dict[str, list[RenderPart]] | None = None) -> SynthFrame:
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
        self._parts: dict[str, list[RenderPart]] = {}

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
