"""Writing the NOCS layout: frames and split lists, atomically and deterministically.

Every file appears atomically (:mod:`fsnet.utils.atomic`) and the label pickle of a frame is written last,
so a frame is complete if and only if its label file exists. Writes are deterministic byte for byte (fixed
PNG compression, fixed pickle protocol, canonical label dtypes).
"""

from __future__ import annotations

import pickle
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet.formats.images import encode_png
from fsnet.formats.nocs.check import DEFAULT_BBOX_TOL_PX, consistency_problems
from fsnet.formats.nocs.coord import encode_coord
from fsnet.formats.nocs.labels import canonical_label, label_problems
from fsnet.formats.nocs.layout import SUBSET_DIR, NocsFrame, check_split, relative_frame_parts
from fsnet.formats.nocs.meta import format_meta, parse_meta
from fsnet.utils.atomic import atomic_write_bytes, atomic_write_files
from fsnet.utils.safe_pickle import UnsafePickleError, safe_loads

PICKLE_PROTOCOL = 4
"""Protocol of the label pickles (fixed so that writes are deterministic)."""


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
        frame_prefix: e.g. ``ROOT/Real/train/scene_1/0000`` (see :func:`.layout.frame_prefix`); folders are
            created.
        color_rgb: (H, W, 3) uint8 RGB.
        depth_mm: (H, W) uint16 millimetres.
        mask: (H, W) uint8 instance ids, 255 = background.
        coord_model: (H, W, 3) float model coordinates in [-0.5, 0.5] (NaN = background), or None to
            write no NOCS map (an old one is removed).
        meta: ``(instance_id, class_id, model_name)`` per instance, visible or not.
        label: the label dict (see :meth:`.layout.NocsFrame.load_label`); size, poses and handle_visibility are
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
    label_bytes = pickle.dumps(canonical_label(label), protocol=PICKLE_PROTOCOL)
    try:
        safe_loads(label_bytes)
    except UnsafePickleError as err:
        raise ValueError(f"label: holds objects the restricted unpickler refuses ({err})") from None

    frame = NocsFrame(prefix)
    items = [
        (frame.color_path, encode_png(np.ascontiguousarray(color_rgb[..., ::-1]))),
        (frame.depth_path, encode_png(depth_mm)),
        (frame.mask_path, encode_png(mask)),
    ]
    if coord_model is not None:
        items.append((frame.coord_path, encode_png(encode_coord(coord_model))))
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
    check_split(split)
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
        lines.append("/".join(relative_frame_parts(name, "frames")) + "\n")
    return atomic_write_bytes(real_dir / f"{split}_list.txt", "".join(lines).encode("utf-8"))

