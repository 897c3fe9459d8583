"""FSNetModule from part checkpoints: the weights of a shape checkpoint and a residual checkpoint make the joint
network, exactly; the wrong kind, other classes or other settings of a part are refused by name."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fsnet.data.components.object_classes import ObjectClasses
from fsnet.inference.checkpoint import DESCRIPTION_KEY, CheckpointError, describe
from fsnet.models.components.fsnet_net import FSNet
from fsnet.models.components.residual_net import ResidualNet
from fsnet.utils.config import compose_config


def model_config(*overrides: str) -> dict:
    """The resolved ``cfg.model`` of ``conf/train.yaml`` with ``overrides``."""
    GlobalHydra.instance().clear()
    cfg = OmegaConf.to_container(compose_config("train", list(overrides)).model, resolve=True)
    GlobalHydra.instance().clear()
    return cfg


@pytest.fixture(scope="module")
def configs() -> dict[str, dict]:
    return {"pose": model_config("model=fsnet_tiny"),
            "residual": model_config("+experiment=residual", "model=residual_tiny")}


def save(path: Path, module, kind: str, model_cfg: dict, classes: ObjectClasses | None = None) -> Path:
    """``module``'s weights as a self-describing checkpoint of ``kind`` (what fsnet-train writes, less Lightning's
    entries)."""
    data = {"classes": None if classes is None else classes.to_plain(), "test_points": None, "intrinsics": None,
            "seed": 0}
    torch.save({"state_dict": module.state_dict(), DESCRIPTION_KEY: describe(kind, model_cfg, data)}, path)
    return path


def batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"points": torch.randn(4, 128, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7]),
            "category": torch.tensor([0, 2, 4, 5]), "labels": (torch.rand(4, 128, generator=g) > 0.5).long()}


def trained_statistics(module) -> None:
    """A few training-mode forwards, so that no BatchNorm keeps its initial statistics."""
    with torch.no_grad():
        for seed in range(3):
            module.train()(batch(seed))
    module.eval()


def test_the_parts_hold_every_weight_exactly_once(tiny_fsnet):
    prefixes = {part: tuple(f"{name}." for name in names) for part, names in FSNet.PARTS.items()}
    for key in tiny_fsnet().state_dict():
        assert sum(key.startswith(part) for part in prefixes.values()) == 1, key
    residual_keys = {f"residual.{k}" for k in ResidualNet().residual.state_dict()}
    assert residual_keys == {k for k in FSNet().state_dict() if k.startswith("residual.")}


def test_a_shape_and_a_residual_checkpoint_give_the_joint_modules_outputs(configs, tmp_path):
    torch.manual_seed(0)
    joint = instantiate(configs["pose"], _convert_="all")
    trained_statistics(joint)
    # The shape checkpoint holds the joint module's shape part and a residual part of its own ...
    shape_source = instantiate(configs["pose"], _convert_="all")
    trained_statistics(shape_source)
    for name in FSNet.PARTS["shape"]:
        getattr(shape_source.net, name).load_state_dict(getattr(joint.net, name).state_dict())
    # ... the residual checkpoint the joint module's residual part.
    residual_source = instantiate(configs["residual"], _convert_="all")
    residual_source.net.residual.load_state_dict(joint.net.residual.state_dict())
    shape_ckpt = save(tmp_path / "shape.ckpt", shape_source, "pose", configs["pose"])
    residual_ckpt = save(tmp_path / "residual.ckpt", residual_source, "residual", configs["residual"])

    combined = instantiate({**configs["pose"], "shape_ckpt": str(shape_ckpt), "residual_ckpt": str(residual_ckpt)},
                           _convert_="all").eval()
    with torch.no_grad():
        expected, before = joint(batch()), combined(batch())
    assert not torch.equal(before["green"], expected["green"])  # instantiating loads nothing
    assert combined.load_part_checkpoints(ObjectClasses.nocs()) == ["shape", "residual"]
    with torch.no_grad():
        outputs = combined(batch())
    assert outputs.keys() == expected.keys()
    for key, value in expected.items():
        assert torch.equal(outputs[key], value), key
    state = combined.state_dict()
    assert all(torch.equal(state[k], v) for k, v in joint.state_dict().items())
    # The residual part alone, on the shape part's predicted mask, gives the joint residual outputs too.
    with torch.no_grad():
        alone = residual_source.eval().net(batch()["points"], batch()["category"], expected["head_mask"])
    for key in ("t_residual", "size_residual", "centroid", "translation", "head_index"):
        assert torch.equal(alone[key], expected[key]), key


def test_one_part_checkpoint_replaces_that_part_only(configs, tmp_path):
    torch.manual_seed(1)
    residual_source = instantiate(configs["residual"], _convert_="all")
    residual_ckpt = save(tmp_path / "residual.ckpt", residual_source, "residual", configs["residual"])
    module = instantiate({**configs["pose"], "residual_ckpt": str(residual_ckpt)}, _convert_="all")
    shape_before = {k: v.clone() for k, v in module.net.encoder.state_dict().items()}
    assert module.load_part_checkpoints() == ["residual"]
    assert all(torch.equal(module.net.encoder.state_dict()[k], v) for k, v in shape_before.items())
    assert all(torch.equal(module.net.residual.state_dict()[k], v)
               for k, v in residual_source.net.residual.state_dict().items())


def test_a_part_checkpoint_of_the_wrong_kind_classes_or_settings_is_refused(configs, tmp_path):
    pose = save(tmp_path / "pose.ckpt", instantiate(configs["pose"], _convert_="all"), "pose", configs["pose"])
    residual = save(tmp_path / "residual.ckpt", instantiate(configs["residual"], _convert_="all"), "residual",
                    configs["residual"])

    def combine(**checkpoints):
        return instantiate({**configs["pose"], **checkpoints}, _convert_="all").load_part_checkpoints(
            ObjectClasses.nocs())

    with pytest.raises(CheckpointError, match=r"residual.ckpt: is a residual checkpoint but was given as "
                                              r"model.shape_ckpt \(expected a pose checkpoint\)"):
        combine(shape_ckpt=str(residual))
    with pytest.raises(CheckpointError, match="pose.ckpt: is a pose checkpoint but was given as model.residual_ckpt"):
        combine(residual_ckpt=str(pose))
    unit = {**configs["residual"], "net": {**configs["residual"]["net"], "metric_output_unit": 1.0}}
    metres = save(tmp_path / "metres.ckpt", instantiate(unit, _convert_="all"), "residual", unit)
    with pytest.raises(CheckpointError, match=r"metres.ckpt: its residual part does not fit model.net "
                                              r"\(metric_output_unit: 1.0 there, 0.1 here\)"):
        combine(residual_ckpt=str(metres))
    wider = model_config("model=fsnet_tiny", "model.net.neighbors=6")
    other = save(tmp_path / "other.ckpt", instantiate(wider, _convert_="all"), "pose", wider)
    with pytest.raises(CheckpointError, match=r"its shape part does not fit model.net \(neighbors: 6 there, 10 here"):
        combine(shape_ckpt=str(other))
    nocs = ObjectClasses.nocs()
    renumbered = ObjectClasses.from_plain([{**c, "class_id": c["class_id"] + 10} for c in nocs.to_plain()])
    named = save(tmp_path / "named.ckpt", instantiate(configs["residual"], _convert_="all"), "residual",
                 configs["residual"], classes=renumbered)
    module = instantiate({**configs["pose"], "residual_ckpt": str(named)}, _convert_="all")
    assert module.load_part_checkpoints(renumbered) == ["residual"]  # the same classes
    with pytest.raises(CheckpointError, match=r"named.ckpt: trained on the classes \['bottle'"):
        module.load_part_checkpoints(nocs)


def test_the_residual_stage_refuses_a_shape_checkpoint_with_another_head_point_count(configs, tmp_path):
    """Stage 2 must train on the head points the combined network will give it."""
    shape_ckpt = save(tmp_path / "shape.ckpt", instantiate(configs["pose"], _convert_="all"), "pose",
                      configs["pose"])
    matching = instantiate({**configs["residual"], "shape_ckpt": str(shape_ckpt)}, _convert_="all")
    matching.setup("fit")
    assert matching.shape_network is not None
    other = dict(configs["residual"], net={**configs["residual"]["net"],
                                           "num_head_points": configs["pose"]["net"]["num_head_points"] // 2})
    module = instantiate({**other, "shape_ckpt": str(shape_ckpt)}, _convert_="all")
    with pytest.raises(CheckpointError, match="head points"):
        module.setup("fit")


def test_a_shape_checkpoint_with_another_segmentation_threshold_fits(configs, tmp_path):
    # The threshold is a test-time choice (no weight depends on it): the network keeps its own.
    strict = model_config("model=fsnet_tiny", "model.net.seg_threshold=0.8")
    source = instantiate(strict, _convert_="all")
    shape = save(tmp_path / "strict.ckpt", source, "pose", strict)
    module = instantiate({**configs["pose"], "shape_ckpt": str(shape)}, _convert_="all")
    assert module.load_part_checkpoints(ObjectClasses.nocs()) == ["shape"]
    assert module.net.seg_threshold == 0.5 and source.net.seg_threshold == 0.8
    assert all(torch.equal(module.net.encoder.state_dict()[k], v) for k, v in source.net.encoder.state_dict().items())
