"""Checking a BOP folder: the root's files (camera, models, ``models_info.json``, test targets), each scene's
JSON files and each image's files against its ground truth.

The same kind of checks as :mod:`fsnet.formats.nocs.check`: every problem is one ``"<file>: <what is wrong>"``
line, nothing stops at the first one. ``fsnet-data check ROOT`` runs them when ROOT is a BOP folder.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from fsnet.formats.bop.layout import BopImage, BopLayout, BopScene, bbox_xywh
from fsnet.formats.bop.models_info import ROTATION_TOL, ModelInfo, rotation_deviation
from fsnet.formats.bop.paths import MODELS_DIR, MODELS_INFO_FILE, TEST_TARGETS_FILE
from fsnet.formats.bop.ply import read_ply
from fsnet.formats.images import decode_color, decode_depth, decode_mask, read_png

DEFAULT_BBOX_TOL_PX = 1
"""How far (pixels) ``bbox_visib`` may lie from its mask's extent (BOP computes both from the same mask)."""
EXTENT_TOL_MM = 1.0
"""How far ``models_info.json``'s min / size may lie from the model's vertices (mm)."""


@dataclass
class ImageCheck:
    """Result of :func:`check_image`.

    Attributes:
        problems: one ``"<file>: <what is wrong>"`` line per problem.
        instances: annotated instances per object id.
    """

    problems: list[str]
    instances: Counter = field(default_factory=Counter)


def check_image(image: BopImage, models_info: dict[int, ModelInfo] | None,
                camera_hw: tuple[int, int] | None = None, bbox_tol: int = DEFAULT_BBOX_TOL_PX,
                rot_tol: float = ROTATION_TOL) -> ImageCheck:
    """Check one image: colour and depth files, sizes and dtypes, and per instance its object id, rotation,
    visible mask and the ``scene_gt_info`` numbers computed from it.

    Args:
        image: the image.
        models_info: the data set's objects (None: object ids are not checked).
        camera_hw: (H, W) of ``camera.json`` (None: not compared).
        bbox_tol: pixels ``bbox_visib`` may lie from the mask's extent.
        rot_tol: tolerance of the rotation checks.
    """
    problems: list[str] = []
    counts: Counter = Counter()
    hw = None
    for path, decode in ((image.color_path, decode_color), (image.depth_path, decode_depth)):
        if not path.is_file():
            problems.append(f"{path}: file missing")
            continue
        try:
            raw = read_png(path)
            decode(raw)
        except ValueError as err:
            problems.append(f"{path}: {str(err).removeprefix(f'{path}: ')}")
            continue
        if camera_hw is not None and raw.shape[:2] != camera_hw:
            problems.append(f"{path}: size {raw.shape[1]}x{raw.shape[0]} differs from camera.json's "
                            f"{camera_hw[1]}x{camera_hw[0]}")
        elif camera_hw is None and hw is not None and raw.shape[:2] != hw:
            problems.append(f"{path}: size {raw.shape[1]}x{raw.shape[0]} differs from the colour image's "
                            f"{hw[1]}x{hw[0]}")
        hw = hw or raw.shape[:2]
    where = f"{image.scene.path}: image {image.im_id}"
    for gt in image.gts:
        at = f"{where}, instance {gt.index}"
        counts[gt.obj_id] += 1
        if models_info is not None and gt.obj_id not in models_info:
            problems.append(f"{at}: obj_id {gt.obj_id} not in {MODELS_DIR}/{MODELS_INFO_FILE}")
        off = rotation_deviation(gt.R)
        if off > rot_tol:
            problems.append(f"{at}: cam_R_m2c is not a rotation (off by {off:.2g}, tolerance {rot_tol})")
        if gt.t[2] <= 0:
            problems.append(f"{at}: cam_t_m2c {gt.t.tolist()} lies behind the camera (z <= 0 mm)")
        path = image.mask_visib_path(gt.index)
        if not path.is_file():
            problems.append(f"{path}: file missing")
            continue
        try:
            raw = decode_mask(read_png(path))
        except ValueError as err:
            problems.append(f"{path}: {str(err).removeprefix(f'{path}: ')}")
            continue
        ref = camera_hw or hw
        if ref is not None and raw.shape[:2] != ref:
            problems.append(f"{path}: size {raw.shape[1]}x{raw.shape[0]} differs from the image's {ref[1]}x{ref[0]}")
            continue
        values = np.unique(raw)
        if not set(values.tolist()) <= {0, 255}:
            problems.append(f"{path}: expected 0 outside and 255 inside, got values {values[:6].tolist()}")
        visible = raw > 0
        n = int(visible.sum())
        if n == 0:
            if gt.box is not None or gt.px_count_visib:
                problems.append(f"{path}: empty mask, but scene_gt_info gives bbox_visib {list(gt.bbox_visib)} and "
                                f"px_count_visib {gt.px_count_visib}")
            continue
        if n != gt.px_count_visib:
            problems.append(f"{path}: {n} visible pixels, but scene_gt_info says px_count_visib "
                            f"{gt.px_count_visib}")
        extent = bbox_xywh(visible)
        if gt.box is None:
            problems.append(f"{path}: {n} visible pixels, but scene_gt_info gives no bbox_visib "
                            f"({list(gt.bbox_visib)})")
        elif max(abs(a - b) for a, b in zip(extent, gt.bbox_visib, strict=True)) > bbox_tol:
            problems.append(f"{path}: bbox_visib {list(gt.bbox_visib)} [x, y, w, h] is more than {bbox_tol} px "
                            f"from the mask's extent {list(extent)}")
    return ImageCheck(problems, counts)


def check_scene(scene: BopScene) -> list[str]:
    """Problems of a scene's JSON files (unreadable, malformed, disagreeing); empty when its images load."""
    try:
        scene.images  # noqa: B018 - parses and cross-checks the three JSON files
    except (FileNotFoundError, ValueError) as err:
        return [str(err)]
    return []


def check_models(layout: BopLayout) -> Iterator[str]:
    """Problems of ``models_info.json`` and the models: every listed object needs its PLY, and the extents
    listed must be those of the model's vertices (within :data:`EXTENT_TOL_MM`)."""
    try:
        infos = layout.models_info
    except (FileNotFoundError, ValueError) as err:
        yield str(err)
        return
    for obj_id, info in infos.items():
        for evaluation in (False, True):
            path = layout.model_path(obj_id, evaluation)
            if evaluation and path == layout.model_path(obj_id):
                continue  # no models_eval copy
            try:
                vertices = read_ply(path).vertices
            except (FileNotFoundError, ValueError) as err:
                yield str(err)
                continue
            if not len(vertices):
                yield f"{path}: no vertices"
                continue
            lo, size = vertices.min(axis=0), vertices.max(axis=0) - vertices.min(axis=0)
            off = float(max(np.abs(lo - info.min).max(), np.abs(size - info.size).max()))
            if off > EXTENT_TOL_MM:
                yield (f"{path}: vertices span min {np.round(lo, 2).tolist()} size {np.round(size, 2).tolist()} mm, "
                       f"but models_info.json gives min {list(info.min)} size {list(info.size)} (off by "
                       f"{off:.2f} mm, tolerance {EXTENT_TOL_MM})")
            if info.diameter < size.max() - EXTENT_TOL_MM or info.diameter > np.linalg.norm(size) + EXTENT_TOL_MM:
                yield (f"{path}: models_info.json gives diameter {info.diameter} mm, outside what the extents "
                       f"allow ([{size.max():.2f}, {np.linalg.norm(size):.2f}] mm)")


def check_targets(layout: BopLayout, split: str = "test") -> Iterator[str]:
    """Problems of ``test_targets_bop19.json``: each target's image must exist in ``split`` and hold at least
    ``inst_count`` instances of the object."""
    if not layout.has_targets():
        return
    path = layout.root / TEST_TARGETS_FILE
    try:
        targets = layout.targets()
        scenes = {s.scene_id: s for s in layout.scenes(split)}
    except (FileNotFoundError, ValueError) as err:
        yield str(err)
        return
    for k, target in enumerate(targets):
        scene = scenes.get(target.scene_id)
        if scene is None:
            yield f"{path}: target {k}: scene {target.scene_id} not in {layout.root / split}"
            continue
        try:
            image = scene.image(target.im_id)
        except KeyError:
            yield f"{path}: target {k}: image {target.im_id} not in {scene.path}"
            continue
        except (FileNotFoundError, ValueError):
            continue  # the scene's own check reports it
        have = sum(gt.obj_id == target.obj_id for gt in image.gts)
        if have < target.inst_count:
            yield (f"{path}: target {k}: inst_count {target.inst_count} of obj_id {target.obj_id}, but image "
                   f"{target.im_id} of scene {target.scene_id} annotates {have}")
