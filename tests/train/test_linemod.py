"""The LINEMOD pipeline on the tiny BOP folder, as the NOCS one runs: fsnet-train +experiment=linemod (ADD(-S) at
test, the one-hot over the data's objects), the detector on data=linemod_frames, and the pose network tested on
the detector's boxes."""

from __future__ import annotations

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from fsnet.cli.train import train
from fsnet.formats.detections import load_detections
from fsnet.utils.config import compose_config
from tiny_runs import detector_overrides, tiny_overrides


def compose(overrides, root, out, *extra):
    GlobalHydra.instance().clear()
    cfg = compose_config("train", overrides(root, out, *extra))
    OmegaConf.update(cfg, "paths.output_dir", str(out / "run"), force_add=True)
    GlobalHydra.instance().clear()
    return cfg


def pose_overrides(root, out, *extra):
    return [*tiny_overrides(root, out, "+experiment=linemod"), "data.objects=null", "data.val_split=test",
            "data.val_frames=2",
            "data.train_points.min_object_points=5", "data.test_points.n_points=128", "data.batch_size=2", *extra]


def test_instance_level_training_tests_with_add_over_the_data_objects(tiny_bop, tmp_path, capsys):
    cfg = compose(pose_overrides, tiny_bop[0], tmp_path, "trainer.max_epochs=2", "trainer.num_sanity_val_steps=0")
    results = train(cfg)
    assert cfg.model.net.num_categories == 2  # from the data, not from the six NOCS categories
    for stage in ("val", "test"):
        assert set(results[stage]["add_s"]) == {"obj_000001", "obj_000010", "mean"}
    assert results["test"]["num_targets"] == {"obj_000001": 2, "obj_000010": 2}
    assert all(0 <= v <= 1 for v in results["test"]["add_s_auc"].values())
    assert "test split, ground-truth boxes, ADD(-S)" in capsys.readouterr().out
    checkpoint = tmp_path / "run" / "checkpoints" / "last.ckpt"
    state = torch.load(checkpoint, weights_only=True)["state_dict"]
    assert state["net.seg_head.first.weight"].shape[1] > 0  # the checkpoint loads weights-only


def test_detector_on_bop_frames_and_pose_on_its_boxes(tiny_bop, tmp_path):
    root = tiny_bop[0]
    cfg = compose(detector_overrides, root, tmp_path / "det", "+experiment=detector_tiny", "data=linemod_frames",
                  "data.objects=null", "data.val_split=test",
                  "data.val_frames=1", "trainer.max_epochs=1", "trainer.num_sanity_val_steps=0",
                  "model.conf_threshold=0.0001", "model.max_detections=20", "model.detections_min_score=0.0",
                  "callbacks.model_checkpoint.monitor=null")
    results = train(cfg)
    assert cfg.model.net.num_classes == 2
    detections = load_detections(results["test"]["detections_file"], class_ids=(1, 10))
    assert detections and {d.frame for d in detections} <= {"test/000001/000000", "test/000001/000003",
                                                            "test/000002/000005"}
    assert {d.class_id for d in detections} <= {1, 10}
    pose = compose(pose_overrides, root, tmp_path / "pose", "trainer.max_epochs=1", "trainer.num_sanity_val_steps=0",
                   "test=false")
    train(pose)
    tested = train(compose(pose_overrides, root, tmp_path / "pose", "train=false",
                           f"ckpt_path={tmp_path / 'pose' / 'run' / 'checkpoints' / 'last.ckpt'}",
                           "data.test_boxes=detections", f"data.detections={results['test']['detections_file']}"))
    assert tested["test"]["num_targets"] == {"obj_000001": 2, "obj_000010": 2}  # unmatched targets count as misses

    # Both checkpoints carry the data's classes: the estimator reports BOP object ids and names.
    from fsnet.formats.bop.layout import BopLayout
    from fsnet.inference import PoseEstimator

    estimator = PoseEstimator.from_checkpoints(pose=tmp_path / "pose" / "run" / "checkpoints" / "last.ckpt",
                                               detector=tmp_path / "det" / "run" / "checkpoints" / "last.ckpt")
    assert estimator.classes.ids == (1, 10)
    image = BopLayout(root).images("test")[0]
    color, depth = image.load_color(), image.load_depth()
    gt = next(g for g in image.gts if g.obj_id == 10)
    y1, x1, y2, x2 = gt.box
    box = (x1, y1, x2, y2)
    frame = estimator.estimate(color, depth, image.K, boxes=[(10, box, 0.9)],
                               depth_scale=image.depth_scale / 1000)
    assert [(o.class_id, o.category) for o in frame.objects] == [(10, "obj_000010")]
    assert all((o.class_id, o.category) in {(1, "obj_000001"), (10, "obj_000010")}
               for o in estimator.estimate(color, depth, image.K, depth_scale=image.depth_scale / 1000).objects)
    with pytest.raises(ValueError, match=r"expected one of \[1, 10\]"):
        estimator.estimate(color, depth, image.K, boxes=[(3, box, 0.9)])


@pytest.mark.parametrize("data", ["linemod", "linemod_synthetic", "linemod_frames"])
def test_the_linemod_data_configs_compose(data):
    GlobalHydra.instance().clear()
    cfg = compose_config("train", [f"data={data}"])
    GlobalHydra.instance().clear()
    assert cfg.data.objects == [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]
    assert cfg.data.test_targets == "test_targets_bop19.json"
    assert (cfg.data.generate is None) == (data == "linemod")


@pytest.mark.slow
def test_the_residual_part_trains_alone_on_bop_data_with_per_object_errors_and_add_from_a_shape_checkpoint(
        tiny_bop, tmp_path):
    import json

    root = tiny_bop[0]
    short = ("trainer.max_epochs=1", "trainer.num_sanity_val_steps=0")
    train(compose(pose_overrides, root, tmp_path / "shape", *short, "model.loss.res=0", "test=false"))
    shape_ckpt = tmp_path / "shape" / "run" / "checkpoints" / "last.ckpt"

    def residual_overrides(root, out, *extra):
        own = ("+experiment=linemod", "model=fsnet_tiny", "callbacks.model_checkpoint.monitor=null")
        return [*(o for o in pose_overrides(root, out) if o not in own), "+experiment=residual",
                "data=linemod_synthetic", "model=residual_tiny", *extra]

    objects = {"obj_000001", "obj_000010", "mean"}
    for name, extra in (("gt", ()), ("shape", (f"model.shape_ckpt={shape_ckpt}",))):
        results = train(compose(residual_overrides, root, tmp_path / name, *short, *extra))
        doc = json.loads((tmp_path / name / "run" / "metrics.json").read_text())
        assert set(doc["residual_error"]["translation_error_cm"]) == objects
        assert all(v is not None and v >= 0 for v in doc["residual_error"]["size_error_cm"].values())
        if name == "gt":  # no rotation: no ADD(-S)
            assert results["test"] == {} and "add_s" not in doc
        else:
            assert set(results["test"]["add_s"]) == objects and doc["add_s"] == results["test"]["add_s"]
