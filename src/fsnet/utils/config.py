"""Where the packaged Hydra configs live, and composing them outside a Hydra app (tests, notebooks)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, ListConfig, OmegaConf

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


def compose_app_config(config_name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """The configuration one fsnet app (e.g. ``synth``) would run with, composed from inside another app or a
    test: :func:`compose_config` without the ``hydra`` node (unresolved, so ``${...}`` keep their meaning)."""
    cfg = OmegaConf.to_container(compose_config(config_name, overrides), resolve=False)
    cfg.pop("hydra", None)
    return OmegaConf.create(cfg)


def to_plain(value: Any) -> Any:
    """OmegaConf containers -> plain dicts/lists (resolved); anything else unchanged. Hydra passes nested
    mappings of an instantiated object as DictConfig, and checkpoints must hold plain values."""
    if isinstance(value, (DictConfig, ListConfig)):
        return OmegaConf.to_container(value, resolve=True)
    return value
