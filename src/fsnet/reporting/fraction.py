"""The paper's data-fraction study: pose metrics against the percentage of training images used, one line with
and one without the online deformation (mean ± std over seeds)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from fsnet.reporting.collect import RunResult
from fsnet.reporting.tables import Table, cell

FRACTION_METRICS: tuple[str, ...] = ("IoU50", "10deg10cm")


def fraction_groups(runs: Sequence[RunResult]) -> dict[tuple[bool, float], list[RunResult]]:
    """Pose runs grouped by (deformation on, train fraction), sorted."""
    groups: dict[tuple[bool, float], list[RunResult]] = {}
    for r in runs:
        if "pose" in r.metrics and r.deform is not None:
            groups.setdefault((r.deform, r.train_fraction), []).append(r)
    return dict(sorted(groups.items()))


def fraction_table(runs: Sequence[RunResult], iou_mode: str = "exact") -> Table:
    """One row per (deformation, fraction): the metrics of :data:`FRACTION_METRICS` and the number of runs."""
    header = ("DEF", "train %", *FRACTION_METRICS, "runs")
    rows, cells = [], []
    for (deform, fraction), group in fraction_groups(runs).items():
        values = [cell(group, iou_mode, key) for key in FRACTION_METRICS]
        rows.append(("yes" if deform else "no", f"{100 * fraction:g}", *(v.text() for v in values),
                     str(len(group))))
        cells.append((None, None, *values, None))
    return Table(header, tuple(rows), tuple(cells))


def fraction_figure(runs: Sequence[RunResult], path: str | Path, iou_mode: str = "exact") -> Path:
    """Write the figure (one panel per metric of :data:`FRACTION_METRICS`) as PNG; returns its path.

    Raises:
        ValueError: no pose run with a known deformation switch.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = fraction_groups(runs)
    if not groups:
        raise ValueError("no pose runs with a train fraction and deformation switch to plot")
    fig, axes = plt.subplots(1, len(FRACTION_METRICS), figsize=(5 * len(FRACTION_METRICS), 3.8), squeeze=False)
    for ax, key in zip(axes[0], FRACTION_METRICS, strict=True):
        for deform, label, style in ((True, "FS-Net", "o-"), (False, "w/o DEF", "s--")):
            points = [(100 * f, cell(g, iou_mode, key)) for (d, f), g in groups.items() if d == deform]
            points = [(x, c) for x, c in points if c.mean is not None]
            if not points:
                continue
            xs = [x for x, _ in points]
            ys = [c.mean for _, c in points]
            errs = [c.std or 0.0 for _, c in points]
            ax.errorbar(xs, ys, yerr=errs, fmt=style, capsize=3, label=label)
        ax.set_xlabel("training images used (%)")
        ax.set_ylabel(f"{key} AP (%), {iou_mode} IoU" if key.startswith("IoU") else f"{key} AP (%)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

