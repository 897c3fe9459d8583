"""fsnet-eval: every output file, the same numbers as fsnet-score on its result files and as fsnet-train
train=false on the same checkpoint, detector and detections boxes, and a folder holding only Real/test."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hydra.core.global_hydra import GlobalHydra

from fsnet.cli.eval import evaluate
from fsnet.cli.score import main as score_main
from fsnet.formats.detections import Detection, save_detections
from fsnet.formats.nocs import NocsLayout
from fsnet.inference.frame_poses import STAGES
from fsnet.utils.config import compose_config
from tiny_runs import pose_config


def eval_config(*overrides: str):
    GlobalHydra.instance().clear()
    cfg = compose_config("eval", ["progress=false", *overrides])
    GlobalHydra.instance().clear()
    return cfg


def same_tables(a: dict, b: dict) -> bool:
    """Equal headline tables, NaN equal to NaN."""
    return a.keys() == b.keys() and all(
        np.array_equal([a[m][k][n] for k in a[m] for n in a[m][k]], [b[m][k][n] for k in b[m] for n in b[m][k]],
                       equal_nan=True) for m in a)


@pytest.fixture(scope="module")
def gt_eval(pose_ckpt, tiny_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_gt")
    return evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={out}", "draw_frames=2"))


def test_eval_writes_every_output_and_scoring_its_results_gives_its_metrics(gt_eval, tiny_root, tmp_path, capsys):
    out = gt_eval.out
    frames = NocsLayout(tiny_root).split_frames("test")
    results = sorted((out / "results").glob("*.pkl"))
    assert [p.name for p in results] == sorted(f"results_{f.name.replace('/', '_')}.pkl" for f in frames)
    assert sorted(p.name for p in (out / "poses").iterdir()) == [f"test_scene_1_{i:04d}.png" for i in range(2)]
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == gt_eval.metrics and metrics["num_images"] == len(frames)
    assert list(metrics["pose"]) == ["nocs_legacy", "exact"]
    timing = json.loads((out / "timing.json").read_text())
    assert set(timing["stages_ms"]) == {*STAGES, "total"} and timing["frames"] == len(frames)
    assert set(timing["stages_ms"]["network"]) == {"mean", "median", "p90"} and timing["frames_per_second"] > 0
    assert timing["batch_policy"].startswith("one batch per frame") and timing["device"] == "cpu"
    assert timing["precision"] == "float32"
    assert timing["stages_ms"]["detect"]["mean"] == 0.0  # ground-truth boxes
    assert score_main([str(out / "results"), "--out", str(tmp_path / "scored.json")]) == 0
    assert json.loads((tmp_path / "scored.json").read_text()) == metrics
    assert "IoU mode nocs_legacy" in capsys.readouterr().out


def test_eval_with_ground_truth_boxes_equals_fsnet_train_testing_the_checkpoint(gt_eval, pose_ckpt, tiny_root,
                                                                                tmp_path, capsys, monkeypatch):
    from fsnet.cli.train import train
    from fsnet.formats.nocs_results import load_result_file
    from fsnet.metrics.nocs_map import NocsPoseMAP

    fed = []  # what the test feeds its metric: every frame's predictions and ground truth
    update = NocsPoseMAP.update

    def spy(self, preds, targets):
        fed.append((preds, targets))
        return update(self, preds, targets)

    monkeypatch.setattr(NocsPoseMAP, "update", spy)
    results = train(pose_config(tiny_root, tmp_path, "train=false", f"ckpt_path={pose_ckpt}"))
    assert same_tables(results["test"], gt_eval.tables)
    printed = capsys.readouterr().out
    assert gt_eval.text in printed  # fsnet-eval prints its tables as fsnet-train does
    # The tables of a briefly trained model are mostly zeros; the inputs of the metric are compared too.
    preds, targets = fed[0]
    files = sorted((gt_eval.out / "results").glob("*.pkl"))
    assert len(preds) == len(files) == 4
    for pred, target, path in zip(preds, targets, files, strict=True):
        image = load_result_file(path)[0]
        assert np.array_equal(image["pred_class_ids"], pred["class_ids"])
        np.testing.assert_allclose(image["pred_scores"], pred["scores"])
        for prefix, part, tol in (("pred_", pred, 1e-4), ("gt_", target, 1e-6)):
            rt, scales = image[prefix + "RTs"].astype(np.float64), image[prefix + "scales"].astype(np.float64)
            s = np.cbrt(np.linalg.det(rt[:, :3, :3]))  # the files' [sR | t] with unit-diagonal scales
            np.testing.assert_allclose(rt[:, :3, :3] / s[:, None, None], part["RTs"][:, :3, :3], atol=tol)
            np.testing.assert_allclose(rt[:, :3, 3], part["RTs"][:, :3, 3], atol=tol)
            np.testing.assert_allclose(scales * s[:, None], part["scales"], atol=tol)


def test_detections_equal_to_the_ground_truth_boxes_give_the_ground_truth_numbers(gt_eval, pose_ckpt, tiny_root,
                                                                                  tmp_path):
    layout = NocsLayout(tiny_root)
    detections = []
    for frame in layout.split_frames("test"):
        label = frame.load_label()
        detections += [Detection(frame.name, tuple(int(v) for v in box), int(c), 1.0)
                       for box, c in zip(label["bboxes"], label["class_ids"], strict=True)]
    path = save_detections(tmp_path / "detections.json", detections)
    result = evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={tmp_path / 'out'}",
                                  "boxes=detections", f"data.detections={path}", "draw_frames=0"))
    assert result.metrics == gt_eval.metrics and not (tmp_path / "out" / "poses").exists()
    assert result.text.startswith("test split, detector boxes")


def test_eval_on_detector_boxes(pose_ckpt, detector_ckpt, tiny_root, tmp_path):
    result = evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={tmp_path}",
                                  "boxes=detector", f"detector_ckpt={detector_ckpt}", "draw_frames=1"))
    assert result.timing["stages_ms"]["detect"]["mean"] > 0 and result.metrics["num_images"] == 4
    for path in (tmp_path / "results").glob("*.pkl"):
        from fsnet.formats.nocs_results import load_result_file

        image = load_result_file(path)[0]
        assert len(image["pred_class_ids"]) <= 5 and len(image["gt_class_ids"]) > 0


def test_eval_test_time_choices_reach_the_estimates(gt_eval, pose_ckpt, tiny_root, tmp_path, monkeypatch):
    # A sphere a tenth of the recorded one cuts other points: other poses, other metrics.
    import fsnet.inference.pose_estimator as pose_estimator

    built = []
    real = pose_estimator.PoseEstimator.from_checkpoints.__func__
    monkeypatch.setattr(pose_estimator.PoseEstimator, "from_checkpoints",
                        classmethod(lambda cls, *a, **k: built.append(real(cls, *a, **k)) or built[-1]))
    result = evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={tmp_path}",
                                  "draw_frames=0", "test_time.sphere_factor=0.1",
                                  "test_time.rotation_green_weight=0.8"))
    estimator = built[0]
    assert estimator.points.sphere_factor == 0.1 and estimator.pose_model.hparams.rotation_green_weight == 0.8
    assert result.metrics != gt_eval.metrics


def test_eval_refuses_bad_arguments_before_loading_anything(pose_ckpt, tiny_root, tmp_path):
    with pytest.raises(ValueError, match="boxes=detector needs the detector checkpoint: detector_ckpt=PATH"):
        evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={tmp_path}", "boxes=detector"))
    with pytest.raises(ValueError, match="boxes: expected one of"):
        evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={tmp_path}", "boxes=mine"))
    with pytest.raises(ValueError, match="boxes=detections needs a detections file"):
        evaluate(eval_config(f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}", f"out={tmp_path}",
                             "boxes=detections"))
    assert not any(tmp_path.iterdir())


@pytest.fixture()
def test_only_real(tiny_copy):
    """The tiny NOCS-REAL-layout folder reduced to what an evaluator downloads: Real/test, its list, the test
    models with their _norm.txt files; no train split, no train list, no obj_models/real_train."""
    shutil.rmtree(tiny_copy / "Real" / "train")
    (tiny_copy / "Real" / "train_list.txt").unlink()
    shutil.rmtree(tiny_copy / "obj_models" / "real_train")
    for obj in (tiny_copy / "obj_models" / "real_test").glob("*.obj"):
        obj.with_name(obj.stem + "_norm.txt").write_text("0.1 0.2 0.1\n")
    assert sorted(p.name for p in (tiny_copy / "Real").iterdir()) == ["test", "test_list.txt"]
    return tiny_copy


def test_eval_and_testing_work_on_a_folder_with_only_the_test_split(test_only_real, pose_ckpt, tmp_path):
    from fsnet.cli.train import train

    with_coord = evaluate(eval_config(f"pose_ckpt={pose_ckpt}", "data=nocs", f"data.root={test_only_real}",
                                      f"out={tmp_path / 'a'}"))
    assert with_coord.metrics["num_images"] == 1 and len(list((tmp_path / "a" / "results").glob("*.pkl"))) == 1
    for coord in test_only_real.rglob("*_coord.png"):
        coord.unlink()
    without_coord = evaluate(eval_config(f"pose_ckpt={pose_ckpt}", "data=nocs", f"data.root={test_only_real}",
                                         f"out={tmp_path / 'b'}"))
    assert without_coord.metrics == with_coord.metrics
    results = train(pose_config(test_only_real, tmp_path / "train", "data=nocs", "train=false",
                                f"ckpt_path={pose_ckpt}"))
    assert same_tables(results["test"], with_coord.tables)


def test_the_installed_command_runs_as_a_hydra_app(pose_ckpt, tiny_root, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fsnet.cli.eval", f"pose_ckpt={pose_ckpt}", f"data.root={tiny_root}",
                           f"hydra.run.dir={tmp_path / 'run'}", "draw_frames=0"], cwd=tmp_path, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "run" / "metrics.json").is_file() and "test split, ground-truth boxes" in proc.stdout


def test_a_bad_checkpoint_ends_in_one_line_naming_the_file(tiny_root, tmp_path):
    bad = tmp_path / "broken.ckpt"
    bad.write_bytes(b"not a checkpoint")
    proc = subprocess.run([sys.executable, "-m", "fsnet.cli.eval", f"pose_ckpt={bad}", f"data.root={tiny_root}",
                           f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"fsnet-eval: error: {bad}: not a readable checkpoint")
    assert "Traceback" not in proc.stderr


def test_eval_config_offers_every_test_time_choice():
    from fsnet.inference.checkpoint import TEST_TIME_CHOICES

    cfg = compose_config("eval", ["pose_ckpt=x"])
    assert set(cfg.test_time) == set(TEST_TIME_CHOICES)
    assert all(value is None for value in cfg.test_time.values())  # null: the checkpoint's own value
