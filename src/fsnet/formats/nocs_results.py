"""NOCS-format pose result files, as the published NOCS evaluation reads them.

A result file holds per-image dicts with the predictions as ``pred_<key>`` and the ground truth as
``gt_<key>`` fields (``pred_RTs (N, 4, 4)``, ``gt_class_ids (M,)``, ...; the keys and their checks belong
to the metric, :data:`fsnet.metrics.nocs_map.PRED_KEYS` and ``TARGET_KEYS``). A pickle (loaded with the
restricted unpickler) holds one image; a JSON file holds one image dict or a list of them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

from fsnet.utils.safe_pickle import safe_load

RESULT_SUFFIXES: tuple[str, ...] = (".pkl", ".pickle", ".json")
"""File name endings (any case) taken as result files when a folder is searched."""
PRED_PREFIX = "pred_"
"""Prefix of the prediction fields of an image dict."""
GT_PREFIX = "gt_"
"""Prefix of the ground-truth fields of an image dict."""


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
