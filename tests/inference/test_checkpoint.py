"""Self-describing checkpoints: what fsnet-train writes into them, and one clear error for every bad file."""

from __future__ import annotations

import dataclasses
import re
import shutil

import pytest
import torch

from fsnet.data.components.object_classes import ObjectClasses
from fsnet.data.components.points import PointConfig
from fsnet.geometry.icp import IcpRefinement
from fsnet.inference.checkpoint import (
    DESCRIPTION_KEY,
    FORMAT_VERSION,
    CheckpointError,
    build_module,
    check_training_checkpoint,
    describe,
    load_checkpoint,
    module_kind,
)
from fsnet.inference.pose_estimator import PoseEstimator
from fsnet.models.detector_module import DetectorModule
from fsnet.models.fsnet_module import FSNetModule


def test_training_writes_the_description_and_it_loads_weights_only(pose_ckpt, detector_ckpt, tiny_root, tmp_path):
    from hydra.utils import instantiate

    from fsnet.cli.train import datamodule_config
    from tiny_runs import pose_config

    pose = torch.load(pose_ckpt, weights_only=True)[DESCRIPTION_KEY]
    assert pose["format_version"] == FORMAT_VERSION and pose["kind"] == "pose"
    assert pose["model"]["_target_"] == "fsnet.models.fsnet_module.FSNetModule"
    assert pose["model"]["net"]["encoder_widths"] == [16, 16, 32, 32, 64]  # conf/model/fsnet_tiny.yaml
    expected = instantiate(datamodule_config(pose_config(tiny_root, tmp_path)), _convert_="all").test_cfg
    assert PointConfig.from_mapping(pose["data"]["test_points"]) == expected
    assert pose["data"]["seed"] == 0 and pose["data"]["intrinsics"] is None
    detector = torch.load(detector_ckpt, weights_only=True)[DESCRIPTION_KEY]
    assert pose["data"]["classes"] == ObjectClasses.nocs().to_plain()  # the data's classes
    assert detector["kind"] == "detector" and detector["data"] == {"image_size": [96, 128],
                                                                   "classes": ObjectClasses.nocs().to_plain()}
    assert detector["model"]["max_detections"] == 5  # post-processing settings are the model's


def test_modules_build_from_the_description_alone(pose_ckpt, detector_ckpt):
    pose = build_module(load_checkpoint(pose_ckpt, "pose"))
    assert isinstance(pose, FSNetModule) and not pose.training
    saved = torch.load(pose_ckpt, weights_only=True)["state_dict"]
    assert all(torch.equal(pose.state_dict()[k], v) for k, v in saved.items())
    detector = build_module(load_checkpoint(detector_ckpt, "detector"))
    assert isinstance(detector, DetectorModule) and detector.net.has_anchors


class Thing:
    """Any Python object a plain checkpoint does not hold."""


def _raises(path, kind, what):
    with pytest.raises(CheckpointError, match=re.escape(path.name)) as info:
        load_checkpoint(path, kind)
    message = str(info.value)
    assert what in message and "weights_only" not in message, message
    return message


def test_every_bad_file_gives_one_error_naming_it(pose_ckpt, detector_ckpt, tmp_path):
    _raises(detector_ckpt, "pose", "is a detector checkpoint but was given as the pose checkpoint")
    _raises(pose_ckpt, "detector", "is a pose checkpoint but was given as the detector checkpoint")
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(pose_ckpt.read_bytes()[:5000])
    _raises(truncated, "pose", "not a readable checkpoint")
    damaged = tmp_path / "damaged.ckpt"
    damaged.write_bytes(bytes(64) + pose_ckpt.read_bytes()[64:])  # the zip's first header overwritten
    _raises(damaged, "pose", "not a readable checkpoint")
    noise = tmp_path / "noise.ckpt"
    noise.write_bytes(torch.randint(0, 256, (4096,), dtype=torch.uint8).numpy().tobytes())
    _raises(noise, "pose", noise.name)
    _raises(tmp_path / "missing.ckpt", "pose", "no such checkpoint file")
    old = tmp_path / "old.ckpt"
    content = torch.load(pose_ckpt, weights_only=True)
    del content[DESCRIPTION_KEY]
    torch.save(content, old)
    _raises(old, "pose", "written by an fsnet older than self-describing checkpoints")
    newer = tmp_path / "newer.ckpt"
    torch.save({**content, DESCRIPTION_KEY: {"format_version": 99, "kind": "pose", "model": {}, "data": {}}}, newer)
    _raises(newer, "pose", "format version 99")
    objects = tmp_path / "objects.ckpt"
    torch.save({"state_dict": {}, "extra": Thing()}, objects)
    _raises(objects, "pose", "holds Python objects")
    plain = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(3)}, plain)
    _raises(plain, "pose", "not a Lightning checkpoint")


def test_training_checkpoint_check_accepts_old_files_but_not_broken_ones(pose_ckpt, detector_ckpt, tmp_path):
    old = tmp_path / "old.ckpt"
    content = torch.load(pose_ckpt, weights_only=True)
    del content[DESCRIPTION_KEY]
    torch.save(content, old)
    check_training_checkpoint(old, "pose")  # resuming a run of an older fsnet stays possible
    check_training_checkpoint(pose_ckpt, "pose")
    with pytest.raises(CheckpointError, match="is a detector checkpoint but was given as ckpt_path"):
        check_training_checkpoint(detector_ckpt, "pose")
    broken = tmp_path / "broken.ckpt"
    shutil.copy(pose_ckpt, broken)
    broken.write_bytes(broken.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="broken.ckpt"):
        check_training_checkpoint(broken, "pose")


def test_description_holds_plain_values_only(pose_ckpt):
    description = torch.load(pose_ckpt, weights_only=True)[DESCRIPTION_KEY]

    def plain(value):
        if isinstance(value, dict):
            return all(isinstance(k, str) and plain(v) for k, v in value.items())
        if isinstance(value, (list, tuple)):
            return all(plain(v) for v in value)
        return value is None or isinstance(value, (str, int, float, bool))

    assert plain(description)
    assert dataclasses.is_dataclass(PointConfig)  # the test settings round-trip through asdict


def test_a_residual_checkpoint_is_no_pose_checkpoint_and_the_error_says_what_to_do(tmp_path):
    from fsnet.models.residual_module import ResidualModule

    assert module_kind(ResidualModule) == "residual" and module_kind(FSNetModule) == "pose"
    residual = tmp_path / "residual.ckpt"
    torch.save({"state_dict": {}, DESCRIPTION_KEY: describe("residual", {}, {})}, residual)
    with pytest.raises(CheckpointError, match=r"residual.ckpt: is a residual checkpoint but was given as the pose "
                                              r"checkpoint \(expected a pose checkpoint\); a residual checkpoint holds "
                                              r"only the translation and size network; combine it with a shape "
                                              r"checkpoint"):
        PoseEstimator.from_checkpoints(pose=residual)
    assert load_checkpoint(residual, "residual").kind == "residual"


def _with_model_setting(pose_ckpt, tmp_path, name, value):
    """A copy of ``pose_ckpt`` whose description's model config also holds ``name: value``."""
    content = torch.load(pose_ckpt, weights_only=True)
    content[DESCRIPTION_KEY]["model"][name] = value
    path = tmp_path / f"with_{name}.ckpt"
    torch.save(content, path)
    return path


def test_a_retired_model_setting_of_an_earlier_version_is_left_out(pose_ckpt, tmp_path):
    # Checkpoints written before model.vis_objects moved to the picture callback hold it.
    old = build_module(load_checkpoint(_with_model_setting(pose_ckpt, tmp_path, "vis_objects", 8), "pose"))
    assert isinstance(old, FSNetModule)
    with pytest.raises(CheckpointError, match=r"with_bogus.ckpt: its model description does not build \(TypeError: "
                                              r".*unexpected keyword argument 'bogus'"):
        build_module(load_checkpoint(_with_model_setting(pose_ckpt, tmp_path, "bogus", 1), "pose"))


def test_test_time_choices_replace_the_recorded_ones_in_a_copy(pose_ckpt):
    from fsnet.inference.checkpoint import TEST_TIME_CHOICES, with_test_time_choices

    contents = load_checkpoint(pose_ckpt, "pose")
    recorded = contents.data["test_points"]["sphere_factor"]
    chosen = with_test_time_choices(contents, {"sphere_factor": 1.3, "seg_threshold": 0.7,
                                               "rotation_green_weight": 0.8})
    assert set(TEST_TIME_CHOICES) == {"sphere_factor", "seg_threshold", "rotation_green_weight", "num_head_points",
                                      "icp_iterations", "icp_keep_fraction", "icp_yaw_steps", "icp_yaw_step_deg",
                                      "icp_select_after", "icp_gate_start", "icp_gate_end", "icp_inlier_distance",
                                      "icp_symmetric", "centre"}
    assert chosen.data["test_points"]["sphere_factor"] == 1.3
    assert contents.data["test_points"]["sphere_factor"] == recorded  # the original is left alone
    module = build_module(chosen)
    assert module.net.seg_threshold == 0.7 and module.hparams.rotation_green_weight == 0.8
    assert all(torch.equal(module.state_dict()[k], v) for k, v in build_module(contents).state_dict().items())
    kept = with_test_time_choices(contents, {"seg_threshold": None})
    assert kept.model == contents.model and kept.data == contents.data
    with pytest.raises(ValueError, match=r"test-time choices: unknown \['n_points'\]"):
        with_test_time_choices(contents, {"n_points": 64})
    heads = contents.model["net"]["num_head_points"]
    more = build_module(with_test_time_choices(contents, {"num_head_points": 2.0 * heads}))  # a float from a CLI
    assert more.net.num_head_points == 2 * heads and isinstance(more.net.num_head_points, int)
    with pytest.raises(ValueError, match="test-time choice num_head_points: expected a whole number"):
        with_test_time_choices(contents, {"num_head_points": 12.5})
    estimator = PoseEstimator.from_checkpoints(pose_ckpt,
                                               test_time={"sphere_factor": 1.3, "rotation_green_weight": 0.8})
    assert estimator.points.sphere_factor == 1.3 and estimator.pose_model.hparams.rotation_green_weight == 0.8
    with pytest.raises(ValueError, match="rotation_green_weight: expected a number strictly between 0 and 1"):
        build_module(with_test_time_choices(contents, {"rotation_green_weight": 1.0}))
    icp = build_module(with_test_time_choices(contents, {"icp_iterations": 10.0, "icp_keep_fraction": 0.9,
                                                         "icp_yaw_steps": 2.0, "icp_yaw_step_deg": 25.0,
                                                         "icp_select_after": 4, "icp_gate_start": 0.05,
                                                         "icp_gate_end": 0.01, "icp_inlier_distance": 0.006}))
    assert icp.refinement == IcpRefinement(iterations=10, keep_fraction=0.9, yaw_steps=2, yaw_step_deg=25.0,
                                           select_after=4, gate_start=0.05, gate_end=0.01, inlier_distance=0.006)
    assert not build_module(contents).refinement.enabled  # the paper's poses unless asked
    flag = build_module(with_test_time_choices(contents, {"icp_symmetric": 0.0}))  # a number from a command line
    assert flag.hparams.icp_symmetric is False
    with pytest.raises(ValueError, match="test-time choice icp_symmetric: expected true/false"):
        with_test_time_choices(contents, {"icp_symmetric": 0.5})
    with pytest.raises(ValueError, match="icp keep_fraction: expected a share in"):
        build_module(with_test_time_choices(contents, {"icp_keep_fraction": 1.5}))
    # The cut's centre: a list of sources, from a command line's "a,b" or a config's list.
    centred = with_test_time_choices(contents, {"centre": "box_median,box_centre"})
    assert centred.data["test_points"]["centre"] == ["box_median", "box_centre"]
    assert contents.data["test_points"]["centre"] != ["box_median", "box_centre"]
    estimator = PoseEstimator.from_checkpoints(pose_ckpt, test_time={"centre": ["box_median"]})
    assert estimator.points.centre == ("box_median",)
    with pytest.raises(ValueError, match="test-time choice centre: expected a list of names"):
        with_test_time_choices(contents, {"centre": 1.0})
    with pytest.raises(ValueError, match="centre: expected a non-empty list of"):
        PoseEstimator.from_checkpoints(pose_ckpt, test_time={"centre": ["box_middle"]})


def test_command_line_choices_take_numbers_and_flag_words():
    from fsnet.inference.checkpoint import parse_test_time_choices

    parsed = parse_test_time_choices(["icp_symmetric=False", "icp_iterations=30", "seg_threshold=0.6"], "--around")
    assert parsed == {"icp_symmetric": 0.0, "icp_iterations": 30.0, "seg_threshold": 0.6}
    assert parse_test_time_choices(["icp_symmetric=TRUE"]) == {"icp_symmetric": 1.0}
    assert parse_test_time_choices(["centre=box_median, box_centre"]) == {"centre": ("box_median", "box_centre")}
    for bad in ("icp_symmetric=maybe", "icp_iterations", "seg_threshold=", "centre=", "centre=,"):
        with pytest.raises(ValueError, match=r"--around: expected NAME=NUMBER \(or NAME=true/false"):
            parse_test_time_choices([bad], "--around")
