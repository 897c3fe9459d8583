"""Configs of the seconds-long training runs that the tests use (a plain module that test files of any folder
import, unlike a conftest: the ``pose_ckpt`` and ``detector_ckpt`` fixtures are in tests/conftest.py, the
``make_cfg`` and ``detector_cfg`` fixtures in tests/train/conftest.py)."""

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


def tiny_overrides(root: Path, out: Path, *extra: str) -> list[str]:
    """Overrides for a seconds-long CPU run on the tiny dataset, outputs under ``out``."""
    return [f"data.root={root}", f"paths.log_dir={out}", "model=fsnet_tiny", "data.batch_size=4",
            "data.num_workers=0", "data.persistent_workers=false", "data.val_frames=2",
            "data.train_points.n_points=128", "data.train_points.min_object_points=10",
            "~callbacks.progress_bar", "~callbacks.lr_monitor", "~callbacks.pose_images",
            "trainer.enable_progress_bar=false", "~logger.tensorboard",
            "callbacks.model_checkpoint.monitor=null", "hydra.job.chdir=false", *extra]


def detector_overrides(root: Path, out: Path, *extra: str) -> list[str]:
    """Overrides for a seconds-long CPU run of a detector experiment on the tiny dataset (160x120 frames)."""
    return [f"data.root={root}", f"paths.log_dir={out}", "data.image_size=[64,96]", "data.batch_size=2",
            "data.num_workers=0", "data.persistent_workers=false", "data.val_frames=2",
            "~callbacks.progress_bar", "~callbacks.lr_monitor", "trainer.enable_progress_bar=false",
            "~logger.tensorboard", "hydra.job.chdir=false", *extra]


def composer(overrides, root: Path, tmp_path: Path):
    """Compose ``conf/train.yaml`` with ``overrides(root, tmp_path, *extra)``, outputs in ``tmp_path/run``."""
    def _make(*extra: str):
        cfg = compose_config("train", overrides(root, tmp_path, *extra))
        # paths.output_dir points at hydra:runtime.output_dir, which only exists inside a Hydra app.
        OmegaConf.update(cfg, "paths.output_dir", str(tmp_path / "run"), force_add=True)
        return cfg

    return _make


def train_and_read_tensorboard(overrides: list[str], out: Path) -> dict[str, list[str]]:
    """Train ``conf/train.yaml`` with ``overrides`` (which must keep the TensorBoard logger), outputs in
    ``out / "run"``; returns the tags of the one event file written there (``images``, ``scalars``, ...)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from fsnet.cli.train import train

    cfg = compose_config("train", overrides)
    OmegaConf.update(cfg, "paths.output_dir", str(out / "run"), force_add=True)
    GlobalHydra.instance().clear()
    train(cfg)
    (events,) = (out / "run").rglob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    return accumulator.Tags()
