"""Checkpoints of a briefly trained tiny FS-Net and tiny detector on the tiny synthetic dataset (``tiny_root``),
written by ``fsnet-train`` once per session, and the configs that made them."""

from __future__ import annotations

from pathlib import Path

import pytest
from inference_runs import detector_config, pose_config


@pytest.fixture(scope="session")
def pose_ckpt(tiny_root, tmp_path_factory) -> Path:
    """last.ckpt of the tiny FS-Net run (self-describing)."""
    from fsnet.cli.train import train

    out = tmp_path_factory.mktemp("pose_run")
    train(pose_config(tiny_root, out, "test=false"))
    return out / "run" / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="session")
def detector_ckpt(tiny_root, tmp_path_factory) -> Path:
    """last.ckpt of the tiny detector run (self-describing)."""
    from fsnet.cli.train import train

    out = tmp_path_factory.mktemp("detector_run")
    train(detector_config(tiny_root, out))
    return out / "run" / "checkpoints" / "last.ckpt"
