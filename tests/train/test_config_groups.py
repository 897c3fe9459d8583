"""One config group decides each thing: schedules the compute budget, data configs the data, model and experiment
configs the method (loss weights included). Every schedule composes with the command its file documents."""

from __future__ import annotations

import re

import pytest
from omegaconf import OmegaConf

from fsnet.utils.config import CONFIG_DIR, compose_config

SCHEDULES = sorted(p.stem for p in (CONFIG_DIR / "schedule").glob("*.yaml"))


def documented_overrides(name: str) -> list[str]:
    """The overrides of the ``fsnet-train ...`` command in the schedule file's comment."""
    text = (CONFIG_DIR / "schedule" / f"{name}.yaml").read_text()
    (command,) = re.findall(r"#\s+fsnet-train (.+)", text)
    return command.split()


@pytest.mark.parametrize("name", SCHEDULES)
def test_every_schedule_composes_with_its_documented_command(name):
    overrides = documented_overrides(name)
    assert f"+schedule={name}" in overrides
    cfg = compose_config("train", overrides)
    assert cfg.trainer.max_epochs >= 1


@pytest.mark.parametrize("name", SCHEDULES)
def test_schedules_set_only_the_compute_budget(name):
    raw = OmegaConf.load(CONFIG_DIR / "schedule" / f"{name}.yaml")
    flat = {key for key, _ in _leaves(OmegaConf.to_container(raw))}
    for forbidden in ("model.loss", "model.heads_on_gt_mask", "data.root", "data.generate", "test_ckpt",
                      "model.net.rot_coords", "defaults./model"):
        assert not any(key.startswith(forbidden) for key in flat), f"{name} sets {forbidden}"


def _leaves(node, prefix=""):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, f"{prefix}{key}.")
    elif isinstance(node, list) and prefix == "defaults.":
        for item in node:
            yield from _leaves(item if isinstance(item, dict) else {str(item): None}, prefix)
    else:
        yield prefix.rstrip("."), node


def test_the_cpu_method_choices_live_in_model_configs():
    cpu = compose_config("train", ["model=fsnet_cpu"]).model
    paper = compose_config("train", []).model
    assert (paper.loss.seg, paper.loss.rot, paper.heads_on_gt_mask) == (0.001, 0.001, True)
    assert (cpu.loss.seg, cpu.loss.rot, cpu.heads_on_gt_mask) == (0.1, 0.01, False)
    large = compose_config("train", ["model=fsnet_cpu_large"]).model
    assert large.net.rot_coords and list(large.net.res_widths) == list(paper.net.res_widths)


@pytest.mark.parametrize("data", ["nocs", "synthetic", "linemod", "linemod_synthetic"])
def test_the_test_point_config_matches_the_datamodules_defaults(data):
    """The DataModules' test-time defaults (used without Hydra) and the data configs say the same."""
    from fsnet.data.components.points import PointConfig
    from fsnet.data.nocs_datamodule import TEST_POINT_DEFAULTS

    cfg = compose_config("train", [f"data={data}"])
    test_points = OmegaConf.to_container(cfg.data.test_points, resolve=True)
    from_yaml = PointConfig.from_mapping(test_points)
    from_python = PointConfig.from_mapping({k: v for k, v in test_points.items() if k not in TEST_POINT_DEFAULTS},
                                           **TEST_POINT_DEFAULTS)
    assert from_yaml == from_python
