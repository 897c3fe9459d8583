"""``fsnet-score``: evaluate published NOCS-format result files with the project's metric.

Accepts per-image pickles (loaded with the restricted unpickler), JSON files holding a list of per-image
dicts (or one dict), and folders of either (:mod:`fsnet.formats.nocs_results`). Prints the headline table of
every IoU mode asked for (default: ``nocs_legacy`` and ``exact``) and writes ``metrics.json``
(:func:`fsnet.metrics.metrics_document.metrics_document`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from fsnet.constants import CATEGORIES
from fsnet.formats.nocs_results import GT_PREFIX, PRED_PREFIX, find_result_files, iter_images
from fsnet.metrics.metrics_document import DEFAULT_IOU_MODES, metrics_document, score_images
from fsnet.metrics.nocs_map import IOU_MODES, format_table, headline
from fsnet.utils.atomic import atomic_write_json


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fsnet-score", description="Score NOCS-format pose results (per-image pickles, JSON, or folders).")
    parser.add_argument("results", nargs="+", help="result files or folders")
    parser.add_argument("--iou", choices=IOU_MODES, nargs="+", default=list(DEFAULT_IOU_MODES),
                        help="3D IoU mode(s): the published NOCS function (nocs_legacy), axis-aligned (aabb), "
                             "exact; default: nocs_legacy exact")
    parser.add_argument("--out", type=Path, default=Path("metrics.json"), help="where to write the metrics")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    modes = list(dict.fromkeys(args.iou))  # each mode once, in the given order
    try:
        files = find_result_files(args.results)
        images = tqdm(iter_images(files), desc="reading results", unit="image", disable=None, file=sys.stderr)
        results, count = score_images(images, modes, pred_prefix=PRED_PREFIX, gt_prefix=GT_PREFIX)
    except ValueError as err:
        print(f"fsnet-score: error: {err}", file=sys.stderr)
        return 2
    print(f"{count} images, {len(files)} file(s); AP in percent (classes: {', '.join(CATEGORIES)})")
    for mode, result in results.items():
        print(f"\nIoU mode {mode}\n{format_table(headline(result))}")
    atomic_write_json(args.out, metrics_document(results, count))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
