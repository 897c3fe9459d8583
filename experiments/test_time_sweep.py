"""Test-time choices of a trained run, scored on its validation frames: the sphere radius and centre, the
segmentation threshold, the weight of the green vector in the rotation fit, the number of head points and ICP.

None changes a weight, so one trained checkpoint answers all: the run's tested checkpoint is scored on the
run's own validation frames (whole training scenes held out; never the test split) once per setting, varying one
choice at a time around the run's values:

- ``data.test_points.sphere_factor``: the radius of the 3D sphere cut around the object's centre, as a multiple of
  the class's diameter (its mean-size box diagonal on NOCS data, the model's diameter on BOP data);
- ``model.net.seg_threshold``: the object probability above which a point goes to the rotation and residual
  heads (0.5: the more likely label);
- ``model.rotation_green_weight``: the green (y) vector's confidence when the rotation is fitted to the two
  predicted vectors, the red (x) one's 1 minus it (0.5: both alike, the reference's fit);
- ``model.net.num_head_points``: how many of the segmented points the heads see (they pool by a max, so a count
  above the object's points shows them all);
- ``model.icp_iterations``, ``model.icp_keep_fraction``, ``model.icp_yaw_steps``, ``model.icp_yaw_step_deg``,
  ``model.icp_select_after``, ``model.icp_gate_start``, ``model.icp_gate_end``, ``model.icp_inlier_distance``,
  ``model.icp_symmetric``: ICP refinement of the poses against the objects' models (instance-level data only;
  :class:`fsnet.geometry.icp.IcpRefinement`);
- ``data.test_points.centre``: where the sphere is centred, the sources tried in order (``--centre box_centre
  box_median,box_centre``: one row per list; :data:`fsnet.data.components.points.CENTRE_SOURCES`).

``--around NAME=VALUE ...`` varies the choices around other values than the run's (the run's own setting is still
the first row and the ratios' base): ``--around icp_iterations=30 --icp-keep-fraction 0.9 1.0``.

Each row gives ``val/score`` (what selects checkpoints: on NOCS data the mean of exact IoU50 and 10deg10cm over
the classes, on BOP data the mean ADD(-S)), its parts and the mean translation error. The last line names the
best setting of each choice and its score against the run's own setting as a ratio. A choice measured here goes
into a config only when it wins beyond the validation noise (``experiments/val_noise.py`` measures that).

Usage::

    python experiments/test_time_sweep.py logs/med5/runs/<time>
    python experiments/test_time_sweep.py RUN --sphere-factor 0.8 1.0 1.2 --seg-threshold 0.5 0.7 --out sweep.json
    python experiments/test_time_sweep.py RUN --rotation-green-weight 0.5 0.6 0.75 0.9 --num-head-points 256 512
    python experiments/test_time_sweep.py RUN --around icp_iterations=30 --icp-yaw-steps 1 2
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as fsnet-train runs

import argparse  # noqa: E402
import inspect  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import lightning as L  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from fsnet.cli.train import datamodule_config  # noqa: E402
from fsnet.data.components.points import PointConfig, default_test_points  # noqa: E402
from fsnet.inference.checkpoint import (  # noqa: E402
    TEST_TIME_CHOICES,
    build_module,
    load_checkpoint,
    parse_flag,
    parse_names,
    parse_test_time_choices,
    with_test_time_choices,
)
from fsnet.models.components.fsnet_net import FSNet  # noqa: E402
from fsnet.models.fsnet_module import FSNetModule  # noqa: E402
from fsnet.reporting.run_metrics import tested_checkpoint  # noqa: E402
from fsnet.utils.atomic import atomic_write_json  # noqa: E402

CHOICES: dict[str, str] = {name: f"{part}.{key}" for name, (part, key, _) in TEST_TIME_CHOICES.items()}
"""The swept choices: the name used here (that of ``fsnet-eval test_time.*``) and the training config key."""
DEFAULT_VALUES: dict[str, list[float]] = {"sphere_factor": [0.8, 1.0, 1.2, 1.5],
                                         "seg_threshold": [0.3, 0.4, 0.5, 0.6, 0.7],
                                         "rotation_green_weight": [0.5, 0.6, 0.75, 0.9], "num_head_points": [],
                                         "icp_iterations": [], "icp_keep_fraction": [], "icp_yaw_steps": [],
                                         "icp_yaw_step_deg": [], "icp_select_after": [], "icp_gate_start": [],
                                         "icp_gate_end": [], "icp_inlier_distance": [], "icp_symmetric": [],
                                         "centre": []}
"""The values tried when the command line names none (none for the head point count, which depends on the run's
points, for the ICP refinement, which needs instance-level data, and for the cut's centre)."""
DEFAULT_OWNERS: dict[str, Any] = {"model": FSNetModule, "model.net": FSNet, "data.test_points": PointConfig}
"""Whose constructor defaults a choice's config key (its part before the last dot) takes in a run's config; the
test points' own test-time defaults first (:func:`fsnet.data.components.points.default_test_points`)."""
ARGUMENT_TYPES: dict[type, Any] = {bool: parse_flag, tuple: parse_names}
"""How the command line writes a choice of this type (others: the type itself)."""
COLUMNS: tuple[tuple[str, str], ...] = (
    ("score", "val/score"), ("IoU50", "val/exact/IoU50/mean"), ("10deg10cm", "val/exact/10deg10cm/mean"),
    ("ADD(-S)", "val/add_s/mean"), ("t err cm", "val/translation_error_cm/mean"))
"""Printed columns: a header and the logged validation key (those the run's metric logs)."""
RUN_CONFIG = Path(".hydra") / "config.yaml"
"""The run's composed config, in its folder (Hydra writes it)."""


def settings_to_try(run_values: dict[str, float], values: dict[str, list[float]]) -> list[dict[str, float]]:
    """The run's own setting first, then each choice's other values with the rest at the run's values."""
    rows = [dict(run_values)]
    for name, options in values.items():
        rows.extend({**run_values, name: v} for v in options if v != run_values[name])
    return rows


def run_default(key: str) -> Any:
    """What runs of versions before a choice existed used: the default of the constructor argument the config
    key ``key`` (``model.net.seg_threshold``, say) sets."""
    owner, name = key.rsplit(".", 1)
    test_points = default_test_points() if owner == "data.test_points" else {}
    if name in test_points:
        return test_points[name]
    return inspect.signature(DEFAULT_OWNERS[owner]).parameters[name].default


def with_data_choices(data: dict[str, Any], setting: dict[str, Any]) -> dict[str, Any]:
    """The DataModule config ``data`` with the setting's data choices (``test_points.*``) in a copy."""
    data = dict(data)
    for name, (part, key, kind) in TEST_TIME_CHOICES.items():
        if part == "data" and name in setting:
            group, leaf = key.split(".")
            data[group] = {**data[group], leaf: list(setting[name]) if kind is tuple else setting[name]}
    return data


def cell(value: Any) -> str:
    """A choice's value in the table: a number as short as it goes, a list of names comma separated."""
    return ",".join(value) if isinstance(value, (tuple, list)) else f"{value:g}"


def validation_scores(run: Path, settings: list[dict[str, float]]) -> tuple[Path, int, list[dict[str, float]]]:
    """(checkpoint, validation frames, per setting the validation results) of the run's tested checkpoint: the
    network as the (self-describing) checkpoint says, the data as the run's config says."""
    cfg = OmegaConf.load(run / RUN_CONFIG)
    checkpoint = tested_checkpoint(run)
    contents = load_checkpoint(checkpoint, "pose")
    results, frames = [], 0
    for setting in settings:
        data = with_data_choices(datamodule_config(cfg), setting)
        data.update(num_workers=0, persistent_workers=False)
        datamodule = instantiate(data, _convert_="all")
        module = build_module(with_test_time_choices(contents, setting))  # as fsnet-eval test_time.* builds it
        trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False,
                            enable_model_summary=False, accelerator="cpu", devices=1)
        logged = trainer.validate(module, datamodule=datamodule, verbose=False)[0]
        frames = len(datamodule.val_set.frames)
        results.append({k: float(v) for k, v in logged.items()})
    return checkpoint, frames, results


def table(settings: list[dict[str, float]], results: list[dict[str, float]]) -> list[str]:
    """The printed rows (percent; translation error in cm)."""
    columns = [(h, k) for h, k in COLUMNS if any(k in r for r in results)]
    lines = [" | ".join([*CHOICES, *(h for h, _ in columns)])]
    for setting, result in zip(settings, results, strict=True):
        cells = [cell(setting[name]) for name in CHOICES]
        cells += [f"{result[k]:.2f}" if k.endswith("_cm/mean") else f"{100 * result[k]:.1f}"
                  for _, k in columns if k in result]
        lines.append(" | ".join(cells))
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished fsnet-train pose run folder")
    for name in CHOICES:
        kind = TEST_TIME_CHOICES[name][2]
        parser.add_argument("--" + name.replace("_", "-"), type=ARGUMENT_TYPES.get(kind, kind), nargs="+",
                            default=DEFAULT_VALUES[name])
    parser.add_argument("--around", nargs="+", default=[], metavar="NAME=VALUE",
                        help="vary each choice around these values instead of the run's (e.g. icp_iterations=30)")
    parser.add_argument("--out", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args(argv)

    cfg = OmegaConf.load(args.run / RUN_CONFIG)
    # Runs of versions before a choice existed used its default.
    run_values = {name: TEST_TIME_CHOICES[name][2](OmegaConf.select(cfg, key, default=run_default(key)))
                  for name, key in CHOICES.items()}
    centre = {**run_values, **parse_test_time_choices(args.around, "--around")}
    settings = settings_to_try(centre, {name: getattr(args, name) for name in CHOICES})
    if centre != run_values:
        settings = [dict(run_values)] + [s for s in settings if s != run_values]
    checkpoint, frames, results = validation_scores(args.run, settings)
    print(f"{checkpoint}, {frames} validation frames (held-out training scenes)")
    print("\n".join(table(settings, results)))
    if args.out:
        atomic_write_json(args.out, {"run": str(args.run), "checkpoint": str(checkpoint), "validation_frames": frames,
                                     "choices": CHOICES, "rows": [{"setting": s, "validation": r}
                                                                  for s, r in zip(settings, results, strict=True)]})
    base = results[0]["val/score"]
    best = []
    for name in CHOICES:
        rows = [(r["val/score"], s[name]) for s, r in zip(settings, results, strict=True)
                if all(s[o] == centre[o] for o in CHOICES if o != name)]
        score, value = max(rows)
        best.append(f"{name} {cell(value)}: {100 * score:.1f} ({score / max(base, 1e-9):.3f}x the run's)")
    print(f"best on validation: {'; '.join(best)}")


if __name__ == "__main__":
    main()
