"""Finding finished runs: every ``metrics.json`` under the given folders (single runs and Hydra multirun
folders alike), with the Hydra config saved beside it (``.hydra/config.yaml``). Logs are never parsed."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from fsnet.reporting.run_metrics import METRICS_FILE

HYDRA_CONFIG = Path(".hydra") / "config.yaml"


@dataclass(frozen=True)
class RunResult:
    """One finished run.

    Attributes:
        path: the run folder.
        metrics: its ``metrics.json`` (:mod:`fsnet.reporting.run_metrics`).
        experiment: ``task_name`` (``med5``, ``detector_tiny``, ...).
        seed: the run's seed.
        train_fraction: fraction of the training images used.
        deform: whether the online box-cage deformation was on.
        config: the saved Hydra config (unresolved), or None when the run folder has none.
    """

    path: Path
    metrics: dict[str, Any]
    experiment: str
    seed: int | None
    train_fraction: float
    deform: bool | None
    config: Any = field(default=None, repr=False, compare=False)

    def headline(self, iou_mode: str, key: str, row: str = "mean") -> float | None:
        """AP (fraction) of a headline metric of the pose document, or None."""
        try:
            return self.metrics["pose"][iou_mode]["headline"][key][row]
        except (KeyError, TypeError):
            return None


def _select(config: Any, key: str) -> Any:
    if config is None:
        return None
    try:
        return OmegaConf.select(config, key, throw_on_missing=False)
    except Exception:  # noqa: BLE001 - an interpolation that only resolves inside the app
        return None


def load_run(metrics_path: Path) -> RunResult:
    """The run whose ``metrics.json`` this is.

    Raises:
        ValueError: the file is not a run's metrics document (the message names it).
    """
    try:
        metrics = json.loads(metrics_path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{metrics_path}: unreadable metrics file ({err})") from None
    if not isinstance(metrics, dict) or "run" not in metrics:
        raise ValueError(f"{metrics_path}: not a run's metrics.json (no 'run' block; fsnet-score documents are "
                         "not runs)")
    run = metrics["run"]
    config_path = metrics_path.parent / HYDRA_CONFIG
    config = OmegaConf.load(config_path) if config_path.is_file() else None
    switches = run.get("switches") or {}
    deform = switches.get("DEF", _select(config, "data.augment.deform"))
    fraction = run.get("train_fraction", _select(config, "data.train_fraction"))
    return RunResult(path=metrics_path.parent, metrics=metrics,
                     experiment=str(run.get("experiment") or _select(config, "task_name")),
                     seed=run.get("seed", _select(config, "seed")),
                     train_fraction=float(1.0 if fraction is None else fraction),
                     deform=None if deform is None else bool(deform), config=config)


def collect_runs(folders: Iterable[str | Path]) -> list[RunResult]:
    """Every run under the folders, sorted by path.

    Raises:
        ValueError: a folder that does not exist or holds no run.
    """
    runs = []
    for folder in map(Path, folders):
        if not folder.exists():
            raise ValueError(f"{folder}: no such folder")
        found = [folder] if folder.is_file() else sorted(folder.rglob(METRICS_FILE))
        found = [p for p in found if p.name == METRICS_FILE]
        if not found:
            raise ValueError(f"{folder}: holds no {METRICS_FILE} (runs write it after their test)")
        runs.extend(load_run(p) for p in found)
    return sorted(runs, key=lambda r: str(r.path))
