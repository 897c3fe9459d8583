"""Where the packaged Hydra configs live, and composing them outside a Hydra app (tests, notebooks)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig

CONFIG_DIR: Path = Path(__file__).resolve().parents[1] / "conf"
"""``src/fsnet/conf`` (the repository's ``conf/`` links to it); installed with the package."""


def compose_config(config_name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with Hydra overrides, independent of the working directory.

    Inside a running fsnet Hydra app (whose search path is this same folder) the app's instance is used.
    """
    if GlobalHydra.instance().is_initialized():
        return compose(config_name=config_name, overrides=list(overrides), return_hydra_config=True)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name=config_name, overrides=list(overrides), return_hydra_config=True)
