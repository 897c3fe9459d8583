"""``format: nocs``: frames in the NOCS-REAL layout with the preprocessed labels (:mod:`fsnet.formats.nocs`).

Per frame: colour, depth (uint16 mm after the sensor model), the instance mask (ids 1.., 255 background),
the NOCS map (model coordinates + 0.5, interpolated by the renderer), meta and label. Objects with fewer
than ``min_visible_px`` visible pixels are not annotated: their pixels are background in the mask and they
are absent from meta and label, like the distractors (clutter of no category). A mug's handle counts as
visible when at least ``handle_min_px`` of its pixels show. Frames are written by
:func:`fsnet.formats.nocs.write_frame` (atomic files, label last): a frame is complete iff its label exists.
The models go to ``obj_models/real_{train,test}/``, the split lists to ``Real/{train,test}_list.txt``.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsnet.constants import CATEGORIES, MASK_BACKGROUND, category_id
from fsnet.formats.dataset_card import DATASET_CARD
from fsnet.formats.nocs import (
    MODELS_DIR,
    SPLITS,
    SUBSET_DIR,
    NocsFrame,
    frame_name,
    frame_prefix,
    models_dir,
    pose_matrices,
    write_frame,
    write_split_list,
)
from fsnet.geometry.boxes import box_2d_from_mask
from fsnet.synth.config import SynthConfig
from fsnet.synth.output import FrameSummary, SynthOutput, Task
from fsnet.synth.render import RenderOutput
from fsnet.synth.render_parts import RenderPart
from fsnet.synth.scene import Scene
from fsnet.synth.shape_library import ShapeLibrary, export_obj
from fsnet.synth.view import RenderedView, render_view
from fsnet.utils.safe_pickle import safe_load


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


def label_view(cfg: SynthConfig, scene: Scene, view: RenderedView) -> SynthFrame:
    """The NOCS frame of a rendered view (see the module docstring for what is annotated)."""
    out, T = view.rendered, view.table_to_camera
    kept = [o for o in scene.objects if view.visible(o.instance_id) >= cfg.min_visible_px]
    lut = np.full(len(view.visible_px), MASK_BACKGROUND, dtype=np.uint8)
    for o in kept:
        lut[o.instance_id + 1] = o.instance_id
    mask = lut[out.instance + 1]
    annotated = mask != MASK_BACKGROUND
    coord = np.where(annotated[..., None], out.attributes, np.float32(np.nan)).astype(np.float32)

    label = _empty_label()
    if kept:
        R = np.stack([T[:3, :3] @ o.rotation for o in kept])
        t = np.stack([T[:3, :3] @ o.translation + T[:3, 3] for o in kept])
        s = np.array([o.scale for o in kept])
        boxes = [box_2d_from_mask(mask == o.instance_id) for o in kept]  # [y1, x1, y2, x2), exclusive ends
        handle = [int(view.handle_px[o.instance_id + 1] >= cfg.handle_min_px) if "handle" in o.part_names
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
    return SynthFrame(color_rgb=view.color_rgb, depth_mm=view.depth_mm, mask=mask, coord_model=coord, meta=meta,
                      label=label, table_to_camera=T, rendered=out,
                      visible_px={o.instance_id: view.visible(o.instance_id) for o in scene.objects})


def render_frame(cfg: SynthConfig, scene: Scene, table_to_camera: np.ndarray, rng: np.random.Generator,
                 parts_cache: dict[str, list[RenderPart]] | None = None) -> SynthFrame:
    """Render, simulate the sensor and label one view of a scene (:func:`fsnet.synth.view.render_view`, then
    :func:`label_view`)."""
    return label_view(cfg, scene, render_view(cfg, scene, table_to_camera, rng, parts_cache))


class NocsOutput(SynthOutput):
    """The NOCS-REAL layout (see the module docstring)."""

    @classmethod
    def make_library(cls, cfg: SynthConfig) -> ShapeLibrary:
        return cfg.models.library(cfg.categories, cfg.seed)

    def looks_like_dataset(self, root: Path) -> bool:
        return any((root / name).exists() for name in (SUBSET_DIR, MODELS_DIR, DATASET_CARD))

    def remove_generated(self, root: Path) -> None:
        shutil.rmtree(root / SUBSET_DIR, ignore_errors=True)
        for split in SPLITS:
            shutil.rmtree(models_dir(root, split), ignore_errors=True)
        if (root / MODELS_DIR).is_dir() and not any((root / MODELS_DIR).iterdir()):
            (root / MODELS_DIR).rmdir()

    def temp_dirs(self, root: Path) -> list[Path]:
        return [root / SUBSET_DIR, *(models_dir(root, s) for s in SPLITS)]

    def write_models(self, root: Path) -> None:
        export_obj(self.library, root)

    def record(self, summary: FrameSummary) -> None:
        """Nothing per frame: a frame is complete once written, the split lists come at the end."""

    def finish(self, root: Path, summaries: Sequence[FrameSummary]) -> None:
        for split in SPLITS:
            write_split_list(root, split, [s.name for s in summaries if s.split == split])

    def card(self, summaries: Sequence[FrameSummary] | None) -> dict[str, Any]:
        cfg = self.cfg
        counts: dict[str, Any] = {}
        for split in SPLITS:
            entry: dict[str, Any] = {"models": {c: len(self.library.of_category(c, split)) for c in cfg.categories}}
            if summaries is not None:
                ids = np.array([i for s in summaries if s.split == split for i in s.class_ids], dtype=np.int64)
                per = np.bincount(ids - 1, minlength=len(CATEGORIES)) if len(ids) else np.zeros(len(CATEGORIES))
                entry["instances"] = {c: int(per[category_id(c) - 1]) for c in cfg.categories}
                entry["instances_total"] = int(len(ids))
                entry["frames_without_instances"] = sum(1 for s in summaries
                                                        if s.split == split and not s.class_ids)
            counts[split] = entry
        return {
            "description": "Synthetic table-top RGB-D frames in the NOCS-REAL layout with the preprocessed "
                           "labels (procedurally generated category models, z-buffer rendering, simulated "
                           "depth sensor).",
            "depth_unit_m": 0.001,
            "counts": counts,
        }

    def label(self, scene: Scene, view: RenderedView) -> SynthFrame:
        return label_view(self.cfg, scene, view)

    def shows_objects(self, frame: SynthFrame) -> bool:
        return bool(frame.meta)

    def completed(self, task: Task) -> FrameSummary | None:
        done = NocsFrame(frame_prefix(self.cfg.root, *task))
        if not done.is_complete():
            return None
        ids = np.asarray(safe_load(done.label_path)["class_ids"]).astype(np.int64)
        return FrameSummary(*task, frame_name(*task), tuple(int(i) for i in ids), True)

    def write(self, task: Task, frame: SynthFrame) -> FrameSummary:
        f = frame
        write_frame(frame_prefix(self.cfg.root, *task), f.color_rgb, f.depth_mm, f.mask,
                    f.coord_model if self.cfg.write_coord else None, f.meta, f.label)
        return FrameSummary(*task, frame_name(*task), tuple(int(i) for i in f.label["class_ids"]), False)
