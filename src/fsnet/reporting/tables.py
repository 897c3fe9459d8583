"""The tables of ``fsnet-report``: the paper's ablation layout and one line per run, as Markdown, CSV and LaTeX.

Values are AP in percent (the reconstruction layout: 10^-3 m^2); a row with several runs (seeds) shows mean ±
sample standard deviation.
"""

from __future__ import annotations

import csv
import io
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

from fsnet.reporting.ablation import ABLATION_ROWS, SWITCHES, experiment_order
from fsnet.reporting.collect import RunResult

ABLATION_METRICS: tuple[str, ...] = ("IoU50", "IoU75", "5deg5cm", "10deg5cm", "10deg10cm")
"""The columns of the ablation table (the paper's Table 3 has IoU50 and 10deg10cm; the others add detail)."""


@dataclass(frozen=True)
class Cell:
    """Mean and spread of one value over runs (percent); ``n`` runs contributed."""

    values: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.values) if self.values else None

    @property
    def std(self) -> float | None:
        return statistics.stdev(self.values) if len(self.values) > 1 else None

    def text(self, pm: str = "±", digits: int = 1) -> str:
        if self.mean is None:
            return "-"
        return f"{self.mean:.{digits}f}" if self.std is None else f"{self.mean:.{digits}f} {pm} {self.std:.{digits}f}"


def cell(runs: Sequence[RunResult], iou_mode: str, key: str, row: str = "mean") -> Cell:
    """The runs' headline metric in percent (runs without it are left out)."""
    return Cell(tuple(100.0 * v for r in runs if (v := r.headline(iou_mode, key, row)) is not None))


@dataclass(frozen=True)
class Table:
    """A header and rows of strings, rendered by :func:`to_markdown`, :func:`to_csv`, :func:`to_latex`."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    cells: tuple[tuple[Cell | None, ...], ...] = ()  # the numbers behind the rows (for CSV and tests)


def ablation_table(runs: Sequence[RunResult], iou_mode: str = "exact") -> Table:
    """The paper's Table 3 layout: one row per ablation experiment present, in the paper's order."""
    header = ("Method", *SWITCHES, *ABLATION_METRICS, "runs")
    rows, cells = [], []
    for name, label in ABLATION_ROWS.items():
        group = [r for r in runs if r.experiment == name]
        if not group:
            continue
        switches = group[0].metrics["run"].get("switches") or {}
        values = [cell(group, iou_mode, key) for key in ABLATION_METRICS]
        rows.append((label, *("yes" if switches.get(s) else "no" for s in SWITCHES),
                     *(v.text() for v in values), str(len(group))))
        cells.append((None, *(None for _ in SWITCHES), *values, None))
    return Table(header, tuple(rows), tuple(cells))


RESIDUAL_METRICS: dict[str, str] = {"translation_error_cm": "t error cm", "size_error_cm": "size error cm"}
"""``metrics.json``'s ``"residual_error"`` entries (mean over classes, cm) and their column names."""


def residual_cell(runs: Sequence[RunResult], key: str) -> Cell:
    """The runs' mean residual error ``key`` of :data:`RESIDUAL_METRICS` in cm (runs without it are left out)."""
    return Cell(tuple(v for r in runs
                      if (v := ((r.metrics.get("residual_error") or {}).get(key) or {}).get("mean")) is not None))


def experiments_table(runs: Sequence[RunResult], iou_mode: str = "exact") -> Table:
    """One row per experiment (``task_name``) of pose runs, mean ± std over its runs: the ablation metrics and the
    translation and size errors; the ablation rows first in the paper's order, then the others by name. For
    comparisons outside the paper's table (e.g. ``two_stage`` against ``med5``)."""
    groups: dict[str, list[RunResult]] = {}
    for r in runs:
        if "pose" in r.metrics:
            groups.setdefault(r.experiment, []).append(r)
    header = ("experiment", *ABLATION_METRICS, *RESIDUAL_METRICS.values(), "runs")
    rows, cells = [], []
    for name in experiment_order(groups):
        group = groups[name]
        values = [cell(group, iou_mode, key) for key in ABLATION_METRICS]
        values += [residual_cell(group, key) for key in RESIDUAL_METRICS]
        rows.append((ABLATION_ROWS.get(name, name), *(v.text() for v in values), str(len(group))))
        cells.append((None, *values, None))
    return Table(header, tuple(rows), tuple(cells))


def runs_table(runs: Sequence[RunResult], iou_mode: str = "exact") -> Table:
    """One line per run: where, what, and its headline numbers."""
    header = ("run", "experiment", "seed", "train %", "DEF", "epochs", "wall min", "IoU50", "IoU75", "10deg10cm",
              "val best")
    rows, cells = [], []
    for r in runs:
        run = r.metrics["run"]
        values = [cell([r], iou_mode, key) for key in ("IoU50", "IoU75", "10deg10cm")]
        if "detection" in r.metrics:  # detector runs: box mAP@0.5 in the IoU50 column
            values = [Cell((100.0 * r.metrics["detection"]["map_50"],)), Cell(()), Cell(())]
        best = r.metrics.get("val", {}).get("best")
        rows.append((str(r.path), r.experiment, str(r.seed), f"{100 * r.train_fraction:g}",
                     "-" if r.deform is None else ("yes" if r.deform else "no"), str(run.get("epochs_trained")),
                     f"{run.get('wall_time_s', 0) / 60:.1f}", *(v.text() for v in values),
                     "-" if best is None else f"{best:.2f}"))
        cells.append((None,) * 7 + tuple(values) + (None,))
    return Table(header, tuple(rows), tuple(cells))


def to_markdown(table: Table) -> str:
    lines = ["| " + " | ".join(table.header) + " |", "| " + " | ".join("---" for _ in table.header) + " |"]
    lines += ["| " + " | ".join(row) + " |" for row in table.rows]
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    """CSV with the means and standard deviations in their own columns (numbers, not ``a ± b`` strings)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    numeric = [i for i in range(len(table.header)) if any(c and c[i] is not None for c in table.cells)]
    header = []
    for i, name in enumerate(table.header):
        header += [f"{name} mean", f"{name} std"] if i in numeric else [name]
    writer.writerow(header)
    for row, cells in zip(table.rows, table.cells or [()] * len(table.rows), strict=True):
        line = []
        for i, text in enumerate(row):
            if i in numeric:
                c = cells[i]
                line += ["" if c is None or c.mean is None else f"{c.mean:.2f}",
                         "" if c is None or c.std is None else f"{c.std:.2f}"]
            else:
                line.append(text)
        writer.writerow(line)
    return out.getvalue()


def _latex_escape(text: str) -> str:
    return text.replace("\\", r"\textbackslash{}").replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")


def to_latex(table: Table) -> str:
    """A ``tabular`` (booktabs rules), ± as ``$\\pm$``."""
    cols = "l" + "c" * (len(table.header) - 1)
    lines = [rf"\begin{{tabular}}{{{cols}}}", r"\toprule",
             " & ".join(_latex_escape(h) for h in table.header) + r" \\", r"\midrule"]
    for row in table.rows:
        lines.append(" & ".join(_latex_escape(v).replace("±", r"$\pm$") for v in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"
