"""The ``metrics.json`` every fsnet-train run writes into its run folder after its test.

Pose runs: the NOCS metric document of ``fsnet-score`` (:mod:`fsnet.metrics.metrics_document`, both IoU modes;
on instance-level BOP data the ADD(-S) document of ``fsnet-score --bop`` instead), ``"residual_error"``
(:class:`fsnet.metrics.residual_error.ResidualError`: translation and size error per class, cm) and
``"reconstruction"`` (:class:`fsnet.metrics.reconstruction.ReconstructionError` per class, 10^-3 m^2).
Residual runs (:class:`fsnet.models.residual_module.ResidualModule`): ``"residual_error"``, and the pose document
when a shape checkpoint gave them rotations. Both are the module's ``metrics_document()``.
Detector runs: ``"detection"`` (COCO box mAP: ``map``, ``map_50``, ``map_75``, ``per_class``). Both add::

    "run": {"experiment", "switches" (pose runs: 3DGC / DEF / OPR / DR), "seed", "data_root", "train_fraction",
            "max_epochs", "epochs_trained", "wall_time_s", "git_commit", "checkpoint_tested", "overrides"},
    "val": {"monitor", "best", "best_checkpoint"}

``val.best`` is the validation score that chose the tested checkpoint (``test_ckpt=best``); runs are compared
by their test numbers, never chosen by them.
"""

from __future__ import annotations

import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fsnet.reporting.ablation import ablation_switches
from fsnet.utils.atomic import atomic_write_json

METRICS_FILE = "metrics.json"


def git_commit(where: Path | None = None) -> str:
    """The commit of the code that ran (``<hash>-dirty`` with uncommitted changes), or ``unknown``."""
    where = where or Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=where,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head}-dirty" if dirty else head


def _float(value: Any) -> float | None:
    try:
        return None if value is None else float(value)
    except (TypeError, ValueError):
        return None


def run_document(cfg: Mapping[str, Any], module: Any, trainer: Any, checkpoint_tested: str | None,
                 wall_time_s: float, overrides: list[str] | None = None) -> dict[str, Any]:
    """The run's metrics document (module docstring) from its resolved config and the tested module.

    Args:
        cfg: the resolved run config (plain containers).
        module: the LightningModule after ``trainer.test`` (FSNetModule, ResidualModule or DetectorModule).
        trainer: the Trainer (its checkpoint callback names the best validation score).
        checkpoint_tested: the weights the test used (None: the final weights in memory).
        wall_time_s: seconds from the start of the run to the end of the test.
        overrides: the command line's Hydra overrides.
    """
    from fsnet.inference.checkpoint import module_kind

    if hasattr(module, "metrics_document"):  # FS-Net's modules: the pose metric, the residual errors
        doc = module.metrics_document("test")
        switches = ablation_switches(cfg) if module_kind(type(module)) == "pose" else None
    else:
        table = module.last_results["test"]["table"]
        doc = {"detection": {"map": table["map"], "map_50": table["map_50"], "map_75": table["map_75"],
                             "per_class": {name: {"map_50": ap50, "map": ap}
                                           for name, (ap50, ap) in table["per_class"].items()}}}
        switches = None
    callback = getattr(trainer, "checkpoint_callback", None)
    data = cfg["data"]
    doc["run"] = {
        "experiment": cfg.get("task_name"), "switches": switches, "seed": cfg.get("seed"),
        "data_root": str(data.get("root")), "train_fraction": data.get("train_fraction"),
        "max_epochs": cfg["trainer"].get("max_epochs"), "epochs_trained": int(trainer.current_epoch),
        "wall_time_s": round(float(wall_time_s), 1), "git_commit": git_commit(),
        "checkpoint_tested": checkpoint_tested or "final weights", "overrides": list(overrides or []),
    }
    doc["val"] = {"monitor": getattr(callback, "monitor", None),
                  "best": _float(getattr(callback, "best_model_score", None)),
                  "best_checkpoint": getattr(callback, "best_model_path", "") or None}
    return doc


def write_run_metrics(output_dir: str | Path, document: Mapping[str, Any]) -> Path:
    """Write ``output_dir/metrics.json`` atomically; returns its path."""
    path = Path(output_dir) / METRICS_FILE
    atomic_write_json(path, document)
    return path


def tested_checkpoint(run_dir: str | Path) -> Path:
    """The checkpoint a finished run tested (its ``metrics.json``'s ``run.checkpoint_tested``, when that file is
    still there), else the run's ``checkpoints/last.ckpt``."""
    import json

    run_dir = Path(run_dir)
    metrics = run_dir / METRICS_FILE
    if metrics.is_file():
        tested = json.loads(metrics.read_text()).get("run", {}).get("checkpoint_tested")
        if tested and Path(tested).is_file():
            return Path(tested)
    return run_dir / "checkpoints" / "last.ckpt"
