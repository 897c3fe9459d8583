"""AP curves of the NOCS pose metric, drawn as the NOCS evaluation plots them: AP against the 3D IoU
threshold, against the rotation threshold and against the translation threshold, per class and mean."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fsnet.utils.atomic import atomic_write_bytes


def plot_ap_curves(document: Mapping, path: str | Path) -> Path:
    """Write ``curves.png`` from a ``metrics.json`` document: one row of three panels per IoU mode.

    Panels: AP against the IoU threshold (0..1); AP against the rotation threshold (0..60 degrees, any
    translation); AP against the translation threshold (0..10 cm, any rotation). One line per class, the mean
    thick and black. Undefined values (a class without ground truth) are left out.

    Args:
        document: the dict of :func:`fsnet.metrics.metrics_document.metrics_document`.
        path: the PNG to write (atomically).

    Returns:
        The path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = list(document["pose"])
    fig, axes = plt.subplots(len(modes), 3, figsize=(13.5, 3.8 * len(modes)), squeeze=False)
    for row, mode in zip(axes, modes, strict=True):
        curves = document["pose"][mode]["curves"]
        degrees = np.asarray(curves["pose"]["degrees"][:-1])  # the last entry is the "any rotation" sentinel
        shifts = np.asarray(curves["pose"]["shifts_cm"][:-1])
        iou = np.asarray(curves["iou"]["thresholds"])
        for name, ap_iou in curves["iou"]["ap"].items():
            ap_pose = np.asarray([[np.nan if v is None else v for v in r] for r in curves["pose"]["ap"][name]],
                                 dtype=np.float64)
            ap_iou = np.asarray([np.nan if v is None else v for v in ap_iou], dtype=np.float64)
            style = {"color": "black", "linewidth": 2.2} if name == "mean" else {"linewidth": 1.2}
            row[0].plot(iou, 100 * ap_iou, label=name, **style)
            row[1].plot(degrees, 100 * ap_pose[:-1, -1], label=name, **style)
            row[2].plot(shifts, 100 * ap_pose[-1, :-1], label=name, **style)
        for ax, title, xlabel in zip(row, ("3D IoU", "rotation", "translation"),
                                     ("IoU threshold", "rotation error threshold (degrees)",
                                      "translation error threshold (cm)"), strict=True):
            ax.set_title(f"{title} ({mode})")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("AP (%)")
            ax.set_ylim(0, 100)
            ax.grid(alpha=0.3)
        row[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return atomic_write_bytes(path, buffer.getvalue())
