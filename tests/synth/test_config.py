"""The synthetic dataset's config (fsnet.synth.config): camera defaults, refused values, the YAML mirror."""

from __future__ import annotations

import pytest

from fsnet.constants import NOCS_REAL_INTRINSICS
from fsnet.synth.config import CameraConfig, SynthConfig
from fsnet.synth.render import Camera
from fsnet.utils.config import compose_config


def test_camera_defaults_are_nocs_real_and_scale_with_the_image():
    assert CameraConfig().camera() == Camera.nocs_real()
    half = CameraConfig(width=320, height=240).camera()
    assert half.fx == pytest.approx(NOCS_REAL_INTRINSICS["fx"] / 2)
    assert half.cx == pytest.approx((NOCS_REAL_INTRINSICS["cx"] + 0.5) / 2 - 0.5)
    own = CameraConfig(width=100, height=80, fx=90.0, fy=91.0, cx=49.5, cy=39.5).camera()
    assert (own.fx, own.fy, own.cx, own.cy, own.width, own.height) == (90.0, 91.0, 49.5, 39.5, 100, 80)



def test_invalid_configs_are_refused():
    with pytest.raises(ValueError, match="train_frames"):
        SynthConfig(root="x", train_frames=-1)
    with pytest.raises(ValueError, match="resume"):
        SynthConfig(root="x", overwrite=True, resume=True)
    with pytest.raises(ValueError, match="all of fx"):
        CameraConfig(fx=500.0)
    with pytest.raises(ValueError, match="unknown key"):
        SynthConfig.from_mapping({"root": "x", "trian_frames": 3})
    with pytest.raises(ValueError, match="unknown key"):
        SynthConfig(root="x", scene={"object": (1, 2)})
    with pytest.raises(ValueError, match="root"):
        SynthConfig.from_mapping({"train_frames": 3})



def test_yaml_mirrors_the_dataclass_and_presets_compose():
    cfg = SynthConfig.from_mapping(compose_config("synth"))
    assert cfg == SynthConfig(root=cfg.root)
    assert cfg.root.endswith("synthetic")
    demo = SynthConfig.from_mapping(compose_config("synth", ["+preset=demo", "workers=2"]))
    assert 100 <= demo.train_frames + demo.test_frames <= 1000 and demo.workers == 2
    nocs = SynthConfig.from_mapping(compose_config("synth", ["+preset=nocs_like"]))
    assert (nocs.train_frames, nocs.test_frames) == (4300, 2750)
    assert nocs.camera.camera() == Camera.nocs_real()
    off = SynthConfig.from_mapping(compose_config("synth", ["effects=false", "sensor.noise=false"]))
    assert off.sensor_config() == type(off.sensor).none() and off.sensor.noise is False



def test_linemod_presets_describe_the_bop_default():
    demo = SynthConfig.from_mapping(compose_config("synth", ["+preset=linemod_demo"]))
    assert demo.format == "bop" and demo.root.endswith("synthetic_linemod")
    assert demo.bop.objects == (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15) and demo.bop.depth_scale == 1.0
    cam = demo.camera.camera()
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (572.4114, 573.57043, 325.2611,
                                                                       242.04899, 640, 480)  # LINEMOD's
    assert (demo.train_frames, demo.test_frames) == (1200, 200)
    like = SynthConfig.from_mapping(compose_config("synth", ["+preset=linemod_like"]))
    assert like.format == "bop" and like.camera == demo.camera and like.scene == demo.scene
    assert like.train_frames > demo.train_frames and like.root != demo.root
