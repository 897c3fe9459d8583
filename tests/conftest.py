"""Shared fixtures: a tiny NOCS-layout dataset (``nocs_tiny``) built once per module, and private copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from nocs_tiny import build_tiny_nocs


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
