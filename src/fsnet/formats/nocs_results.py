"""NOCS-format pose result files, as the published NOCS evaluation reads them.

A result file holds per-image dicts with the predictions as ``pred_<key>`` and the ground truth as
``gt_<key>`` fields (``pred_RTs (N, 4, 4)``, ``gt_class_ids (M,)``, ...; the keys and their checks belong
to the metric, :data:`fsnet.metrics.nocs_map.PRED_KEYS` and ``TARGET_KEYS``). A pickle (loaded with the
restricted unpickler) holds one image; a JSON file holds one image dict or a list of them.

Writing (:func:`result_image`, :func:`write_result_file`): one pickle per image,
``results_<split>_<scene>_<frame>.pkl``, with :data:`RESULT_KEYS` and the scale convention of NOCS-REAL's own
ground truth for predictions and ground truth alike (:func:`scaled_poses`): ``RTs = [s R | t]`` with
``s = |size|`` (the box diagonal, metres) and ``scales = size / s`` (extents of unit diagonal), so the box is
``RTs`` applied to the corners of ``scales`` and ``R = sR / cbrt(det(sR))``, which is how ``fsnet-score``, the
NOCS and the object-deformnet / SPD evaluation scripts read them.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path, PurePosixPath

import numpy as np

from fsnet.utils.atomic import atomic_write_bytes
from fsnet.utils.safe_pickle import safe_load, safe_loads

RESULT_SUFFIXES: tuple[str, ...] = (".pkl", ".pickle", ".json")
"""File name endings (any case) taken as result files when a folder is searched."""
PRED_PREFIX = "pred_"
"""Prefix of the prediction fields of an image dict."""
GT_PREFIX = "gt_"
"""Prefix of the ground-truth fields of an image dict."""
RESULT_KEYS: tuple[str, ...] = (
    "gt_class_ids", "gt_bboxes", "gt_RTs", "gt_scales", "gt_handle_visibility",
    "pred_class_ids", "pred_bboxes", "pred_scores", "pred_RTs", "pred_scales", "image_path",
)
"""The keys of a written result image (those of the public NOCS / object-deformnet evaluation)."""
RESULT_PICKLE_PROTOCOL = 2
"""Protocol of the written result pickles (readable by every Python the NOCS-family scripts run on)."""


def find_result_files(inputs: Sequence[str | Path]) -> list[Path]:
    """Expand files and folders (searched recursively, sorted) into result files."""
    files: list[Path] = []
    for item in map(Path, inputs):
        if item.is_dir():
            found = sorted(p for p in item.rglob("*") if p.suffix.lower() in RESULT_SUFFIXES and p.is_file())
            if not found:
                raise ValueError(f"{item}: folder holds no result files ({', '.join(RESULT_SUFFIXES)})")
            files.extend(found)
        elif item.is_file():
            files.append(item)
        else:
            raise ValueError(f"{item}: no such file or folder")
    return files


def load_result_file(path: Path) -> list[dict]:
    """The per-image dicts of one result file (a pickle holds one image; JSON one dict or a list)."""
    if path.suffix.lower() == ".json":
        try:
            content = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: unreadable JSON ({err})") from None
    else:
        try:
            content = safe_load(path)
        except Exception as err:  # noqa: BLE001 - any failure to read is reported with the file name
            raise ValueError(str(err) if str(path) in str(err) else f"{path}: {err}") from None
    images = [content] if isinstance(content, dict) else content
    if not isinstance(images, list) or not all(isinstance(im, dict) for im in images):
        raise ValueError(f"{path}: expected a per-image dict or a list of them, got {type(content).__name__}")
    return images


def iter_images(files: Sequence[Path]) -> Iterator[tuple[str, dict]]:
    """Yield ``(where, image)`` for every image of the files, in order; ``where`` (``"<file>: image <k>"``)
    is what errors about that image should start with. The fields are not validated here."""
    for path in files:
        for k, image in enumerate(load_result_file(path)):
            yield f"{path}: image {k}", image


def scaled_poses(R: np.ndarray, t: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The result-file convention of poses and box sizes.

    Args:
        R: (N, 3, 3) rotations; t: (N, 3) translations, metres; size: (N, 3) box side lengths, metres.

    Returns:
        ``RTs (N, 4, 4)`` float32 ``[s R | t; 0 0 0 1]`` with ``s = |size|``, and ``scales (N, 3)`` float32
        ``size / s``: the same box (``RTs`` applied to the corners of ``scales``).

    Example:
        >>> RT, scales = scaled_poses(np.eye(3)[None], np.array([[0.0, 0.0, 1.0]]), np.array([[0.3, 0.4, 1.2]]))
        >>> round(float(RT[0, 0, 0]), 4), [round(float(v), 4) for v in scales[0]], RT[0, :3, 3].tolist()
        (1.3, [0.2308, 0.3077, 0.9231], [0.0, 0.0, 1.0])
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(size, dtype=np.float64).reshape(-1, 3)
    if not len(R) == len(t) == len(size):
        raise ValueError(f"R, t, size: expected one row per object, got {len(R)}, {len(t)}, {len(size)}")
    s = np.linalg.norm(size, axis=1)
    if (s <= 0).any():
        raise ValueError("size: every box needs a positive size")
    RT = np.zeros((len(R), 4, 4))
    RT[:, :3, :3] = R * s[:, None, None]
    RT[:, :3, 3] = t
    RT[:, 3, 3] = 1.0
    return RT.astype(np.float32), (size / s[:, None]).astype(np.float32)


def result_image(image_path: str, gt: Mapping[str, np.ndarray], pred: Mapping[str, np.ndarray]) -> dict:
    """One image's result dict (:data:`RESULT_KEYS`), numpy arrays of the NOCS scripts' dtypes.

    Args:
        image_path: the frame, as the NOCS scripts name it (fsnet: ``Real/test/scene_1/0000``, relative to the
            dataset root).
        gt: ``class_ids (G,)`` 1..6, ``bboxes (G, 4)`` ``[y1, x1, y2, x2]``, ``R (G, 3, 3)``, ``t (G, 3)`` m,
            ``size (G, 3)`` metric side lengths, ``handle_visibility (G,)``.
        pred: ``class_ids (P,)``, ``bboxes (P, 4)``, ``scores (P,)``, ``R``, ``t``, ``size`` as for ``gt``.
    """
    out: dict = {"image_path": str(image_path)}
    for prefix, part in ((GT_PREFIX, gt), (PRED_PREFIX, pred)):
        n = len(np.asarray(part["class_ids"]).reshape(-1))
        RT, scales = scaled_poses(part["R"], part["t"], part["size"]) if n else (np.zeros((0, 4, 4), np.float32),
                                                                                np.zeros((0, 3), np.float32))
        out[prefix + "class_ids"] = np.asarray(part["class_ids"], dtype=np.int32).reshape(n)
        out[prefix + "bboxes"] = np.asarray(part["bboxes"], dtype=np.int32).reshape(n, 4)
        out[prefix + "RTs"] = RT
        out[prefix + "scales"] = scales
    out["gt_handle_visibility"] = np.asarray(gt["handle_visibility"], dtype=np.int32).reshape(-1)
    out["pred_scores"] = np.asarray(pred["scores"], dtype=np.float32).reshape(-1)
    return {key: out[key] for key in RESULT_KEYS}


def result_file_name(frame: str) -> str:
    """``results_<split>_<scene>_<frame>.pkl`` of a frame name such as ``test/scene_1/0000``."""
    parts = PurePosixPath(frame.replace("\\", "/")).parts
    if not parts or any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"frame: expected a name like 'test/scene_1/0000', got {frame!r}")
    return "results_" + "_".join(parts) + ".pkl"


def write_result_file(path: str | Path, image: Mapping) -> Path:
    """Write one image's result dict as a pickle, atomically (checked to load with the restricted unpickler)."""
    data = pickle.dumps(dict(image), protocol=RESULT_PICKLE_PROTOCOL)
    safe_loads(data)  # what is written must be readable the safe way
    return atomic_write_bytes(path, data)
