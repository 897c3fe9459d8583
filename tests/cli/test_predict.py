"""fsnet-predict on image files and on a folder of pairs, and its error messages (never a traceback)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from fsnet.cli.predict import main
from fsnet.formats.nocs import NocsLayout


@pytest.fixture(scope="module")
def frames(tiny_root):
    return NocsLayout(tiny_root).split_frames("test")


INTRINSICS = ["--intrinsics", "147.75", "147.54", "80.26", "60.65"]  # the tiny dataset's camera (dataset card)


@pytest.fixture()
def args(pose_ckpt, detector_ckpt, tmp_path):
    return ["--pose", str(pose_ckpt), "--detector", str(detector_ckpt), "--out", str(tmp_path / "out"), *INTRINSICS]


def test_two_images_give_poses_json_and_an_overlay(frames, args, tmp_path, capsys):
    frame = frames[0]
    assert main([str(frame.color_path), str(frame.depth_path), *args]) == 0
    document = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert document["format"] == "fsnet-poses" and document["camera"]["fx"] == 147.75
    (entry,) = document["frames"]
    assert entry["name"] == "0000" and entry["image_size"] == [120, 160]
    assert len(entry["objects"]) <= 5 and set(entry["timings_ms"]) >= {"detect", "points", "network", "post", "total"}
    for obj in entry["objects"]:
        assert set(obj) == {"class_id", "category", "score", "box", "R", "t", "size", "pose"}
        assert np.allclose(np.asarray(obj["R"]) @ np.asarray(obj["R"]).T, np.eye(3), atol=1e-5)
    overlay = cv2.imread(str(tmp_path / "out" / entry["overlay"]))
    assert overlay.shape == (120, 160, 3)
    assert "wrote" in capsys.readouterr().out


def test_test_time_choices_reach_the_estimator(frames, args, tmp_path, monkeypatch):
    import fsnet.inference.pose_estimator as pose_estimator

    given = []
    real = pose_estimator.PoseEstimator.from_checkpoints.__func__
    monkeypatch.setattr(pose_estimator.PoseEstimator, "from_checkpoints",
                        classmethod(lambda cls, *a, **k: given.append(k.get("test_time")) or real(cls, *a, **k)))
    frame = frames[0]
    argv = [str(frame.color_path), str(frame.depth_path), *args, "--test-time", "rotation_green_weight=0.75",
            "sphere_factor=1.2"]
    assert main(argv) == 0
    assert given == [{"rotation_green_weight": 0.75, "sphere_factor": 1.2}]


def test_a_preset_of_test_time_choices_reaches_the_estimator_and_later_items_win(frames, args, monkeypatch):
    import fsnet.inference.pose_estimator as pose_estimator
    from fsnet.inference.checkpoint import test_time_preset

    class Reached(Exception):
        pass

    def record(cls, *a, **k):
        given.append(k.get("test_time"))
        raise Reached  # ICP would need the object models; the choices are what is checked

    given = []
    monkeypatch.setattr(pose_estimator.PoseEstimator, "from_checkpoints", classmethod(record))
    frame = frames[0]
    argv = [str(frame.color_path), str(frame.depth_path), *args, "--test-time", "linemod_icp", "icp_iterations=50"]
    with pytest.raises(Reached):
        main(argv)
    preset = test_time_preset("linemod_icp")
    assert preset["icp_inlier_distance"] == 0.006 and preset["centre"] == ("box_median",)
    assert given == [{**preset, "icp_iterations": 50.0}]


def test_icp_refinement_without_object_models_is_refused_in_one_line(frames, args, tmp_path, capsys, monkeypatch):
    import fsnet.inference.pose_estimator as pose_estimator

    frame = frames[0]
    argv = [str(frame.color_path), str(frame.depth_path), *args, "--test-time", "icp_iterations=5"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "refining poses needs every object's model; give object_models" in err and len(err.splitlines()) == 1
    given = []
    real = pose_estimator.PoseEstimator.from_checkpoints.__func__
    monkeypatch.setattr(pose_estimator.PoseEstimator, "from_checkpoints",
                        classmethod(lambda cls, *a, **k: given.append(k.get("object_models")) or real(cls, *a, **k)))
    assert main([*argv, "--object-models", str(tmp_path)]) == 2  # a NOCS checkpoint's objects have no BOP models
    assert given == [tmp_path] and "obj_000001.ply: no model of object 1" in capsys.readouterr().err


def test_a_folder_of_pairs_gives_one_entry_per_frame(frames, args, tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    for k, frame in enumerate(frames[:2]):
        shutil.copy(frame.color_path, folder / f"f{k}_color.png")
        shutil.copy(frame.depth_path, folder / f"f{k}_depth.png")
    (folder / "notes.txt").write_text("not a frame")
    assert main([str(folder), *args]) == 0
    document = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert [f["name"] for f in document["frames"]] == ["f0", "f1"]
    assert sorted(p.name for p in (tmp_path / "out").glob("*.png")) == ["f0_poses.png", "f1_poses.png"]
    (folder / "f1_depth.png").unlink()  # a colour image without its depth image
    assert main([str(folder), *args]) == 2


def test_float_depth_in_metres_is_read_from_npy(frames, pose_ckpt, detector_ckpt, tmp_path):
    frame = frames[0]
    depth = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    np.save(tmp_path / "depth.npy", depth)
    nets = ["--pose", str(pose_ckpt), "--detector", str(detector_ckpt), *INTRINSICS]
    assert main([str(frame.color_path), str(tmp_path / "depth.npy"), *nets, "--out", str(tmp_path / "m")]) == 0
    assert main([str(frame.color_path), str(frame.depth_path), *nets, "--out", str(tmp_path / "mm")]) == 0
    a, b = (json.loads((tmp_path / d / "poses.json").read_text())["frames"][0]["objects"] for d in ("m", "mm"))
    assert len(a) == len(b) and all(np.allclose(x["t"], y["t"], atol=1e-4) for x, y in zip(a, b, strict=True))


def test_a_frame_without_objects_gets_an_empty_entry(args, tmp_path):
    black = tmp_path / "black_color.png"
    cv2.imwrite(str(black), np.zeros((120, 160, 3), np.uint8))
    empty_depth = tmp_path / "black_depth.png"
    cv2.imwrite(str(empty_depth), np.zeros((120, 160), np.uint16))  # no depth anywhere: no box gives a sample
    assert main([str(black), str(empty_depth), *args]) == 0
    (entry,) = json.loads((tmp_path / "out" / "poses.json").read_text())["frames"]
    assert entry["objects"] == [] and entry["timings_ms"]["network"] == 0.0


@pytest.mark.parametrize("case", ["size", "dtype", "channels", "missing_depth", "no_camera", "no_detector",
                                  "detector_as_pose", "three_inputs", "empty_folder", "bad_intrinsics",
                                  "bad_test_time", "unknown_test_time", "test_time_out_of_range"])
def test_input_errors_are_one_line_naming_the_file(case, frames, args, pose_ckpt, detector_ckpt, tmp_path, capsys):
    frame = frames[0]
    color, depth = str(frame.color_path), str(frame.depth_path)
    argv = [color, depth, *args]
    expected = ""
    if case == "size":
        small = tmp_path / "small_depth.png"
        cv2.imwrite(str(small), np.ones((60, 80), np.uint16))
        argv = [color, str(small), *args]
        expected = "small_depth.png: colour image is 160x120 but the depth image 80x60"
    elif case == "dtype":
        eight = tmp_path / "eight_depth.png"
        cv2.imwrite(str(eight), np.ones((120, 160), np.uint8))
        argv, expected = [color, str(eight), *args], "eight_depth.png: depth image of the wrong type: uint8"
    elif case == "channels":
        argv, expected = [color, color, *args], "0000_color.png: depth image of the wrong type: uint8 with shape"
    elif case == "missing_depth":
        argv, expected = [color, str(tmp_path / "nope.png"), *args], "nope.png: no such file"
    elif case == "no_camera":
        argv, expected = [color, depth, *args[:-5]], "--intrinsics: missing; give --camera nocs_real or --intrinsics"
    elif case == "no_detector":
        argv = [color, depth, "--pose", str(pose_ckpt), "--out", str(tmp_path / "o"), "--camera", "nocs_real"]
        expected = "--detector: missing"
    elif case == "detector_as_pose":
        argv = [color, depth, "--pose", str(detector_ckpt), "--detector", str(detector_ckpt), "--out",
                str(tmp_path / "o"), "--camera", "nocs_real"]
        expected = "last.ckpt: is a detector checkpoint but was given as the pose checkpoint"
    elif case == "three_inputs":
        argv, expected = [color, depth, depth, *args], "expected COLOR DEPTH (two images) or one folder"
    elif case == "empty_folder":
        (tmp_path / "empty").mkdir()
        argv, expected = [str(tmp_path / "empty"), *args], "empty: no *_color.png / *_depth.png pairs"
    elif case == "bad_intrinsics":
        argv, expected = [color, depth, *args[:-4], "0", "1", "2", "3"], "--intrinsics: camera: focal lengths"
    elif case == "bad_test_time":
        argv, expected = [color, depth, *args, "--test-time", "seg_threshold"], "--test-time: expected NAME=NUMBER"
    elif case == "unknown_test_time":
        argv, expected = [color, depth, *args, "--test-time", "n_points=64"], "test-time choices: unknown ['n_points']"
    elif case == "test_time_out_of_range":
        argv = [color, depth, *args, "--test-time", "rotation_green_weight=1.5"]
        expected = "rotation_green_weight: expected a number strictly between 0 and 1"
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("fsnet-predict: error: ") and expected in err and "Traceback" not in err, err
    assert not (tmp_path / "out" / "poses.json").exists()


def test_an_unknown_precision_is_refused_in_one_line(frames, args, capsys):
    frame = frames[0]
    assert main([str(frame.color_path), str(frame.depth_path), *args, "--precision", "float16"]) == 2
    err = capsys.readouterr().err.strip()
    assert "precision: expected one of ['float32', 'bfloat16'], got 'float16'" in err and len(err.splitlines()) == 1
