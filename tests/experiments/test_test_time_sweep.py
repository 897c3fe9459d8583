"""experiments/test_time_sweep.py: every setting reaches the validation it scores, and the rows are the run's
setting first, then one choice varied at a time."""

from __future__ import annotations

import json

from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf, open_dict

from experiment_scripts import load_experiment
from tiny_runs import pose_config


def _sweep():
    return load_experiment("test_time_sweep")


def test_settings_vary_one_choice_at_a_time():
    rows = _sweep().settings_to_try({"sphere_factor": 1.0, "seg_threshold": 0.5},
                                    {"sphere_factor": [0.8, 1.0, 1.2], "seg_threshold": [0.5, 0.7]})
    assert rows == [{"sphere_factor": 1.0, "seg_threshold": 0.5}, {"sphere_factor": 0.8, "seg_threshold": 0.5},
                    {"sphere_factor": 1.2, "seg_threshold": 0.5}, {"sphere_factor": 1.0, "seg_threshold": 0.7}]


def test_a_run_is_scored_on_its_validation_frames_per_setting(tiny_root, tmp_path, capsys, monkeypatch):
    import fsnet.models.components.fsnet_net as fsnet_net
    from fsnet.cli.train import train

    cfg = pose_config(tiny_root, tmp_path, "test=false")
    train(cfg)
    GlobalHydra.instance().clear()
    run = tmp_path / "run"
    (run / ".hydra").mkdir()
    with open_dict(cfg):  # a run of a version before the ICP choices: the sweep takes the constructor's defaults
        for key in [k for k in cfg.model if str(k).startswith("icp_")]:
            del cfg.model[key]
    OmegaConf.save(cfg, run / ".hydra" / "config.yaml")  # what the Hydra app writes
    out = tmp_path / "sweep.json"
    # The thresholds the network's mask is computed with (a briefly trained network's probabilities may sit on
    # one side of both, so the scores need not differ).
    thresholds, real = [], fsnet_net.predicted_object_mask
    monkeypatch.setattr(fsnet_net, "predicted_object_mask",
                        lambda logits, t=0.5: thresholds.append(t) or real(logits, t))
    # The green weights the rotation is fitted with.
    import fsnet.models.prediction as prediction

    weights, real_fit = [], prediction.rotation_from_vectors
    monkeypatch.setattr(prediction, "rotation_from_vectors",
                        lambda *a, **k: weights.append(round(float(k["green_confidence"]), 6)) or real_fit(*a, **k))
    heads = cfg.model.net.num_head_points
    _sweep().main([str(run), "--sphere-factor", "0.3", "1.0", "--seg-threshold", "0.5", "0.95",
                   "--rotation-green-weight", "0.5", "0.9", "--num-head-points", str(2 * heads), "--out", str(out)])
    doc = json.loads(out.read_text())
    settings = [r["setting"] for r in doc["rows"]]
    base = {"sphere_factor": 1.0, "seg_threshold": 0.5, "rotation_green_weight": 0.5, "num_head_points": heads,
            "icp_iterations": 0, "icp_keep_fraction": 1.0, "icp_yaw_steps": 0, "icp_yaw_step_deg": 30.0,
            "icp_select_after": 0, "icp_gate_start": 0.0, "icp_gate_end": 0.01,
            "icp_inlier_distance": 0.0, "icp_symmetric": True, "centre": ["detection", "box_centre", "box_median"]}
    assert settings == [base, {**base, "sphere_factor": 0.3}, {**base, "seg_threshold": 0.95},
                        {**base, "rotation_green_weight": 0.9}, {**base, "num_head_points": 2 * heads}]
    assert doc["validation_frames"] >= 2 and doc["checkpoint"].endswith("last.ckpt")
    errors = [r["validation"]["val/translation_error_cm/mean"] for r in doc["rows"]]
    assert errors[1] != errors[0]  # a smaller sphere: other points, other estimates
    assert sorted(set(thresholds)) == [0.5, 0.95]
    assert sorted(set(weights)) == [0.5, 0.9]
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[1].startswith("sphere_factor | seg_threshold | rotation_green_weight | num_head_points | icp_")
    assert len(printed) == 8
    assert printed[-1].startswith("best on validation: sphere_factor ")
    # --around: the run's own setting first (the ratios' base), then the choices varied around the given values.
    _sweep().main([str(run), "--around", "rotation_green_weight=0.9", "--sphere-factor", "1.0", "--seg-threshold",
                   "0.5", "--rotation-green-weight", "0.5", "--num-head-points", str(heads), "--out", str(out)])
    settings = [r["setting"] for r in json.loads(out.read_text())["rows"]]
    assert settings == [base, {**base, "rotation_green_weight": 0.9}]
    assert "best on validation: sphere_factor 1: " in capsys.readouterr().out
    # The cut's centre reaches the validation DataModule: one row per list of sources.
    import fsnet.data.components.points as points

    sources, real_centre = [], points._centre
    monkeypatch.setattr(points, "_centre",
                        lambda source, *a, **k: sources.append(source) or real_centre(source, *a, **k))
    _sweep().main([str(run), "--around", "centre=box_median", "--sphere-factor", "1.0", "--seg-threshold", "0.5",
                   "--rotation-green-weight", "0.5", "--num-head-points", str(heads), "--out", str(out)])
    settings = [r["setting"] for r in json.loads(out.read_text())["rows"]]
    assert settings == [base, {**base, "centre": ["box_median"]}]
    assert sources.count("box_median") >= sources.count("box_centre") > 0  # the second row: box_median only
    assert "best on validation: sphere_factor 1: " in capsys.readouterr().out
