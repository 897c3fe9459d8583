"""fsnet-train for the 2D detector: both experiments run, detections hand over to the pose pipeline."""

from __future__ import annotations

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fsnet.cli.train import datamodule_config, train
from fsnet.formats.detections import load_detections, parse_detections
from fsnet.utils.config import compose_config


@pytest.mark.parametrize("experiment", ["detector", "detector_tiny"])
def test_fast_dev_run_of_both_detector_experiments(detector_cfg, experiment, tmp_path):
    cfg = detector_cfg(f"+experiment={experiment}", "debug=fdr")
    assert cfg.task_name == experiment
    results = train(cfg)
    table = results["test"]["table"]
    assert set(table) >= {"map", "map_50", "map_75", "per_class"} and 0.0 <= table["map_50"] <= 1.0
    detections = load_detections(results["test"]["detections_file"])
    # fast_dev_run tests one batch (2 frames): every detection names one of the test frames.
    assert {d.frame for d in detections} <= {f"test/scene_{s}/{i:04d}" for s in range(1, 9) for i in range(4)}


def test_tiny_detector_learns_anchors_and_its_detections_feed_the_pose_network(detector_cfg, tmp_path, capsys):
    cfg = detector_cfg("+experiment=detector_tiny", "trainer.max_epochs=2", "trainer.limit_train_batches=2",
                       "trainer.num_sanity_val_steps=0", "model.conf_threshold=0.0001", "model.max_detections=20",
                       "model.detections_min_score=0.0",
                       "callbacks.model_checkpoint.monitor=null")
    results = train(cfg)
    assert "val" in results and results["val"]["table"]["map_50"] >= 0.0
    path = results["test"]["detections_file"]
    detections = load_detections(path)
    assert detections and all(d.centre is not None for d in detections)
    for d in detections:  # the centre pixel lies in the box, the box in the 160x120 frame
        y1, x1, y2, x2 = d.box
        assert 0 <= y1 < y2 <= 120 and 0 <= x1 < x2 <= 160 and y1 <= d.centre[0] < y2 and x1 <= d.centre[1] < x2
    # trainer.predict gives the same detections as the test wrote.
    import lightning as L

    GlobalHydra.instance().clear()
    model = instantiate(cfg.model, _convert_="all")
    model.load_state_dict(torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"])
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    predicted = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False).predict(model, datamodule)
    key = lambda d: (d.frame, -d.score, d.box)  # noqa: E731
    assert sorted(parse_detections([d for batch in predicted for d in batch]), key=key) == sorted(detections, key=key)
    # Hand-over: the pose pipeline's test split reads them.
    GlobalHydra.instance().clear()
    from conftest import tiny_overrides

    def pose_cfg(*extra: str):
        GlobalHydra.instance().clear()
        c = compose_config("train", tiny_overrides(cfg.data.root, tmp_path / "pose", "+experiment=med5", *extra))
        OmegaConf.update(c, "paths.output_dir", str(tmp_path / "pose_run"), force_add=True)
        return c

    on_detections = pose_cfg("data.test_boxes=detections", f"data.detections={path}")
    datamodule = instantiate(on_detections.data, _convert_="all")
    datamodule.setup("test")
    assert len(datamodule.test_set) == len(detections)
    # As `make demo` does: a (very short) pose training, then its checkpoint tested on the detector's boxes.
    train(pose_cfg("trainer.max_epochs=1", "trainer.limit_train_batches=2", "trainer.num_sanity_val_steps=0",
                   "test=false"))
    checkpoint = tmp_path / "pose_run" / "checkpoints" / "last.ckpt"
    model_results = train(pose_cfg("train=false", f"ckpt_path={checkpoint}", "data.test_boxes=detections",
                                   f"data.detections={path}"))
    assert "IoU50" in model_results["test"]["exact"]
    assert "test split, detector boxes" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError):  # train=false really tests ckpt_path's weights
        train(pose_cfg("train=false", f"ckpt_path={tmp_path / 'missing.ckpt'}"))


@pytest.mark.slow
def test_two_process_ddp_gathers_every_test_frames_detections(detector_cfg, tmp_path):
    out = tmp_path / "dets.json"
    cfg = detector_cfg("+experiment=detector_tiny", "+trainer.strategy=ddp_spawn", "trainer.devices=2",
                       "trainer.max_epochs=1", "trainer.limit_train_batches=1", "trainer.num_sanity_val_steps=0",
                       "data.eval_batch_size=1", "model.conf_threshold=0.0", "model.detections_min_score=0.0",
                       "model.max_detections=3", f"model.detections_file={out}",
                       "callbacks.model_checkpoint.monitor=null")
    train(cfg)
    frames = {d.frame for d in load_detections(out)}
    assert len(frames) == 4  # the tiny test split: each rank saw half of it, rank 0 wrote all


def test_validation_pictures_reach_tensorboard(tiny_root, tmp_path):
    from conftest import detector_overrides, train_and_read_tensorboard

    overrides = [o for o in detector_overrides(tiny_root, tmp_path) if o != "~logger.tensorboard"]
    tags = train_and_read_tensorboard(
        [*overrides, "+experiment=detector_tiny", "trainer.max_epochs=1", "trainer.limit_train_batches=1",
         "trainer.num_sanity_val_steps=0", "test=false", "callbacks.detection_images.min_score=0.0",
         "callbacks.model_checkpoint.monitor=null"],
        tmp_path,
    )  # fmt: skip
    assert "val/detections" in tags["images"]
    assert "val/map_50" in tags["scalars"]
