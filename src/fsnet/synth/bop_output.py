"""``format: bop``: instance-level frames in the BOP layout of LINEMOD (:mod:`fsnet.formats.bop.writer`).

The objects (``bop.objects`` of :mod:`fsnet.synth.linemod_objects`, or the user's meshes) keep their true
size and appear in train and test scenes alike. Every image lists every object of its scene in
``scene_gt.json`` (instance-id order; also when hidden, with ``visib_fract`` 0, as BOP does), with the
visible mask from the render and the full silhouette from a render of the object alone on a canvas that
covers its whole projection (so ``bbox_obj`` includes what lies outside the image). Distractors are never
annotated. Depth is the sensor model's millimetres divided by ``bop.depth_scale``.

Written per scene folder ``<split>/<scene:06d>/``: the worker writes an image's PNGs, then the parent, in
frame order, rewrites the scene's three JSON files with every image so far, ``scene_gt_info.json`` last; an
image is complete iff its id is in all three files and its PNGs exist. Before the frames: ``models/`` (PLY
in millimetres, ``models_info.json`` with diameters and the symmetries found by
:func:`fsnet.synth.model_symmetry.find_symmetries`) and ``camera.json``; after them
``test_targets_bop19.json`` (test instances with ``visib_fract >= bop.min_visib_fract``).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsnet.formats.bop.layout import bbox_xywh
from fsnet.formats.bop.models_info import ModelInfo
from fsnet.formats.bop.paths import (
    CAMERA_FILE,
    DEPTH_DIR,
    MASK_DIR,
    MASK_VISIB_DIR,
    MODELS_DIR,
    RGB_DIR,
    SCENE_CAMERA_FILE,
    SCENE_GT_FILE,
    SCENE_GT_INFO_FILE,
    TEST_TARGETS_FILE,
    image_path,
    mask_path,
    model_name,
    scene_dir,
)
from fsnet.formats.bop.writer import (
    GroundTruthInfo,
    camera_entry,
    depth_to_png_units,
    gt_entry,
    image_targets,
    write_camera,
    write_image,
    write_model,
    write_models_info,
    write_scene_annotations,
    write_test_targets,
)
from fsnet.formats.dataset_card import DATASET_CARD
from fsnet.synth.config import SynthConfig
from fsnet.synth.model_symmetry import find_symmetries
from fsnet.synth.output import FrameSummary, SynthOutput, Task
from fsnet.synth.render import Camera, RenderOutput, SceneObject, render
from fsnet.synth.scene import Scene
from fsnet.synth.shape_library import ShapeLibrary
from fsnet.synth.shapes import ShapeModel
from fsnet.synth.splits import SPLITS
from fsnet.synth.view import RenderedView

NEAR_M = 0.05
"""The renderer's near plane (``fsnet.synth.render.render``'s default), metres."""
MAX_CANVAS_FACTOR = 3
"""A silhouette canvas reaches at most this many image sizes beyond the image on each side."""


@dataclass(frozen=True, eq=False)
class BopFrame:
    """One rendered and labelled image, ready for :func:`fsnet.formats.bop.writer.write_image`.

    Attributes:
        color_rgb: (H, W, 3) uint8.
        depth: (H, W) uint16 depth PNG values (x ``depth_scale`` = millimetres; 0 = missing).
        masks_visib, masks: per ground-truth instance, (H, W) bool visible part and whole silhouette.
        camera: the ``scene_camera.json`` entry.
        gts: the ``scene_gt.json`` entries, one per object of the scene.
        infos: the ``scene_gt_info.json`` entries, aligned with ``gts``.
        rendered: the raw render (all instances including distractors).
        instance_ids: the render's instance id of each ground-truth instance.
    """

    color_rgb: np.ndarray
    depth: np.ndarray
    masks_visib: list[np.ndarray]
    masks: list[np.ndarray]
    camera: dict[str, Any]
    gts: list[dict[str, Any]]
    infos: list[dict[str, Any]]
    rendered: RenderOutput
    instance_ids: list[int]


def silhouette(view: RenderedView, instance_id: int) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The whole silhouette of one object of a view: rendered alone on a canvas covering its projection.

    Returns:
        (H, W) bool silhouette inside the image, and its BOP box ``[x, y, w, h]`` over the whole canvas
        (reaching outside the image where the object does).
    """
    cam = view.camera
    parts = view.objects[instance_id]
    pts = np.concatenate([p.vertices @ p.pose[:3, :3].T + p.pose[:3, 3] for p in parts])
    x0, y0, x1, y1 = 0, 0, cam.width - 1, cam.height - 1
    if np.all(pts[:, 2] > NEAR_M):  # else (never for table-top views) the image itself is the canvas
        u = cam.fx * pts[:, 0] / pts[:, 2] + cam.cx
        v = cam.fy * pts[:, 1] / pts[:, 2] + cam.cy
        mw, mh = MAX_CANVAS_FACTOR * cam.width, MAX_CANVAS_FACTOR * cam.height
        x0 = int(np.clip(np.floor(u.min()) - 1, -mw, cam.width + mw))
        x1 = int(np.clip(np.ceil(u.max()) + 1, -mw, cam.width + mw))
        y0 = int(np.clip(np.floor(v.min()) - 1, -mh, cam.height + mh))
        y1 = int(np.clip(np.ceil(v.max()) + 1, -mh, cam.height + mh))
    canvas = Camera(cam.fx, cam.fy, cam.cx - x0, cam.cy - y0, max(x1 - x0 + 1, 1), max(y1 - y0 + 1, 1))
    shapes = [SceneObject(vertices=p.vertices, faces=p.faces, instance_id=instance_id, pose=p.pose) for p in parts]
    alone = render(shapes, canvas).instance == instance_id  # geometry only: no attributes, flat normals
    inside = np.zeros((cam.height, cam.width), dtype=bool)
    ia, ib = max(y0, 0), min(y1, cam.height - 1)  # image rows [ia, ib] inside the canvas
    ja, jb = max(x0, 0), min(x1, cam.width - 1)
    if ia <= ib and ja <= jb:
        inside[ia:ib + 1, ja:jb + 1] = alone[ia - y0:ib - y0 + 1, ja - x0:jb - x0 + 1]
    return inside, bbox_xywh(alone, offset=(x0, y0))


def label_view(cfg: SynthConfig, library: ShapeLibrary, scene: Scene, view: RenderedView) -> BopFrame:
    """The BOP annotations of a rendered view (see the module docstring)."""
    T = view.table_to_camera
    depth = depth_to_png_units(view.depth_mm, cfg.bop.depth_scale)
    gts, infos, masks_visib, masks = [], [], [], []
    for o in scene.objects:
        visible = view.rendered.instance == o.instance_id
        whole, box = silhouette(view, o.instance_id)
        whole |= visible  # one edge pixel may differ between the two renders: the silhouette holds both
        gts.append(gt_entry(library[o.name].object_id, T[:3, :3] @ o.rotation,
                            1000.0 * (T[:3, :3] @ o.translation + T[:3, 3])))
        infos.append(GroundTruthInfo.from_masks(whole, visible, depth, bbox_obj=box).to_json())
        masks_visib.append(visible)
        masks.append(whole)
    return BopFrame(color_rgb=view.color_rgb, depth=depth, masks_visib=masks_visib, masks=masks,
                    camera=camera_entry(view.camera.K, cfg.bop.depth_scale, T[:3, :3], 1000.0 * T[:3, 3]),
                    gts=gts, infos=infos, rendered=view.rendered,
                    instance_ids=[o.instance_id for o in scene.objects])


def model_mm(model: ShapeModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A model as its PLY stores it: (V, 3) float32 vertices in millimetres (true size), (F, 3) faces,
    (V, 3) float32 vertex normals."""
    if model.size_m is None or model.object_id is None:
        raise ValueError(f"model {model.name!r}: the BOP format needs instance-level models (size_m and "
                         f"object_id set)")
    v = (np.asarray(model.mesh.vertices, dtype=np.float64) * (1000.0 * model.size_m)).astype(np.float32)
    normals = np.asarray(model.mesh.vertex_normals, dtype=np.float32)
    return v, np.asarray(model.mesh.faces, dtype=np.int64), normals


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _visible_ids(record: tuple[dict, list, list], min_visib_fract: float) -> tuple[int, ...]:
    _, gts, infos = record
    return tuple(int(g["obj_id"]) for g, i in zip(gts, infos, strict=True)
                 if float(i["visib_fract"]) >= min_visib_fract)


class BopOutput(SynthOutput):
    """The BOP layout (see the module docstring)."""

    def __init__(self, cfg: SynthConfig, library: ShapeLibrary):
        super().__init__(cfg, library)
        self._scenes: dict[tuple[str, int], dict[int, tuple[dict, list, list]]] = {}

    @classmethod
    def make_library(cls, cfg: SynthConfig) -> ShapeLibrary:
        return cfg.bop.library()

    # --------------------------------------------------------------------------- the output folder

    def looks_like_dataset(self, root: Path) -> bool:
        return any((root / name).exists() for name in (CAMERA_FILE, MODELS_DIR, TEST_TARGETS_FILE, DATASET_CARD,
                                                        *SPLITS))

    def remove_generated(self, root: Path) -> None:
        for name in (MODELS_DIR, *SPLITS):
            shutil.rmtree(root / name, ignore_errors=True)
        for name in (CAMERA_FILE, TEST_TARGETS_FILE):
            (root / name).unlink(missing_ok=True)

    def temp_dirs(self, root: Path) -> list[Path]:
        return [root / MODELS_DIR, *(root / s for s in SPLITS)]

    # --------------------------------------------------------------------------- parent side

    def write_models(self, root: Path) -> None:
        infos = {}
        for model in self.library:
            v, f, n = model_mm(model)
            write_model(root, model.object_id, v, f, n)
            v64 = v.astype(np.float64)  # the stored vertices: diameters are exact for them
            sym = find_symmetries(v64, f, self.cfg.bop.symmetry_tolerance)
            infos[model.object_id] = ModelInfo.from_vertices(v64, sym.discrete_4x4(), sym.continuous_axes())
        write_models_info(root, infos)
        cam = self.cfg.camera.camera()
        write_camera(root, cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, self.cfg.bop.depth_scale)

    def _scene_entries(self, split: str, scene: int) -> dict[int, tuple[dict, list, list]]:
        key = (split, scene)
        if key not in self._scenes:
            self._scenes[key] = {}
            if self.cfg.resume:  # images an earlier run completed stay listed until this run reaches them
                self._scenes[key] = self._written_entries(scene_dir(self.cfg.root, split, scene))
        return self._scenes[key]

    @staticmethod
    def _written_entries(folder: Path) -> dict[int, tuple[dict, list, list]]:
        cams, gts, infos = (_read_json(folder / name) for name in (SCENE_CAMERA_FILE, SCENE_GT_FILE,
                                                                    SCENE_GT_INFO_FILE))
        out = {}
        for key in infos:
            if key in cams and key in gts and key.isdigit() and len(gts[key]) == len(infos[key]):
                out[int(key)] = (cams[key], gts[key], infos[key])
        return out

    def record(self, summary: FrameSummary) -> None:
        entries = self._scene_entries(summary.split, summary.scene)
        entries[summary.index] = summary.record
        write_scene_annotations(scene_dir(self.cfg.root, summary.split, summary.scene),
                                {k: v[0] for k, v in entries.items()}, {k: v[1] for k, v in entries.items()},
                                {k: v[2] for k, v in entries.items()})

    def finish(self, root: Path, summaries: Sequence[FrameSummary]) -> None:
        targets = []
        for s in summaries:
            if s.split == "test":
                _, gts, infos = s.record
                targets += image_targets(s.scene, s.index, gts, infos, self.cfg.bop.min_visib_fract)
        write_test_targets(root, targets)

    def card(self, summaries: Sequence[FrameSummary] | None) -> dict[str, Any]:
        names = [model_name(m.object_id) for m in self.library]
        counts: dict[str, Any] = {}
        for split in SPLITS:
            entry: dict[str, Any] = {"objects": len(names)}
            if summaries is not None:
                ids = [i for s in summaries if s.split == split for i in s.class_ids]
                entry["instances"] = {name: ids.count(m.object_id) for name, m in zip(names, self.library,
                                                                                     strict=True)}
                entry["instances_total"] = len(ids)
                entry["frames_without_instances"] = sum(1 for s in summaries if s.split == split and not s.class_ids)
            counts[split] = entry
        return {
            "description": "Synthetic table-top RGB-D images in the BOP layout (instance-level objects of "
                           "one true size each, LINEMOD's ids; z-buffer rendering, simulated depth sensor). "
                           "Instances count when at least bop.min_visib_fract of them is visible.",
            "depth_scale": self.cfg.bop.depth_scale,
            "counts": counts,
        }

    # --------------------------------------------------------------------------- worker side

    def label(self, scene: Scene, view: RenderedView) -> BopFrame:
        return label_view(self.cfg, self.library, scene, view)

    def shows_objects(self, frame: BopFrame) -> bool:
        return any(i["px_count_visib"] >= self.cfg.min_visible_px for i in frame.infos)

    def _summary(self, task: Task, record: tuple[dict, list, list], skipped: bool) -> FrameSummary:
        split, scene, index = task
        return FrameSummary(split, scene, index, f"{split}/{scene:06d}/{index:06d}",
                            _visible_ids(record, self.cfg.bop.min_visib_fract), skipped, record)

    def completed(self, task: Task) -> FrameSummary | None:
        split, scene, index = task
        folder = scene_dir(self.cfg.root, split, scene)
        record = self._written_entries(folder).get(index)
        if record is None:
            return None
        files = [image_path(folder, RGB_DIR, index), image_path(folder, DEPTH_DIR, index)]
        files += [mask_path(folder, kind, index, k) for kind in (MASK_VISIB_DIR, MASK_DIR)
                  for k in range(len(record[1]))]
        return self._summary(task, record, True) if all(p.is_file() for p in files) else None

    def write(self, task: Task, frame: BopFrame) -> FrameSummary:
        split, scene, index = task
        write_image(scene_dir(self.cfg.root, split, scene), index, frame.color_rgb, frame.depth,
                    frame.masks_visib, frame.masks)
        return self._summary(task, (frame.camera, frame.gts, frame.infos), False)
