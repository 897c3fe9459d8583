"""One config group decides each thing: schedules the compute budget, data configs the data, model and experiment
configs the method (loss weights included). Every schedule composes with the command its file documents."""

from __future__ import annotations

import re

import pytest
from hydra.utils import get_class, instantiate
from omegaconf import OmegaConf

from fsnet.cli.train import datamodule_config
from fsnet.data.components.points import PointConfig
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


POINT_SAMPLE_DATA = ["nocs", "synthetic", "synthetic_large", "linemod", "linemod_synthetic"]


def composed_datamodule(overrides: list[str]):
    """The DataModule fsnet-train would build (lazy: nothing is read from the data root)."""
    return instantiate(datamodule_config(compose_config("train", overrides)), _convert_="all")


@pytest.mark.parametrize("data", POINT_SAMPLE_DATA)
def test_a_datamodule_built_from_python_extracts_test_points_as_its_data_config(data):
    """The test-time rule has one home (conf/data/points/test_time.yaml): the data config's composed
    ``test_points`` and a DataModule built without them (given only the training points) agree."""
    cfg = compose_config("train", [f"data={data}"])
    composed = composed_datamodule([f"data={data}"])
    python = get_class(cfg.data._target_)(cfg.data.root, train_points=datamodule_config(cfg)["train_points"])
    assert python.test_cfg == composed.test_cfg
    assert python.val_cfg == composed.val_cfg
    assert composed.test_cfg == PointConfig.from_mapping(OmegaConf.to_container(cfg.data.test_points, resolve=True))


@pytest.mark.parametrize("data", POINT_SAMPLE_DATA)
def test_test_point_overrides_reach_the_datamodule(data):
    plain = composed_datamodule([f"data={data}"]).test_cfg
    dm = composed_datamodule([f"data={data}", "data.test_points.max_widen=5", "data.test_points.centre=[box_median]",
                              "data.train_points.n_points=64"])
    assert (dm.test_cfg.max_widen, dm.test_cfg.centre, dm.test_cfg.n_points) == (5, ("box_median",), 64)
    assert dm.test_cfg.slab_radius_mm == plain.slab_radius_mm and dm.test_cfg.jitter_scale is None
