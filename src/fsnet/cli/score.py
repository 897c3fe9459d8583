"""``fsnet-score``: evaluate published NOCS-format result files with the project's metric.

Accepts per-image pickles (loaded with the restricted unpickler), JSON files holding a list of per-image
dicts (or one dict), and folders of either (:mod:`fsnet.formats.nocs_results`). Prints the headline table of
every IoU mode asked for (default: ``nocs_legacy`` and ``exact``) and writes ``metrics.json``
(:func:`fsnet.metrics.metrics_document.metrics_document`).

With ``--bop ROOT`` it scores a BOP results CSV against the BOP data set at ROOT with ADD(-S) instead
(:mod:`fsnet.cli.score_bop`)::

    fsnet-score --bop data/lm results.csv [--targets test_targets_bop19.json] [--objects 1 2 4] [--out metrics.json]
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
    parser.add_argument("--bop", type=Path, metavar="ROOT",
                        help="score one BOP results CSV (scene_id,im_id,obj_id,score,R,t,time) against the BOP data "
                        "set at ROOT with ADD(-S) accuracy per object")
    parser.add_argument("--targets", type=Path, help="with --bop: the targets file (default: ROOT's "
                        "test_targets_bop19.json, else every annotated test instance)")
    parser.add_argument("--split", default="test", help="with --bop: the split folder of the targets (default test)")
    parser.add_argument("--objects", type=int, nargs="+", metavar="OBJ_ID",
                        help="with --bop: score only the targets of these object ids (default: every target)")
    return parser


def main_bop(args: argparse.Namespace) -> int:
    """``fsnet-score --bop``: print and write the ADD(-S) document; nothing is written on error."""
    from fsnet.cli.score_bop import score_bop
    from fsnet.metrics.add_accuracy import format_add_table

    if len(args.results) != 1:
        print(f"fsnet-score: error: --bop takes one results CSV, got {len(args.results)}", file=sys.stderr)
        return 2
    try:
        document = score_bop(args.bop, args.results[0], args.targets, args.split, args.objects)
    except (ValueError, FileNotFoundError) as err:
        print(f"fsnet-score: error: {err}", file=sys.stderr)
        return 2
    print(f"{sum(document['num_targets'].values())} targets, {document['num_estimates']} estimates; ADD(-S) "
          f"accuracy (error < {document['threshold']:g} x diameter) and AUC up to 10 cm, percent")
    print(format_add_table(document))
    atomic_write_json(args.out, document)
    print(f"wrote {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.bop is not None:
        return main_bop(args)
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
