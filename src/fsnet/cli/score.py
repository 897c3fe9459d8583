"""``fsnet-score``: evaluate published NOCS-format result files with the project's metric.

Accepts per-image pickles (loaded with the restricted unpickler), JSON files holding a list of per-image
dicts (or one dict), and folders of either. Prints the headline table and writes ``metrics.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fsnet.constants import CATEGORIES
from fsnet.metrics.nocs_map import (
    IOU_MODES,
    PRED_KEYS,
    ROW_NAMES,
    TARGET_KEYS,
    NocsPoseMAP,
    check_image,
    format_table,
    headline,
)
from fsnet.utils.atomic import atomic_write_json
from fsnet.utils.safe_pickle import safe_load

RESULT_SUFFIXES: tuple[str, ...] = (".pkl", ".pickle", ".json")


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


def iter_images(files: Sequence[Path]) -> Iterator[tuple[str, dict, dict]]:
    """Yield ``(where, preds, targets)`` for every image, validated; errors name file, image and field."""
    for path in files:
        for k, image in enumerate(load_result_file(path)):
            where = f"{path}: image {k}"
            preds = check_image(image, PRED_KEYS, where, prefix="pred_")
            targets = check_image(image, TARGET_KEYS, where, prefix="gt_")
            yield where, preds, targets


def _json_ready(values: np.ndarray | float | list):
    """NaN -> None, numpy -> lists, so the JSON stays standard."""
    if isinstance(values, float):
        return None if math.isnan(values) else values
    array = np.asarray(values, dtype=np.float64)
    return [_json_ready(v) for v in array.tolist()] if array.ndim else _json_ready(float(array))


def metrics_document(result: dict, iou_mode: str, num_images: int) -> dict:
    """The ``metrics.json`` content: headline, full curves, IoU mode."""
    table = headline(result)
    iou_ap, pose_ap = result["iou_ap"].numpy(), result["pose_ap"].numpy()
    return {
        "iou_mode": iou_mode,
        "num_images": num_images,
        "headline": {k: {name: _json_ready(v) for name, v in row.items()} for k, row in table.items()},
        "curves": {
            "iou": {"thresholds": result["iou_thresholds"].tolist(),
                    "ap": {name: _json_ready(iou_ap[i]) for i, name in enumerate(ROW_NAMES)}},
            "pose": {"degrees": result["degree_thresholds"].tolist(),
                     "shifts_cm": result["shift_thresholds_cm"].tolist(),
                     "ap": {name: _json_ready(pose_ap[i]) for i, name in enumerate(ROW_NAMES)}},
        },
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fsnet-score", description="Score NOCS-format pose results (per-image pickles, JSON, or folders).")
    parser.add_argument("results", nargs="+", help="result files or folders")
    parser.add_argument("--iou", choices=IOU_MODES, default="nocs_legacy",
                        help="3D IoU: the published NOCS function (default), axis-aligned, or exact")
    parser.add_argument("--out", type=Path, default=Path("metrics.json"), help="where to write the metrics")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    metric = NocsPoseMAP(iou_mode=args.iou)
    try:
        files = find_result_files(args.results)
        count = 0
        for _, preds, targets in tqdm(iter_images(files), desc="reading results", unit="image",
                                      disable=None, file=sys.stderr):
            metric.update([preds], [targets])
            count += 1
        if count == 0:
            raise ValueError("no images in the given result files")
    except ValueError as err:
        print(f"fsnet-score: error: {err}", file=sys.stderr)
        return 2
    result = metric.compute()
    document = metrics_document(result, args.iou, count)
    print(f"{count} images, {len(files)} file(s), IoU mode {args.iou}; AP in percent "
          f"(classes: {', '.join(CATEGORIES)})")
    print(format_table(headline(result)))
    atomic_write_json(args.out, document)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
