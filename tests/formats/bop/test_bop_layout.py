"""The BOP reader against a folder written by hand in the real conventions (tests/bop_tiny.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bop_tiny import DEPTH_SCALE, SCENES, SIZES_MM
from fsnet.constants import MASK_BACKGROUND
from fsnet.formats.bop import BopLayout, bop_box_to_yxyx, is_bop_root, read_models_info
from fsnet.geometry.boxes import box_2d_from_mask


def test_root_files_splits_scenes_and_images(tiny_bop):
    root, _ = tiny_bop
    layout = BopLayout(root)
    assert is_bop_root(root) and not is_bop_root(root / "test")
    assert layout.splits() == ["test", "train"]
    assert layout.camera() == {"fx": 100.0, "fy": 100.0, "cx": 40.0, "cy": 30.0, "width": 80.0, "height": 60.0,
                               "depth_scale": DEPTH_SCALE}
    assert [s.scene_id for s in layout.scenes("test")] == [1, 2]
    names = [image.name for image in layout.images("test")]
    assert names == ["test/000001/000000", "test/000001/000003", "test/000002/000005"]
    image = layout.scene("test", 1).image(3)
    assert image.depth_scale == DEPTH_SCALE and image.K.tolist() == [[100, 0, 40], [0, 100, 30], [0, 0, 1]]
    targets = layout.targets()
    assert [(t.scene_id, t.im_id, t.obj_id, t.inst_count) for t in targets] == [
        (1, 0, 1, 1), (1, 0, 10, 1), (1, 3, 10, 1), (2, 5, 1, 1)]


def test_ground_truth_depth_and_masks_are_the_values_written(tiny_bop):
    root, written = tiny_bop
    layout = BopLayout(root)
    for split, _scenes in SCENES.items():
        for image in layout.images(split):
            truth = written["images"][(split, image.scene.scene_id, image.im_id)]
            np.testing.assert_allclose(image.load_depth() * image.depth_scale, truth["depth_mm"], atol=0.5)
            assert image.load_color().shape == (60, 80, 3)
            mask = image.load_instance_mask()
            assert [gt.obj_id for gt in image.gts] == [o for o, _, _ in truth["gts"]]
            for gt, (_obj_id, R, t), visible in zip(image.gts, truth["gts"], truth["masks"], strict=True):
                np.testing.assert_array_equal(gt.R, R)
                np.testing.assert_array_equal(gt.t, t)
                np.testing.assert_array_equal(image.load_mask_visib(gt.index), visible)
                np.testing.assert_array_equal(mask == gt.index, visible)
                assert gt.box == box_2d_from_mask(visible)  # [x, y, w, h] -> [y1, x1, y2, x2) exactly
            assert (mask == MASK_BACKGROUND).sum() == (~np.any(truth["masks"], axis=0)).sum()


def test_models_info_and_model_points(tiny_bop):
    root, _ = tiny_bop
    layout = BopLayout(root)
    info = layout.models_info
    assert sorted(info) == [1, 10]
    assert info[1].size == SIZES_MM[1] and not info[1].symmetric
    assert info[10].symmetric and info[10].symmetries_discrete[0][:3, :3].tolist() == [[-1, 0, 0], [0, -1, 0],
                                                                                        [0, 0, 1]]
    assert info[10].centre == (0.0, 0.0, 0.0)
    points = layout.model_points(1)
    assert points.shape == (8, 3) and np.ptp(points, axis=0).tolist() == list(SIZES_MM[1])


def test_models_eval_is_preferred_for_evaluation_points(tiny_bop_copy):
    layout = BopLayout(tiny_bop_copy)
    (tiny_bop_copy / "models_eval").mkdir()
    (tiny_bop_copy / "models_eval" / "obj_000001.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n1 2 3\n")
    assert layout.model_path(1) == tiny_bop_copy / "models" / "obj_000001.ply"
    assert layout.model_points(1).tolist() == [[1, 2, 3]]
    assert layout.model_points(10).shape == (8, 3)  # no models_eval copy: the model itself


def test_bop_boxes():
    assert bop_box_to_yxyx((10, 20, 4, 2)) == (20, 10, 23, 15)
    assert bop_box_to_yxyx((-1, -1, -1, -1)) is None


@pytest.mark.parametrize(("file", "edit", "message"), [
    ("test/000001/scene_gt.json", lambda d: d["0"][0].pop("cam_t_m2c"), "lacks field 'cam_t_m2c'"),
    ("test/000001/scene_gt.json", lambda d: d["0"][0].update(cam_R_m2c=[1, 0, 0]), "'cam_R_m2c'.*9 finite"),
    ("test/000001/scene_gt.json", lambda d: d.update(x=[]), "key 'x'.*image id"),
    ("test/000001/scene_gt_info.json", lambda d: d["0"].pop(), "1 entries.*2 instances"),
    ("test/000001/scene_gt_info.json", lambda d: d["0"][1].update(visib_fract=1.5), "visib_fract"),
    ("test/000001/scene_camera.json", lambda d: d["3"].update(depth_scale=0), "'depth_scale'"),
    ("test/000001/scene_camera.json", lambda d: d.pop("3"), "image id\\(s\\) \\[3\\] not in "
     "scene_camera"),
])
def test_malformed_scene_files_name_the_file_image_and_field(tiny_bop_copy, file, edit, message):
    path = tiny_bop_copy / file
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message) as err:
        BopLayout(tiny_bop_copy).scenes("test")[0].images  # noqa: B018
    named = path.with_name("scene_gt.json") if "not in" in message else path
    assert str(named) in str(err.value)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["1"].pop("size_y"), "object 1: field 'size_y'"),
    (lambda d: d["1"].update(diameter=-3), "object 1: field 'diameter'.*positive"),
    (lambda d: d["10"].update(symmetries_discrete=[[1] * 16]), "symmetries_discrete\\[0\\]: last row"),
    (lambda d: d["10"].update(symmetries_discrete=[[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]),
     "not a rotation"),
    (lambda d: d["10"].update(symmetries_continuous=[{"axis": [0, 0, 0]}]), "non-zero"),
    (lambda d: d.update(obj=d.pop("1")), "key 'obj'"),
])
def test_malformed_models_info_is_refused(tiny_bop_copy, edit, message):
    path = tiny_bop_copy / "models" / "models_info.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message):
        read_models_info(path)


def test_continuous_symmetries_are_read_with_unit_axes(tiny_bop_copy):
    path = tiny_bop_copy / "models" / "models_info.json"
    data = json.loads(path.read_text())
    data["1"]["symmetries_continuous"] = [{"axis": [0, 0, 2], "offset": [0, 1, 0]}]
    path.write_text(json.dumps(data))
    info = read_models_info(path)[1]
    assert info.symmetric and info.symmetries_continuous[0][0].tolist() == [0, 0, 1]
    assert info.symmetries_continuous[0][1].tolist() == [0, 1, 0]


def test_missing_files_and_splits(tiny_bop_copy):
    layout = BopLayout(tiny_bop_copy)
    with pytest.raises(FileNotFoundError, match="split folder missing"):
        layout.scenes("train_pbr")
    with pytest.raises(ValueError, match="folder name"):
        layout.scenes("../x")
    (tiny_bop_copy / "test" / "000002" / "scene_camera.json").unlink()
    with pytest.raises(FileNotFoundError, match="scene_camera.json: file missing"):
        layout.scenes("test")[1].images  # noqa: B018
    with pytest.raises(FileNotFoundError, match="dataset root not found"):
        BopLayout(tiny_bop_copy / "nothing")
