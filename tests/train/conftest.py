"""The composed training config for fast CPU runs on the tiny synthetic dataset (``tiny_root``, tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from fsnet.utils.config import compose_config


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


def _composer(overrides, root: Path, tmp_path: Path):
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


@pytest.fixture()
def make_cfg(tiny_root, tmp_path):
    """Compose ``conf/train.yaml`` for a tiny pose run; clears Hydra's global state afterwards."""
    yield _composer(tiny_overrides, tiny_root, tmp_path)
    GlobalHydra.instance().clear()


@pytest.fixture()
def detector_cfg(tiny_root, tmp_path):
    """Compose ``conf/train.yaml`` for a tiny detector run; clears Hydra's global state afterwards."""
    yield _composer(detector_overrides, tiny_root, tmp_path)
    GlobalHydra.instance().clear()
