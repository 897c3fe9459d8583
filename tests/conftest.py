"""Fixtures shared by the test folders: small point clouds, the native kernels, the tiny FS-Net preset, a tiny
NOCS-layout dataset (``nocs_tiny``) built once per module with private copies, and a tiny synthetic dataset
(``tiny_root``) generated once per session, the checkpoints of seconds-long FS-Net and detector runs on it
(``pose_ckpt``, ``detector_ckpt``; :mod:`tiny_runs`), and a tiny BOP-layout dataset (``bop_tiny``) built once per
module with private copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import get_class
from omegaconf import OmegaConf

import tiny_runs
from bop_tiny import build_tiny_bop
from fsnet.ops import native_kernel_error
from fsnet.utils.config import compose_app_config, compose_config
from nocs_tiny import build_tiny_nocs


@pytest.fixture
def cloud():
    """``make(b=2, n=64, seed=0, dtype=float32)``: (b, n, 3) Gaussian points, 5 cm spread, about 0.7 m away."""

    def make(b=2, n=64, seed=0, dtype=torch.float32):
        g = torch.Generator().manual_seed(seed)
        return (torch.randn(b, n, 3, generator=g) * 0.05 + torch.tensor([0.1, -0.05, 0.7])).to(dtype)

    return make


@pytest.fixture
def needs_native():
    """Skip the test unless the compiled kernels of :mod:`fsnet.ops.native` build here."""
    error = native_kernel_error()
    if error is not None:
        pytest.skip(f"native kernel not buildable here: {error}")


@pytest.fixture(scope="session")
def tiny_net_config():
    """``model.net`` of ``model=fsnet_tiny`` (``conf/model/fsnet_tiny.yaml``), composed as training does."""
    return compose_config("train", ["model=fsnet_tiny"]).model.net


@pytest.fixture
def tiny_fsnet(tiny_net_config):
    """``make(**overrides)``: the tiny preset's FSNet, keyword arguments overriding the config's (called
    directly, not through ``hydra.utils.instantiate``, so that its errors reach the test unwrapped)."""
    kwargs = OmegaConf.to_container(tiny_net_config, resolve=True)
    target = get_class(kwargs.pop("_target_"))
    return lambda **overrides: target(**{**kwargs, **overrides})


@pytest.fixture(scope="module")
def tiny_nocs(tmp_path_factory) -> tuple[Path, dict[str, dict]]:
    """(root, arrays per frame) of a tiny dataset built once per test module; do not modify it."""
    root = tmp_path_factory.mktemp("nocs") / "NOCS"
    return root, build_tiny_nocs(root)


@pytest.fixture
def tiny_copy(tiny_nocs, tmp_path) -> Path:
    """A private copy of the tiny dataset that a test may break."""
    root = tmp_path / "NOCS"
    shutil.copytree(tiny_nocs[0], root)
    return root


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    """A tiny synthetic dataset (8 train / 4 test frames at 160x120, one instance per category), once per session."""
    from fsnet.synth.generate import generate_dataset

    root = tmp_path_factory.mktemp("synthetic") / "data"
    generate_dataset(compose_app_config("synth", [
        f"root={root}", "train_frames=8", "test_frames=4", "frames_per_scene=4", "camera.width=160",
        "camera.height=120", "workers=1", "progress=false", "models.train_per_category=1",
        "models.test_per_category=1"]))
    GlobalHydra.instance().clear()
    return root


@pytest.fixture(scope="session")
def pose_ckpt(tiny_root, tmp_path_factory) -> Path:
    """last.ckpt of the tiny FS-Net run (self-describing)."""
    from fsnet.cli.train import train

    out = tmp_path_factory.mktemp("pose_run")
    train(tiny_runs.pose_config(tiny_root, out, "test=false"))
    return out / "run" / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="session")
def detector_ckpt(tiny_root, tmp_path_factory) -> Path:
    """last.ckpt of the tiny detector run (self-describing)."""
    from fsnet.cli.train import train

    out = tmp_path_factory.mktemp("detector_run")
    train(tiny_runs.detector_config(tiny_root, out))
    return out / "run" / "checkpoints" / "last.ckpt"
@pytest.fixture(scope="module")
def tiny_bop(tmp_path_factory) -> tuple[Path, dict]:
    """(root, what was written) of a tiny BOP dataset (``tests/bop_tiny.py``) built once per test module; do
    not modify it."""
    root = tmp_path_factory.mktemp("bop") / "LM"
    return root, build_tiny_bop(root)


@pytest.fixture
def tiny_bop_copy(tiny_bop, tmp_path) -> Path:
    """A private copy of the tiny BOP dataset that a test may break."""
    root = tmp_path / "LM"
    shutil.copytree(tiny_bop[0], root)
    return root
