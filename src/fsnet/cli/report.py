"""``fsnet-report``: collect finished runs (``metrics.json`` + the saved Hydra config) into the paper's tables.

Examples::

    fsnet-report logs/med5/multiruns/2026-12-18_10-00-00 --layout ablation --out results/ablation
    fsnet-report logs/data_fraction --layout fraction --metric exact --out results/fraction
    fsnet-report logs/two_stage --layout experiments --out results/two_stage
    fsnet-report logs/ablation --layout reconstruction --out results/reconstruction
    fsnet-report logs --layout runs --out /tmp/runs

Writes ``<layout>.md``, ``<layout>.csv``, ``<layout>.tex`` (and ``fraction.png`` for the fraction layout) into
``--out`` and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fsnet.utils.atomic import atomic_write_bytes

LAYOUTS = ("ablation", "experiments", "fraction", "reconstruction", "runs")
METRIC_MODES = ("exact", "nocs_legacy")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fsnet-report", description=__doc__.split("\n\n")[0])
    parser.add_argument("logdirs", nargs="+", help="run folders, multirun folders, or folders above them")
    parser.add_argument("--layout", choices=LAYOUTS, default="ablation")
    parser.add_argument("--metric", choices=METRIC_MODES, default="exact", help="the 3D IoU mode of the tables")
    parser.add_argument("--out", type=Path, required=True, help="folder for the tables (and the figure)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from fsnet.reporting.collect import collect_runs
    from fsnet.reporting.fraction import fraction_figure, fraction_table
    from fsnet.reporting.reconstruction import reconstruction_table
    from fsnet.reporting.tables import (
        ablation_table,
        experiments_table,
        runs_table,
        to_csv,
        to_latex,
        to_markdown,
    )

    args = build_parser().parse_args(argv)
    try:
        runs = collect_runs(args.logdirs)
        table = {"ablation": ablation_table, "experiments": experiments_table, "fraction": fraction_table,
                 "reconstruction": reconstruction_table, "runs": runs_table}[args.layout](
            runs, args.metric)
        if not table.rows:
            raise ValueError(f"none of the {len(runs)} runs found fits the {args.layout} layout")
        written = []
        for suffix, render in (("md", to_markdown), ("csv", to_csv), ("tex", to_latex)):
            path = args.out / f"{args.layout}.{suffix}"
            atomic_write_bytes(path, render(table).encode())
            written.append(path)
        if args.layout == "fraction":
            written.append(fraction_figure(runs, args.out / "fraction.png", args.metric))
    except ValueError as err:
        print(f"fsnet-report: error: {err}", file=sys.stderr)
        return 2
    unit = ("Chamfer distance of the observed points in 10^-3 m^2" if args.layout == "reconstruction"
            else f"{args.metric} IoU, AP in percent")
    print(f"{len(runs)} runs, layout {args.layout}, {unit} (mean ± std over runs)\n")
    print(to_markdown(table))
    print("wrote " + ", ".join(map(str, written)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
