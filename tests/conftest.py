"""Fixtures shared by the test folders: small point clouds, the native kernels, the tiny FS-Net preset, and a
tiny NOCS-layout dataset (``nocs_tiny``) and a tiny BOP-layout dataset (``bop_tiny``), each built once per module
with private copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from hydra.utils import get_class
from omegaconf import OmegaConf

from bop_tiny import build_tiny_bop
from fsnet.ops import native_kernel_error
from fsnet.utils.config import compose_config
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
