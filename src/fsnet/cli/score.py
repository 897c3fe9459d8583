"""``fsnet-score``: evaluate published NOCS-format result files with the project's metric.

Accepts per-image pickles (loaded with the restricted unpickler), JSON files holding a list of per-image
dicts (or one dict), and folders of either (:mod:`fsnet.formats.nocs_results`). Prints the headline table
and writes ``metrics.json`` (:func:`fsnet.metrics.metrics_document.metrics_document`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from fsnet.constants import CATEGORIES
from fsnet.formats.nocs_results import GT_PREFIX, PRED_PREFIX, find_result_files, iter_images
from fsnet.metrics.metrics_document import metrics_document
from fsnet.metrics.nocs_map import (
    IOU_MODES,
    PRED_KEYS,
    TARGET_KEYS,
    NocsPoseMAP,
    check_image,
    format_table,
    headline,
)
from fsnet.utils.atomic import atomic_write_json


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
        for where, image in tqdm(iter_images(files), desc="reading results", unit="image", disable=None,
                                 file=sys.stderr):
            preds = check_image(image, PRED_KEYS, where, prefix=PRED_PREFIX)
            targets = check_image(image, TARGET_KEYS, where, prefix=GT_PREFIX)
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
