"""fsnet-train for the 2D detector: both experiments run, detections hand over to the pose pipeline."""

from __future__ import annotations

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fsnet.cli.train import datamodule_config, train
from fsnet.constants import CATEGORIES
from fsnet.formats.detections import load_detections, parse_detections
from fsnet.utils.config import compose_config


@pytest.mark.parametrize("experiment", ["detector", "detector_tiny"])
def test_fast_dev_run_of_both_detector_experiments(detector_cfg, experiment, tmp_path, monkeypatch):
    # fast_dev_run: one training step, one validation and one test batch (2 frames). Spies record the weights
    # at the start of training, the trainer and model that test, and every DetectionMAP update.
    import lightning as L

    from fsnet.metrics.detection_map import DetectionMAP
    from fsnet.models.detector_module import DetectorModule

    seen, updates = {}, []
    real_test, real_update = L.Trainer.test, DetectionMAP.update

    def train_start(self):  # after the module's setup (the detector initialises its output biases there)
        seen["initial"] = {k: v.detach().clone() for k, v in self.named_parameters()}

    def test(self, model, *args, **kwargs):
        seen.update(trainer=self, model=model)
        return real_test(self, model, *args, **kwargs)

    def update(self, preds, target):
        updates.append((self, preds, target))
        return real_update(self, preds, target)

    monkeypatch.setattr(DetectorModule, "on_train_start", train_start)
    monkeypatch.setattr(L.Trainer, "test", test)
    monkeypatch.setattr(DetectionMAP, "update", update)
    cfg = detector_cfg(f"+experiment={experiment}", "debug=fdr")
    assert cfg.task_name == experiment
    results = train(cfg)
    trainer, model = seen["trainer"], seen["model"]
    assert trainer.global_step == 1  # the optimiser stepped and moved the weights
    assert not all(torch.equal(seen["initial"][k], v) for k, v in model.named_parameters())
    assert all(torch.isfinite(v) for k, v in trainer.callback_metrics.items() if "loss" in k)
    # The test metric got the network's detections and the ground truth of the test batch's frames.
    ((_, preds, target),) = [(m, p, t) for m, p, t in updates if m is model.metrics["test"]]
    batch = next(iter(trainer.datamodule.test_dataloader()))
    with torch.no_grad():
        expected = model.eval().predict_frames(batch)
    assert len(preds) == len(target) == len(batch["frame"]) == 2
    for p, e, t, boxes, labels in zip(preds, expected, target, batch["gt_boxes"], batch["gt_labels"], strict=True):
        assert all(torch.equal(p[k], e[k]) for k in ("boxes", "scores", "labels"))
        assert torch.equal(t["boxes"], boxes) and torch.equal(t["labels"], labels) and len(labels) > 0
    table = results["test"]["table"]
    assert set(table) >= {"map", "map_50", "map_75", "per_class"} and 0.0 <= table["map_50"] <= 1.0
    # The reported numbers are the metric of exactly these inputs, per class for the classes in these frames.
    metric = DetectionMAP(num_classes=model.net.num_classes)
    metric.update(preds, target)
    recomputed = metric.compute()
    assert table["map_50"] == float(recomputed["map_50"]) and table["map"] == float(recomputed["map"])
    present = {CATEGORIES[c] for labels in batch["gt_labels"] for c in labels.tolist()}
    assert set(table["per_class"]) == present
    detections = load_detections(results["test"]["detections_file"])
    # fast_dev_run tests one batch (2 frames): every detection names one of them.
    assert {d.frame for d in detections} <= set(batch["frame"])


def test_tiny_detector_learns_anchors_and_its_detections_feed_the_pose_network(detector_cfg, tmp_path, capsys):
    cfg = detector_cfg("+experiment=detector_tiny", "trainer.max_epochs=2", "trainer.limit_train_batches=2",
                       "trainer.num_sanity_val_steps=0", "model.conf_threshold=0.0001", "model.max_detections=20",
                       "model.detections_min_score=0.0",
                       "callbacks.model_checkpoint.monitor=null")
    results = train(cfg)
    # Anchors from k-means on the training boxes (fit start), kept in the checkpoint; validation on the
    # classes of its 2 frames.
    from fsnet.models.components.anchors import kmeans_anchors

    data = instantiate(datamodule_config(cfg), _convert_="all")
    data.setup("fit")
    checkpoint = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)
    wh = torch.as_tensor(data.train_set.all_boxes_wh(), dtype=torch.float32)
    anchors = checkpoint["state_dict"]["net.anchors"]
    assert torch.equal(anchors, kmeans_anchors(wh, anchors[..., 0].numel(), seed=0).reshape(anchors.shape))
    assert checkpoint["global_step"] == 4
    val_classes = {CATEGORIES[c] for batch in data.val_dataloader() for labels in batch["gt_labels"]
                   for c in labels.tolist()}
    assert set(results["val"]["table"]["per_class"]) == val_classes and val_classes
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
    model.load_state_dict(checkpoint["state_dict"])
    datamodule = instantiate(datamodule_config(cfg), _convert_="all")
    predicted = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False).predict(model, datamodule)
    key = lambda d: (d.frame, -d.score, d.box)  # noqa: E731
    assert sorted(parse_detections([d for batch in predicted for d in batch]), key=key) == sorted(detections, key=key)
    # Hand-over: the pose pipeline's test split reads them.
    GlobalHydra.instance().clear()
    from tiny_runs import tiny_overrides

    def pose_cfg(*extra: str):
        GlobalHydra.instance().clear()
        c = compose_config("train", tiny_overrides(cfg.data.root, tmp_path / "pose", "+experiment=med5", *extra))
        OmegaConf.update(c, "paths.output_dir", str(tmp_path / "pose_run"), force_add=True)
        return c

    on_detections = pose_cfg("data.test_boxes=detections", f"data.detections={path}")
    datamodule = instantiate(datamodule_config(on_detections), _convert_="all")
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
    from fsnet.inference.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="missing.ckpt: no such checkpoint file"):  # train=false really
        train(pose_cfg("train=false", f"ckpt_path={tmp_path / 'missing.ckpt'}"))          # tests ckpt_path's weights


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
    from tiny_runs import detector_overrides, train_and_read_tensorboard

    overrides = [o for o in detector_overrides(tiny_root, tmp_path) if o != "~logger.tensorboard"]
    tags = train_and_read_tensorboard(
        [*overrides, "+experiment=detector_tiny", "trainer.max_epochs=1", "trainer.limit_train_batches=1",
         "trainer.num_sanity_val_steps=0", "test=false", "callbacks.detection_images.min_score=0.0",
         "callbacks.model_checkpoint.monitor=null"],
        tmp_path,
    )  # fmt: skip
    assert "val/detections" in tags["images"]
    assert "val/map_50" in tags["scalars"]
