"""The paper's reconstruction table (Table 4): the Chamfer distance of the reconstructed observed points per
class, one row per experiment (mean ± std over its runs), in ``metrics.json``'s unit of 10^-3 m^2."""

from __future__ import annotations

from collections.abc import Sequence

from fsnet.metrics.per_class_mean import MEAN
from fsnet.reporting.ablation import ABLATION_ROWS, experiment_order
from fsnet.reporting.collect import RunResult
from fsnet.reporting.tables import Cell, Table


def reconstruction_table(runs: Sequence[RunResult], iou_mode: str = "exact") -> Table:
    """One row per experiment whose runs report a reconstruction error: the ablation rows first in the paper's
    order, then the others by name; one column per class (in the order the runs list them), then the mean.

    Args:
        runs: finished runs (those without ``"reconstruction"``, e.g. detector runs or rows without OPR that
            report nothing, are left out).
        iou_mode: unused (the table has no IoU); accepted so that every layout is called alike.
    """
    del iou_mode
    groups: dict[str, list[RunResult]] = {}
    classes: list[str] = []
    for r in runs:
        errors = r.metrics.get("reconstruction") or {}
        if not errors:
            continue
        groups.setdefault(r.experiment, []).append(r)
        classes += [name for name in errors if name != MEAN and name not in classes]
    header = ("experiment", *classes, MEAN, "runs")
    rows, cells = [], []
    for name in experiment_order(groups):
        group = groups[name]
        values = [Cell(tuple(v for r in group if (v := r.metrics["reconstruction"].get(key)) is not None))
                  for key in (*classes, MEAN)]
        rows.append((ABLATION_ROWS.get(name, name), *(v.text(digits=2) for v in values), str(len(group))))
        cells.append((None, *values, None))
    return Table(header, tuple(rows), tuple(cells))
