"""The two-stage recipe through fsnet-train: the shape part (+experiment=shape), the residual part on its masks
(+experiment=residual model.shape_ckpt=...), both as one network (+experiment=med5 model.shape_ckpt=...
model.residual_ckpt=... train=false). Every stage leaves metrics.json and a self-describing checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fsnet.cli.train import COMBINED_CHECKPOINT, datamodule_config, train
from fsnet.inference.checkpoint import CheckpointError, load_checkpoint
from fsnet.models.components.residual_net import ResidualNet
from fsnet.models.fsnet_module import FSNetModule
from fsnet.models.residual_module import ResidualModule
from fsnet.utils.config import compose_config

# model=<residual config> is the residual part of model=<FS-Net config>: their checkpoints combine.
RESIDUAL_OF = {"residual": "fsnet", "residual_cpu": "fsnet_cpu", "residual_tiny": "fsnet_tiny"}
RESIDUAL_SETTINGS = ("res_widths", "res_fc_widths", "res_dropout", "num_head_points", "metric_output_unit")


@pytest.mark.parametrize("residual", sorted(RESIDUAL_OF))
def test_each_residual_model_config_is_the_residual_part_of_its_fsnet_config(residual):
    net = compose_config("train", [f"model={residual}"]).model.net
    fsnet = compose_config("train", [f"model={RESIDUAL_OF[residual]}"]).model.net
    assert {k: net[k] for k in RESIDUAL_SETTINGS} == {k: fsnet[k] for k in RESIDUAL_SETTINGS}


def stage_overrides(root, out, *extra: str) -> list[str]:
    """The tiny run's overrides (tests/train/conftest.py) with the model config and checkpoint selection the
    stage's experiment and ``extra`` give, not model=fsnet_tiny and monitor=null."""
    from tiny_runs import tiny_overrides

    own = {"model=fsnet_tiny", "callbacks.model_checkpoint.monitor=null"}
    return [o for o in tiny_overrides(root, out) if o not in own] + list(extra)


@pytest.fixture()
def stage_cfg(tiny_root, tmp_path):
    """``make(name, *overrides)``: a tiny run's config with its own model=, outputs under ``tmp_path / name``."""
    from tiny_runs import composer

    yield lambda name, *extra: composer(stage_overrides, tiny_root, tmp_path / name)(*extra)
    GlobalHydra.instance().clear()


def test_the_residual_experiment_composes_a_residual_module_that_selects_on_the_translation_error(stage_cfg):
    for overrides in (["model=residual"], ["+experiment=residual"],
                      ["+experiment=residual", "model=residual_cpu", "+schedule=demo_cpu", "seed=1"]):
        cfg = compose_config("train", overrides)
        module = instantiate(cfg.model, _convert_="all")
        assert isinstance(module, ResidualModule) and isinstance(module.net, ResidualNet)
        assert module.points_source == "gt" and not module.has_rotation
    assert cfg.task_name == "residual" and cfg.callbacks.model_checkpoint.monitor == "val/translation_error_cm/mean"
    assert cfg.callbacks.model_checkpoint.mode == "min"
    assert cfg.model.net.num_head_points == 256 and list(cfg.model.net.res_widths) == [32, 64, 128]
    tiny = stage_cfg("compose", "+experiment=residual", "model=residual_tiny", "model.shape_ckpt=shape.ckpt")
    assert instantiate(tiny.model, _convert_="all").points_source == "shape"
    instantiate(datamodule_config(tiny), _convert_="all")


def test_the_residual_experiment_refuses_a_model_of_another_module(stage_cfg):
    with pytest.raises(ValueError, match=r"this experiment \(residual\) trains fsnet.models.residual_module."
                                         r"ResidualModule, but model= chose fsnet.models.fsnet_module.FSNetModule"):
        train(stage_cfg("wrong", "+experiment=residual", "model=fsnet_tiny"))


def test_the_shape_experiment_is_med5_without_the_residual_loss():
    shape = compose_config("train", ["+experiment=shape", "model=fsnet_cpu", "+schedule=demo_cpu"])
    med5 = compose_config("train", ["+experiment=med5", "model=fsnet_cpu", "+schedule=demo_cpu"])
    assert shape.model.loss.res == 0.0 and shape.task_name == "shape"
    checkpoint = shape.callbacks.model_checkpoint
    assert checkpoint.monitor == "val/loss_total" and checkpoint.mode == "min"
    differ = {k for k in ("model", "data", "trainer")
              if OmegaConf.to_container(shape[k]) != OmegaConf.to_container(med5[k])}
    assert differ == {"model"}
    assert OmegaConf.to_container(shape.model.net) == OmegaConf.to_container(med5.model.net)


def test_a_combination_needs_both_parts_to_test_and_checks_them_before_anything_is_built(make_cfg, stage_cfg,
                                                                                         pose_ckpt, monkeypatch):
    built = []
    monkeypatch.setattr("fsnet.cli.train.ensure_data", lambda cfg: built.append("data"))
    with pytest.raises(ValueError, match=r"ckpt_path=PATH \(or all of model.shape_ckpt, model.residual_ckpt\)"):
        train(make_cfg("+experiment=med5", "train=false", f"model.shape_ckpt={pose_ckpt}"))
    with pytest.raises(CheckpointError, match="is a pose checkpoint but was given as model.residual_ckpt"):
        train(make_cfg("+experiment=med5", f"model.residual_ckpt={pose_ckpt}"))
    with pytest.raises(CheckpointError, match="missing.ckpt: no such checkpoint file"):
        train(stage_cfg("missing", "+experiment=residual", "model=residual_tiny", "model.shape_ckpt=missing.ckpt"))
    assert not built


SHORT = ("trainer.max_epochs=1", "trainer.limit_train_batches=3", "trainer.limit_val_batches=1",
         "trainer.num_sanity_val_steps=0")


def test_three_stages_give_one_pose_checkpoint_whose_test_is_the_residual_stage_test(stage_cfg):
    from fsnet.inference.pose_estimator import PoseEstimator

    def stage(name, *overrides):
        """Run ``fsnet-train``; returns (its metrics.json, its checkpoint folder)."""
        cfg = stage_cfg(name, *SHORT, *overrides)
        train(cfg)
        return (json.loads(Path(cfg.paths.output_dir, "metrics.json").read_text()),
                cfg.callbacks.model_checkpoint.dirpath)

    shape_doc, shape_dir = stage("shape", "+experiment=shape", "model=fsnet_tiny")
    shape_ckpt = f"{shape_dir}/last.ckpt"
    assert shape_doc["run"]["experiment"] == "shape" and "pose" in shape_doc
    residual_doc, residual_dir = stage("residual", "+experiment=residual", "model=residual_tiny",
                                       f"model.shape_ckpt={shape_ckpt}")
    residual_ckpt = f"{residual_dir}/last.ckpt"
    assert load_checkpoint(residual_ckpt).kind == "residual"
    assert residual_doc["run"]["switches"] is None and "reconstruction" not in residual_doc
    combined_doc, combined_dir = stage("combined", "+experiment=med5", "model=fsnet_tiny", "train=false",
                                       f"model.shape_ckpt={shape_ckpt}", f"model.residual_ckpt={residual_ckpt}")
    combined = load_checkpoint(f"{combined_dir}/{COMBINED_CHECKPOINT}", "pose")
    assert combined_doc["run"]["checkpoint_tested"].endswith(COMBINED_CHECKPOINT)
    # The combination holds the two stages' weights, part by part ...
    shape_state = load_checkpoint(shape_ckpt).state_dict
    residual_state = load_checkpoint(residual_ckpt).state_dict
    for key, value in combined.state_dict.items():
        source = residual_state if key.startswith("net.residual.") else shape_state
        assert torch.equal(value, source[key]), key
    # ... and its test is the residual stage's: the same masks, rotations, translations and sizes.
    assert combined_doc["residual_error"] == residual_doc["residual_error"]
    assert combined_doc["pose"] == residual_doc["pose"] and combined_doc["num_images"] == residual_doc["num_images"]
    estimator = PoseEstimator.from_checkpoints(pose=combined.path)
    assert isinstance(estimator.pose_model, FSNetModule)
