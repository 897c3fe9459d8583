"""Checking frames of the NOCS layout: files, image sizes and dtypes, and agreement of mask, meta and label.

``fsnet-data check`` reports what :func:`check_frame` finds; the writer refuses frames for which
:func:`consistency_problems` reports anything.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fsnet.constants import MASK_BACKGROUND, NUM_CATEGORIES
from fsnet.formats.images import decode_color, decode_depth, decode_mask, read_png
from fsnet.formats.nocs.coord import decode_coord
from fsnet.formats.nocs.labels import DEFAULT_ROT_TOL, label_problems
from fsnet.formats.nocs.layout import REQUIRED_FILES, SPLITS, NocsFrame
from fsnet.formats.nocs.meta import MetaEntry
from fsnet.geometry.boxes import box_2d_from_mask
from fsnet.utils.safe_pickle import UnsafePickleError, safe_loads

DEFAULT_BBOX_TOL_PX = 5
"""How far (pixels) a label box may lie from its mask's extent before ``check`` reports it."""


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
        extent = list(box_2d_from_mask(mask == iid))
        box = np.asarray(label["bboxes"])[i].astype(np.int64).tolist()
        off = int(np.abs(np.subtract(box, extent)).max())
        if off > bbox_tol:
            problems.append(("label", f"bboxes[{i}] = {box} is {off} px from the mask extent {extent} of "
                                      f"instance {iid} (tolerance {bbox_tol} px)"))
    return problems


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
