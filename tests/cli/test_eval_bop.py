"""fsnet-eval on a BOP folder (the tiny one, tests/bop_tiny.py): results.csv lines on the targets' images in
millimetres, metrics.json what fsnet-score --bop writes on it, the ADD(-S) of fsnet-train train=false on the
same checkpoint, detections on BOP image names, and the arguments a BOP folder refuses."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hydra.core.global_hydra import GlobalHydra

from bop_tiny import SCENES
from fsnet.cli.eval import evaluate
from fsnet.cli.score import main as score_main
from fsnet.formats.bop import BopLayout, read_results
from fsnet.formats.detections import Detection, save_detections
from fsnet.inference.frame_poses import STAGES
from fsnet.utils.config import compose_config
from tiny_runs import linemod_pose_config

TARGETS = {(1, 0, 1), (1, 0, 10), (1, 3, 10), (2, 5, 1)}  # (scene, image, object) of every test target


def eval_config(*overrides: str):
    GlobalHydra.instance().clear()
    cfg = compose_config("eval", ["progress=false", "data=linemod_synthetic", *overrides])
    GlobalHydra.instance().clear()
    return cfg


@pytest.fixture(scope="module")
def linemod_ckpt(tiny_bop, tmp_path_factory):
    from fsnet.cli.train import train

    out = tmp_path_factory.mktemp("linemod_run")
    train(linemod_pose_config(tiny_bop[0], out, "test=false"))
    return out / "run" / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="module")
def gt_eval(linemod_ckpt, tiny_bop, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_bop")
    return evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop[0]}", f"out={out}",
                                "draw_frames=2"))


def test_results_csv_holds_the_targets_poses_in_millimetres_and_scores_to_metrics_json(gt_eval, tiny_bop,
                                                                                       tmp_path):
    out = gt_eval.out
    estimates = read_results(out / "results.csv")
    assert {(e.scene_id, e.im_id, e.obj_id) for e in estimates} <= TARGETS and len(estimates) >= 3
    for e in estimates:
        truth_t = next(t for o, _, t in SCENES["test"][e.scene_id][e.im_id] if o == e.obj_id)
        assert 300 < e.t[2] < 800 and abs(e.t[2] - truth_t[2]) < 200  # millimetres, in front of the camera
        assert e.score == 1.0 and e.time > 0
    times = {(e.scene_id, e.im_id): e.time for e in estimates}
    assert all(e.time == times[(e.scene_id, e.im_id)] for e in estimates)  # one time per image (BOP's rule)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == gt_eval.metrics and metrics["num_targets"] == {"obj_000001": 2, "obj_000010": 2}
    assert score_main(["--bop", str(tiny_bop[0]), str(out / "results.csv"), "--out", str(tmp_path / "m.json")]) == 0
    assert json.loads((tmp_path / "m.json").read_text()) == metrics
    timing = json.loads((out / "timing.json").read_text())
    assert set(timing["stages_ms"]) == {*STAGES, "total"} and timing["frames"] == 3
    assert timing["stages_ms"]["detect"]["mean"] == 0.0 and timing["frames_per_second"] > 0
    assert sorted(p.name for p in (out / "poses").iterdir()) == ["test_000001_000000.png", "test_000001_000003.png"]
    assert (out / "poses" / "test_000001_000000.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "curves.png").exists() and not (out / "results").exists()


def test_eval_with_ground_truth_boxes_equals_fsnet_train_testing_the_checkpoint(gt_eval, linemod_ckpt, tiny_bop,
                                                                                tmp_path, capsys, monkeypatch):
    from fsnet.cli.train import train
    from fsnet.models.add_evaluation import AddEvaluation

    fed = {}  # what the test gives its metric: the pose of every (image, instance) it reached
    finish = AddEvaluation.finish

    def spy(self, targets):
        fed.update(self._best)
        return finish(self, targets)

    monkeypatch.setattr(AddEvaluation, "finish", spy)
    results = train(linemod_pose_config(tiny_bop[0], tmp_path, "train=false", f"ckpt_path={linemod_ckpt}"))
    tested = results["test"]
    assert tested["add_s"] == pytest.approx(gt_eval.metrics["add_s"], abs=1e-9)
    assert tested["add_s_auc"] == pytest.approx(gt_eval.metrics["add_s_auc"], abs=1e-6)
    assert tested["num_targets"] == gt_eval.metrics["num_targets"]
    assert gt_eval.text in capsys.readouterr().out  # fsnet-eval prints its table as fsnet-train does
    # A briefly trained model fails most targets: the poses themselves are compared too.
    layout = BopLayout(tiny_bop[0])
    images = layout.images("test")
    by_key = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(gt_eval.out / "results.csv")}
    assert len(fed) == len(by_key)
    for (f, g), (_, R, T) in fed.items():
        image = images[f]
        e = by_key[(image.scene.scene_id, image.im_id, image.gts[g].obj_id)]
        np.testing.assert_allclose(e.R, R, atol=1e-4)
        np.testing.assert_allclose(e.t, T * 1000, atol=1e-2)


def test_detections_on_the_targets_boxes_give_the_ground_truth_numbers(gt_eval, linemod_ckpt, tiny_bop, tmp_path):
    layout = BopLayout(tiny_bop[0])
    detections = [Detection(im.name, g.box, g.obj_id, 1.0) for im in layout.images("test") for g in im.gts]
    path = save_detections(tmp_path / "detections.json", detections)
    result = evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop[0]}", f"out={tmp_path / 'o'}",
                                  "boxes=detections", f"data.detections={path}", "draw_frames=0"))
    assert result.metrics == gt_eval.metrics and not (tmp_path / "o" / "poses").exists()
    assert result.text.startswith("test split, detector boxes, ADD(-S)")


def test_a_bop_folder_refuses_another_split_and_a_missing_targets_file(linemod_ckpt, tiny_bop_copy, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="evaluated on its test split"):
        evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop_copy}", f"out={out}", "split=train"))
    (tiny_bop_copy / "test_targets_bop19.json").unlink()
    with pytest.raises(ValueError, match="has no 'test_targets_bop19.json'"):
        evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop_copy}", f"out={out}"))
    assert not out.exists()


def test_a_data_config_of_whole_frames_is_refused_before_anything_loads(tmp_path):
    with pytest.raises(ValueError, match="fsnet-eval evaluates the per-object data configs"):
        evaluate(eval_config(f"pose_ckpt={tmp_path / 'none.ckpt'}", "data=linemod_frames", f"out={tmp_path}"))


def test_eval_on_the_detectors_boxes(linemod_ckpt, tiny_bop, tmp_path):
    from fsnet.cli.train import train
    from tiny_runs import detector_config

    train(detector_config(tiny_bop[0], tmp_path / "det", "data=linemod_frames", "data.objects=null",
                          "data.val_split=test"))
    detector = tmp_path / "det" / "run" / "checkpoints" / "last.ckpt"
    result = evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop[0]}", f"out={tmp_path / 'o'}",
                                  "boxes=detector", f"detector_ckpt={detector}", "draw_frames=1"))
    assert result.timing["stages_ms"]["detect"]["mean"] > 0 and result.timing["frames"] == 3
    estimates = read_results(tmp_path / "o" / "results.csv")
    assert {e.obj_id for e in estimates} <= {1, 10} and {(e.scene_id, e.im_id) for e in estimates} <= {
        (s, i) for s, i, _ in TARGETS}
    assert result.metrics["num_targets"] == {"obj_000001": 2, "obj_000010": 2}
    assert result.metrics["num_estimates"] == len(estimates)


@pytest.fixture(scope="module")
def icp_eval(linemod_ckpt, tiny_bop, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_bop_icp")
    return evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop[0]}", f"out={out}",
                                "draw_frames=0", "test_time.icp_iterations=20"))


def test_icp_refinement_pulls_the_poses_onto_the_object_models(gt_eval, icp_eval):
    def translation_errors(out):
        errors = {}
        for e in read_results(out / "results.csv"):
            truth = next(t for o, _, t in SCENES["test"][e.scene_id][e.im_id] if o == e.obj_id)
            errors[(e.scene_id, e.im_id, e.obj_id)] = float(np.linalg.norm(np.asarray(e.t) - np.asarray(truth)))
        return errors

    before, after = translation_errors(gt_eval.out), translation_errors(icp_eval.out)
    assert before.keys() == after.keys()
    # One epoch of a tiny network places the boxes 2-3 cm off; fitted to their surfaces they come closer (not to
    # the millimetre: the tiny data's depth is one flat rectangle per box and its segmentation is poor).
    assert np.mean(list(after.values())) < 0.8 * np.mean(list(before.values()))
    assert icp_eval.metrics["add_s"]["mean"] >= gt_eval.metrics["add_s"]["mean"]


def test_fsnet_train_testing_with_icp_equals_fsnet_eval_and_scores_the_refined_translation(icp_eval, linemod_ckpt,
                                                                                           tiny_bop, tmp_path):
    from fsnet.cli.train import train

    def test_run(name, *extra):
        train(linemod_pose_config(tiny_bop[0], tmp_path / name, "train=false", f"ckpt_path={linemod_ckpt}", *extra))
        return json.loads((tmp_path / name / "run" / "metrics.json").read_text())  # the test's document

    plain, refined = test_run("plain"), test_run("icp", "model.icp_iterations=20")
    assert refined["add_s"] == pytest.approx(icp_eval.metrics["add_s"], abs=1e-9)
    assert refined["add_s_auc"] == pytest.approx(icp_eval.metrics["add_s_auc"], abs=1e-6)
    error = "translation_error_cm"  # of the final poses: the refined ones
    assert refined["residual_error"][error]["mean"] < plain["residual_error"][error]["mean"]


def test_icp_refinement_needs_the_object_models(linemod_ckpt, pose_ckpt):
    from fsnet.inference.pose_estimator import PoseEstimator

    with pytest.raises(ValueError, match="refining poses needs every object's model; give object_models"):
        PoseEstimator.from_checkpoints(linemod_ckpt, test_time={"icp_iterations": 5})
    with pytest.raises(FileNotFoundError, match="obj_000001.ply: no model of object 1"):
        PoseEstimator.from_checkpoints(pose_ckpt, test_time={"icp_iterations": 5}, object_models=linemod_ckpt.parent)


def test_icp_can_leave_the_symmetric_objects_as_the_network_gives_them(gt_eval, icp_eval, linemod_ckpt, tiny_bop,
                                                                       tmp_path):
    result = evaluate(eval_config(f"pose_ckpt={linemod_ckpt}", f"data.root={tiny_bop[0]}", f"out={tmp_path}",
                                  "draw_frames=0", "test_time.icp_iterations=20", "test_time.icp_symmetric=false"))
    poses = {name: {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(r.out / "results.csv")}
             for name, r in (("mixed", result), ("network", gt_eval), ("refined", icp_eval))}
    for key, e in poses["mixed"].items():
        # Object 10 (2-fold symmetric, ADD-S) keeps the network's pose, object 1 gets the refined one.
        expected = poses["network" if key[2] == 10 else "refined"][key]
        np.testing.assert_allclose(e.R, expected.R, atol=1e-5)
        np.testing.assert_allclose(e.t, expected.t, atol=1e-3)
    assert {key[2] for key in poses["mixed"]} == {1, 10}
    assert any(not np.allclose(poses["network"][k].t, poses["refined"][k].t, atol=1e-3) for k in poses["mixed"]
               if k[2] == 10)  # the choice matters for object 10


def test_pose_error_breakdown_takes_the_test_time_choices(linemod_ckpt, tiny_bop, capsys):
    from experiment_scripts import load_experiment

    breakdown = load_experiment("pose_error_breakdown")
    overrides = [str(linemod_ckpt), f"data.root={tiny_bop[0]}", "+experiment=linemod", "data.objects=null",
                 "data.val_split=test", "data.val_frames=2", "data.test_points.n_points=128"]
    tables = []
    for extra in ([], ["--test-time", "icp_iterations=20"]):
        breakdown.main([*overrides, *extra])
        tables.append(capsys.readouterr().out.strip().splitlines())
    assert tables[0][0] == tables[1][0] and tables[0][1].startswith("obj_000001")
    assert tables[0][-1] != tables[1][-1]  # the refined poses have other errors
    counts = []
    for table in tables:
        found = re.search(r"ADD\(-S\) failures: (\d+) of (\d+) objects.*ground-truth mask instead of the predicted "
                          r"one (\d+) failures", "\n".join(table))
        counts.append([int(g) for g in found.groups()])
    assert counts[0][0] == counts[0][2]  # without ICP the mask changes no pose
    assert all(0 <= c[2] <= c[1] for c in counts)
    with pytest.raises(SystemExit, match="data comes from the overrides"):
        breakdown.main([*overrides, "--test-time", "sphere_factor=1.2"])


def test_the_linemod_icp_preset_sets_validations_choices_and_a_later_override_wins(linemod_ckpt):
    from fsnet.geometry.icp import IcpRefinement
    from fsnet.inference.checkpoint import build_module, load_checkpoint, with_test_time_choices

    cfg = eval_config(f"pose_ckpt={linemod_ckpt}", "+test_time=linemod_icp", "test_time.icp_iterations=50")
    chosen = {k: v for k, v in dict(cfg.test_time).items() if v is not None}
    contents = with_test_time_choices(load_checkpoint(linemod_ckpt, "pose"), chosen)
    module = build_module(contents)
    assert module.refinement == IcpRefinement(iterations=50, keep_fraction=1.0, yaw_steps=6, yaw_step_deg=30.0,
                                              gate_start=0.03, gate_end=0.01, inlier_distance=0.006)
    assert module.hparams.icp_symmetric is False and list(contents.data["test_points"]["centre"]) == ["box_median"]
