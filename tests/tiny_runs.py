"""Configs of the seconds-long training runs whose checkpoints the inference and command tests use (a plain module
that test files of any folder import; the ``pose_ckpt`` and ``detector_ckpt`` fixtures are in tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from fsnet.utils.config import compose_config

QUIET = ("~callbacks.progress_bar", "~callbacks.lr_monitor", "trainer.enable_progress_bar=false",
         "~logger.tensorboard", "hydra.job.chdir=false", "data.num_workers=0", "data.persistent_workers=false",
         "callbacks.model_checkpoint.monitor=null")


def pose_config(root: Path, out: Path, *extra: str):
    """``conf/train.yaml`` for a seconds-long tiny FS-Net run on ``root``, outputs under ``out``."""
    GlobalHydra.instance().clear()
    cfg = compose_config("train", [
        f"data.root={root}", f"paths.log_dir={out}", "+experiment=med5", "model=fsnet_tiny", "data.batch_size=4",
        "data.val_frames=2", "data.train_points.n_points=128", "data.train_points.min_object_points=10",
        "~callbacks.pose_images", "trainer.max_epochs=1", "trainer.limit_train_batches=3",
        "trainer.limit_val_batches=1", "trainer.num_sanity_val_steps=0", *QUIET, *extra])
    OmegaConf.update(cfg, "paths.output_dir", str(out / "run"), force_add=True)
    GlobalHydra.instance().clear()
    return cfg


def detector_config(root: Path, out: Path, *extra: str):
    """``conf/train.yaml`` for a seconds-long YOLOv3-tiny run on ``root`` (96x128 input)."""
    GlobalHydra.instance().clear()
    cfg = compose_config("train", [
        f"data.root={root}", f"paths.log_dir={out}", "+experiment=detector_tiny", "data.image_size=[96,128]",
        "data.batch_size=2", "data.val_frames=1", "trainer.max_epochs=1", "trainer.limit_train_batches=2",
        "trainer.limit_val_batches=1", "trainer.num_sanity_val_steps=0", "test=false", "model.max_detections=5",
        "model.conf_threshold=0.0001", "model.detections_min_score=0.0", *QUIET, *extra])
    OmegaConf.update(cfg, "paths.output_dir", str(out / "run"), force_add=True)
    GlobalHydra.instance().clear()
    return cfg


def linemod_pose_config(root: Path, out: Path, *extra: str):
    """``conf/train.yaml`` for a seconds-long tiny FS-Net ``+experiment=linemod`` run on the BOP folder ``root``
    (every object of its models_info), outputs under ``out``."""
    GlobalHydra.instance().clear()
    cfg = compose_config("train", [
        f"data.root={root}", f"paths.log_dir={out}", "+experiment=linemod", "model=fsnet_tiny", "data.objects=null",
        "data.val_split=test", "data.val_frames=2", "data.batch_size=2", "data.train_points.n_points=128",
        "data.train_points.min_object_points=5", "data.test_points.n_points=128", "~callbacks.pose_images",
        "trainer.max_epochs=1", "trainer.num_sanity_val_steps=0", *QUIET, *extra])
    OmegaConf.update(cfg, "paths.output_dir", str(out / "run"), force_add=True)
    GlobalHydra.instance().clear()
    return cfg
