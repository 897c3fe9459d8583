"""Every run leaves its result: metrics.json in the run folder (fsnet-score's pose document, reconstruction,
run and validation blocks), and the Hydra main returns the monitored value."""

from __future__ import annotations

import json
import subprocess
import sys

import torch

from fsnet.cli.train import train
from fsnet.reporting.collect import collect_runs
from fsnet.reporting.tables import ablation_table


def test_a_run_writes_metrics_json_that_matches_its_test(make_cfg, tmp_path):
    cfg = make_cfg("+experiment=med4", "trainer.max_epochs=2", "trainer.limit_train_batches=2",
                   "trainer.num_sanity_val_steps=0", "callbacks.model_checkpoint.monitor=val/score", "seed=3")
    results = train(cfg)
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    for mode in ("nocs_legacy", "exact"):
        for key, row in results["test"][mode].items():
            for name, value in row.items():
                stored = doc["pose"][mode]["headline"][key][name]
                assert (stored is None and value != value) or abs(stored - value) < 1e-9, (mode, key, name)
    assert doc["num_images"] == 4  # every test frame of the tiny dataset
    recon = doc["reconstruction"]
    assert recon["mean"] is not None and recon["mean"] > 0
    assert {k for k, v in recon.items() if v is not None} - {"mean"}  # the classes with test objects
    run = doc["run"]
    assert run["experiment"] == "med4" and run["seed"] == 3 and run["epochs_trained"] == 2
    assert run["switches"] == {"3DGC": True, "DEF": False, "OPR": True, "DR": True}
    assert run["checkpoint_tested"].endswith(".ckpt") and run["wall_time_s"] > 0
    assert len(run["git_commit"]) >= 40 or run["git_commit"] == "unknown"
    best = torch.load(run["checkpoint_tested"], weights_only=True)["callbacks"]
    scores = [v["best_model_score"] for k, v in best.items() if "ModelCheckpoint" in k and v.get("best_model_score")
              is not None]
    assert doc["val"]["monitor"] == "val/score" and abs(doc["val"]["best"] - float(scores[0])) < 1e-6
    assert results["monitored"] == doc["val"]["best"]
    (row,) = ablation_table(collect_runs([tmp_path]), "exact").rows
    assert row[0] == "Med4" and row[1:5] == ("yes", "no", "yes", "yes")


def test_a_submitit_local_sweep_reaches_fsnet_report(tiny_root, tmp_path):
    from tiny_runs import tiny_overrides

    overrides = [o for o in tiny_overrides(tiny_root, tmp_path / "logs") if o != "hydra.job.chdir=false"]
    proc = subprocess.run([sys.executable, "-m", "fsnet.cli.train", "-m", "hydra/launcher=submitit_local",
                           "+experiment=med4,med5", "debug=fdr", *overrides],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = collect_runs([tmp_path / "logs"])
    assert sorted(r.experiment for r in runs) == ["med4", "med5"]
    from fsnet.cli.report import main as report_main

    assert report_main([str(tmp_path / "logs"), "--layout", "ablation", "--out", str(tmp_path / "table")]) == 0
    assert "| Med4 |" in (tmp_path / "table" / "ablation.md").read_text()
