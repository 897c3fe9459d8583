"""fsnet-report: runs found by their metrics.json (and saved Hydra config) become the paper's tables."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
import yaml

from fsnet.cli.report import main as report_main
from fsnet.reporting.ablation import ABLATION_ROWS
from fsnet.reporting.collect import collect_runs
from fsnet.reporting.fraction import fraction_table
from fsnet.reporting.reconstruction import reconstruction_table
from fsnet.reporting.tables import ablation_table, experiments_table, runs_table, to_csv, to_latex, to_markdown

SWITCHES = {"g2l": (0, 1, 0, 0), "med4": (1, 0, 1, 1), "med5": (1, 1, 1, 1)}


def write_run(root: Path, name: str, experiment: str, seed: int, iou50: float, r10: float,
              fraction: float = 1.0, deform: bool = True) -> Path:
    """A run folder as fsnet-train leaves it: metrics.json and .hydra/config.yaml."""
    run = root / name
    (run / ".hydra").mkdir(parents=True)
    gc, de, opr, dr = SWITCHES.get(experiment, (1, int(deform), 1, 1))
    headline = {k: {"mean": v} for k, v in (("IoU50", iou50), ("IoU75", iou50 / 2), ("5deg5cm", r10 / 4),
                                            ("10deg5cm", r10 / 2), ("10deg10cm", r10))}
    doc = {"num_images": 10, "pose": {"exact": {"headline": headline}, "nocs_legacy": {"headline": headline}},
           "run": {"experiment": experiment, "seed": seed, "train_fraction": fraction, "epochs_trained": 5,
                   "wall_time_s": 120.0,
                   "switches": {"3DGC": bool(gc), "DEF": bool(de), "OPR": bool(opr), "DR": bool(dr)}},
           "val": {"monitor": "val/score", "best": 0.5}}
    (run / "metrics.json").write_text(json.dumps(doc))
    config = {"task_name": experiment, "seed": seed, "data": {"train_fraction": fraction,
                                                               "augment": {"deform": bool(de)}}}
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    return run


def test_ablation_rows_follow_the_paper_with_mean_and_std_over_seeds(tmp_path):
    write_run(tmp_path / "sweep", "0", "med5", 1, 0.80, 0.40)
    write_run(tmp_path / "sweep", "1", "med5", 2, 0.90, 0.50)
    write_run(tmp_path / "sweep", "2", "g2l", 1, 0.70, 0.20)
    write_run(tmp_path / "single", "run", "med4", 1, 0.75, 0.30)
    runs = collect_runs([tmp_path / "sweep", tmp_path / "single"])
    table = ablation_table(runs, "exact")
    assert [row[0] for row in table.rows] == ["G2L", "Med4", "Med5"]  # the paper's order, rows present only
    med5 = table.rows[2]
    assert med5[1:5] == ("yes", "yes", "yes", "yes") and med5[-1] == "2"
    assert med5[5] == "85.0 ± 7.1" and med5[9] == "45.0 ± 7.1"  # IoU50, 10deg10cm: mean ± sample std
    assert table.rows[0][1:5] == ("no", "yes", "no", "no") and table.rows[0][5] == "70.0"
    rows = list(csv.DictReader(io.StringIO(to_csv(table))))
    assert rows[2]["IoU50 mean"] == "85.00" and rows[2]["IoU50 std"] == "7.07" and rows[0]["IoU50 std"] == ""
    latex = to_latex(table)
    assert r"85.0 $\pm$ 7.1" in latex and latex.startswith(r"\begin{tabular}")
    assert to_markdown(table).splitlines()[0].startswith("| Method | 3DGC | DEF | OPR | DR | IoU50")
    assert len(runs_table(runs).rows) == 4


def test_fraction_layout_groups_by_deformation_and_fraction_and_draws_the_figure(tmp_path, capsys):
    for i, (fraction, deform, r10) in enumerate([(0.2, True, 0.3), (1.0, True, 0.5), (0.2, False, 0.1),
                                                 (1.0, False, 0.4), (1.0, False, 0.2)]):
        write_run(tmp_path, f"{i}", "data_fraction", i, 0.8, r10, fraction, deform)
    runs = collect_runs([tmp_path])
    table = fraction_table(runs)
    assert [row[:2] for row in table.rows] == [("no", "20"), ("no", "100"), ("yes", "20"), ("yes", "100")]
    assert table.rows[1][3] == "30.0 ± 14.1" and table.rows[1][-1] == "2"
    out = tmp_path / "report"
    assert report_main([str(tmp_path), "--layout", "fraction", "--out", str(out)]) == 0
    png = out / "fraction.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {p.name for p in out.iterdir()} == {"fraction.md", "fraction.csv", "fraction.tex", "fraction.png"}
    assert "| yes | 100 |" in capsys.readouterr().out


def test_bad_inputs_are_named_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "out"
    assert report_main([str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "missing: no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert report_main([str(tmp_path / "empty"), "--out", str(out)]) == 2
    assert "holds no metrics.json" in capsys.readouterr().err
    score_doc = tmp_path / "scored" / "metrics.json"
    score_doc.parent.mkdir()
    score_doc.write_text(json.dumps({"num_images": 3, "pose": {}}))
    assert report_main([str(tmp_path / "scored"), "--out", str(out)]) == 2
    assert "not a run's metrics.json" in capsys.readouterr().err
    write_run(tmp_path / "det", "0", "detector_tiny", 1, 0.5, 0.5)
    assert report_main([str(tmp_path / "det"), "--layout", "ablation", "--out", str(out)]) == 2
    assert "fits the ablation layout" in capsys.readouterr().err
    assert not out.exists()


def test_every_ablation_row_is_an_experiment_config():
    from fsnet.utils.config import CONFIG_DIR

    assert all((CONFIG_DIR / "experiment" / f"{name}.yaml").is_file() for name in ABLATION_ROWS)


@pytest.mark.parametrize("layout", ["ablation", "runs"])
def test_layouts_write_three_formats(tmp_path, layout):
    write_run(tmp_path / "runs", "0", "med5", 1, 0.8, 0.4)
    assert report_main([str(tmp_path / "runs"), "--layout", layout, "--out", str(tmp_path / "o")]) == 0
    assert sorted(p.suffix for p in (tmp_path / "o").iterdir()) == [".csv", ".md", ".tex"]


def test_reconstruction_layout_has_a_column_per_class_and_a_row_per_experiment(tmp_path, capsys):
    for name, experiment, seed, errors in (("0", "med5", 1, {"mug": 1.0, "can": 3.0, "mean": 2.0}),
                                           ("1", "med5", 2, {"mug": 2.0, "can": 4.0, "mean": 3.0}),
                                           ("2", "med1", 1, {"mug": 9.0, "can": 7.0, "mean": 8.0}),
                                           ("3", "med3", 1, {})):
        run = write_run(tmp_path, name, experiment, seed, 0.8, 0.4)
        doc = json.loads((run / "metrics.json").read_text())
        doc["reconstruction"] = errors
        (run / "metrics.json").write_text(json.dumps(doc))
    write_run(tmp_path, "4", "detector_tiny", 1, 0.5, 0.5)  # no reconstruction at all
    table = reconstruction_table(collect_runs([tmp_path]))
    assert table.header == ("experiment", "mug", "can", "mean", "runs")
    assert table.rows == (("Med1", "9.00", "7.00", "8.00", "1"), ("Med5", "1.50 ± 0.71", "3.50 ± 0.71",
                                                                 "2.50 ± 0.71", "2"))
    out = tmp_path / "report"
    assert report_main([str(tmp_path), "--layout", "reconstruction", "--out", str(out)]) == 0
    assert "10^-3 m^2" in capsys.readouterr().out
    rows = list(csv.DictReader(io.StringIO((out / "reconstruction.csv").read_text())))
    assert rows[1]["mean mean"] == "2.50" and rows[0]["mean std"] == ""


def test_experiments_layout_compares_any_experiments_with_their_residual_errors(tmp_path):
    for name, experiment, seed, r10, t_error in (("0", "two_stage", 1, 0.2, 3.0), ("1", "two_stage", 2, 0.4, 5.0),
                                                 ("2", "med5", 1, 0.3, None)):
        run = write_run(tmp_path, name, experiment, seed, 0.5, r10)
        if t_error is not None:
            doc = json.loads((run / "metrics.json").read_text())
            doc["residual_error"] = {"translation_error_cm": {"mug": t_error, "mean": t_error},
                                     "size_error_cm": {"mug": 1.0, "mean": 1.0}}
            (run / "metrics.json").write_text(json.dumps(doc))
    table = experiments_table(collect_runs([tmp_path]))
    assert table.header[-3:] == ("t error cm", "size error cm", "runs")
    assert [row[0] for row in table.rows] == ["Med5", "two_stage"]  # ablation rows first
    med5, two_stage = table.rows
    assert med5[5] == "30.0" and med5[-3:] == ("-", "-", "1")  # 10deg10cm; no residual errors recorded
    assert two_stage[5] == "30.0 ± 14.1" and two_stage[-3:] == ("4.0 ± 1.4", "1.0 ± 0.0", "2")
