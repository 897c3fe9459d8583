"""Fixtures of the training tests: composed configs of tiny pose and detector runs (their overrides are in
tests/tiny_runs.py; ``tiny_root`` is in tests/conftest.py)."""

from __future__ import annotations

import pytest
from hydra.core.global_hydra import GlobalHydra

from tiny_runs import composer, detector_overrides, tiny_overrides


@pytest.fixture()
def make_cfg(tiny_root, tmp_path):
    """Compose ``conf/train.yaml`` for a tiny pose run; clears Hydra's global state afterwards."""
    yield composer(tiny_overrides, tiny_root, tmp_path)
    GlobalHydra.instance().clear()


@pytest.fixture()
def detector_cfg(tiny_root, tmp_path):
    """Compose ``conf/train.yaml`` for a tiny detector run; clears Hydra's global state afterwards."""
    yield composer(detector_overrides, tiny_root, tmp_path)
    GlobalHydra.instance().clear()
