"""Writing the BOP layout (fsnet.formats.bop.writer): the real conventions (bop_toolkit's boxes, JSON keyed
by ids as strings, lists aligned by index, mask names, depth_scale), diameters, atomic and ordered writes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from fsnet.formats.bop.layout import NO_BOX, bbox_xywh
from fsnet.formats.bop.models_info import ModelInfo, max_pairwise_distance
from fsnet.formats.bop.paths import mask_path, model_name, model_path, scene_dir
from fsnet.formats.bop.writer import (
    GroundTruthInfo,
    camera_entry,
    depth_to_png_units,
    gt_entry,
    image_targets,
    write_camera,
    write_image,
    write_models_info,
    write_scene_annotations,
    write_test_targets,
)


def test_boxes_follow_bop_toolkit():
    mask = np.zeros((10, 20), bool)
    mask[2:5, 3:9] = True  # rows 2..4, columns 3..8
    assert bbox_xywh(mask) == (3, 2, 5, 2)  # w = x_max - x_min, as bop_toolkit's calc_2d_bbox
    assert bbox_xywh(mask, offset=(-7, 4)) == (-4, 6, 5, 2)
    assert bbox_xywh(np.zeros((4, 4), bool)) == NO_BOX == (-1, -1, -1, -1)


def test_gt_info_counts_and_fraction():
    sil = np.zeros((6, 8), bool)
    sil[1:5, 1:7] = True  # 24 pixels
    vis = sil.copy()
    vis[:, 4:] = False  # 12 visible
    depth = np.ones((6, 8), np.uint16)
    depth[1, 1:4] = 0  # 3 silhouette pixels without depth
    info = GroundTruthInfo.from_masks(sil, vis, depth, bbox_obj=(-2, 1, 8, 3))
    assert info.to_json() == {"bbox_obj": [-2, 1, 8, 3], "bbox_visib": [1, 1, 2, 3], "px_count_all": 24,
                              "px_count_valid": 21, "px_count_visib": 12, "visib_fract": 0.5}
    hidden = GroundTruthInfo.from_masks(sil, np.zeros_like(sil), depth)
    assert hidden.bbox_obj == hidden.bbox_visib == NO_BOX and hidden.visib_fract == 0.0
    assert hidden.px_count_all == 24


def test_diameter_is_the_largest_vertex_distance():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(400, 3)) * [30.0, 10.0, 5.0]
    brute = max(np.linalg.norm(pts[i] - pts, axis=1).max() for i in range(len(pts)))
    assert max_pairwise_distance(pts) == pytest.approx(brute, rel=1e-12)
    flat = np.c_[rng.normal(size=(50, 2)), np.zeros(50)]  # no 3D hull: every pair is compared
    assert max_pairwise_distance(flat) == pytest.approx(
        max(np.linalg.norm(flat[i] - flat, axis=1).max() for i in range(50)), rel=1e-12)


def test_models_info_json(tmp_path):
    v = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 50.0, -20.0]])
    half_turn = np.diag([-1.0, 1.0, -1.0, 1.0])
    infos = {10: ModelInfo.from_vertices(v, [half_turn]),
             2: ModelInfo.from_vertices(v, symmetries_continuous=[(np.array([0.0, 1.0, 0.0]), np.zeros(3))])}
    text = write_models_info(tmp_path, infos).read_text()
    assert text.index('"2"') < text.index('"10"')  # ids ascending as numbers, keys as strings
    data = json.loads(text)
    assert set(data) == {"2", "10"}
    e = data["10"]
    assert e["diameter"] == pytest.approx(np.linalg.norm(v[1] - v[2]))
    assert (e["min_x"], e["min_y"], e["min_z"]) == (0.0, 0.0, -20.0)
    assert (e["size_x"], e["size_y"], e["size_z"]) == (100.0, 50.0, 20.0)
    assert e["symmetries_discrete"] == [half_turn.reshape(-1).tolist()] and "symmetries_continuous" not in e
    assert data["2"]["symmetries_continuous"] == [{"axis": [0.0, 1.0, 0.0], "offset": [0.0, 0.0, 0.0]}]
    assert "-0.0" not in text


def test_camera_json(tmp_path):
    write_camera(tmp_path, 572.4114, 573.57043, 325.2611, 242.04899, 640, 480, 1.0)
    cam = json.loads((tmp_path / "camera.json").read_text())
    assert cam == {"cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0, "fx": 572.4114, "fy": 573.57043,
                   "height": 480, "width": 640}
    with pytest.raises(ValueError, match="depth_scale"):
        write_camera(tmp_path, 1.0, 1.0, 0.0, 0.0, 4, 4, 0.0)


def test_depth_scale_conversion():
    mm = np.array([[0, 1000, 6553]], np.uint16)
    np.testing.assert_array_equal(depth_to_png_units(mm, 1.0), mm)
    np.testing.assert_array_equal(depth_to_png_units(mm, 0.1), [[0, 10000, 65530]])
    with pytest.raises(ValueError, match="uint16"):
        depth_to_png_units(np.array([[7000]], np.uint16), 0.1)


def _image(tmp_path: Path):
    scene = scene_dir(tmp_path, "test", 3)
    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[..., 0] = 200  # red
    depth = np.arange(48, dtype=np.uint16).reshape(6, 8)
    m0, m1 = np.zeros((6, 8), bool), np.zeros((6, 8), bool)
    m0[1:3, 1:3] = True
    m1[4:, 5:] = True
    return scene, rgb, depth, [m0, m1]


def test_image_files_follow_the_bop_names(tmp_path):
    scene, rgb, depth, masks = _image(tmp_path)
    written = write_image(scene, 7, rgb, depth, masks, [m | np.roll(m, 1, 0) for m in masks])
    rel = sorted(p.relative_to(tmp_path).as_posix() for p in written)
    assert rel == ["test/000003/depth/000007.png", "test/000003/mask/000007_000000.png",
                   "test/000003/mask/000007_000001.png", "test/000003/mask_visib/000007_000000.png",
                   "test/000003/mask_visib/000007_000001.png", "test/000003/rgb/000007.png"]
    assert cv2.imread(str(scene / "rgb" / "000007.png"))[0, 0].tolist() == [0, 0, 200]  # stored BGR: red
    back = cv2.imread(str(scene / "depth" / "000007.png"), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint16 and np.array_equal(back, depth)
    mv = cv2.imread(str(mask_path(scene, "mask_visib", 7, 1)), cv2.IMREAD_UNCHANGED)
    assert mv.dtype == np.uint8 and set(np.unique(mv)) == {0, 255} and np.array_equal(mv == 255, masks[1])
    with pytest.raises(ValueError, match="masks"):
        write_image(scene, 8, rgb, depth, masks, masks[:1])
    with pytest.raises(ValueError, match="depth"):
        write_image(scene, 8, rgb, depth.astype(np.int32), masks)


def _entries():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    cams, gts, infos = {}, {}, {}
    for im in (2, 10):
        cams[im] = camera_entry(K, 1.0, np.eye(3), np.array([0.0, 0.0, 800.0]))
        gts[im] = [gt_entry(1, np.eye(3), [10.0, -5.0, 900.0 + im]), gt_entry(11, np.eye(3), [0.0, 0.0, 950.0])]
        infos[im] = [{"bbox_obj": [1, 2, 3, 4], "bbox_visib": [1, 2, 3, 4], "px_count_all": 10,
                      "px_count_valid": 9, "px_count_visib": 10, "visib_fract": 1.0},
                     {"bbox_obj": [5, 5, 5, 5], "bbox_visib": [-1, -1, -1, -1], "px_count_all": 7,
                      "px_count_valid": 7, "px_count_visib": 0, "visib_fract": 0.05 * im}]
    return cams, gts, infos


def test_scene_json_files_are_keyed_by_image_id_strings(tmp_path):
    scene = scene_dir(tmp_path, "train", 0)
    write_scene_annotations(scene, *_entries())
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        text = (scene / name).read_text()
        assert text.index('"2"') < text.index('"10"')
        assert list(json.loads(text)) == ["2", "10"]
    gt = json.loads((scene / "scene_gt.json").read_text())["10"]
    assert gt[0] == {"cam_R_m2c": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "cam_t_m2c": [10.0, -5.0, 910.0],
                     "obj_id": 1}
    info = json.loads((scene / "scene_gt_info.json").read_text())["10"]
    assert len(info) == len(gt) and info[1]["bbox_visib"] == [-1, -1, -1, -1]  # aligned by index
    cam = json.loads((scene / "scene_camera.json").read_text())["2"]
    assert cam["cam_K"] == [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0] and cam["depth_scale"] == 1.0
    assert cam["cam_t_w2c"] == [0.0, 0.0, 800.0] and len(cam["cam_R_w2c"]) == 9


def test_scene_gt_info_is_written_last_and_bad_input_writes_nothing(tmp_path, monkeypatch):
    scene = scene_dir(tmp_path, "train", 1)
    order = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (order.append(Path(b).name), real_replace(a, b)))
    write_scene_annotations(scene, *_entries())
    assert order == ["scene_camera.json", "scene_gt.json", "scene_gt_info.json"]
    cams, gts, infos = _entries()
    infos[10] = infos[10][:1]
    other = scene_dir(tmp_path, "train", 2)
    with pytest.raises(ValueError, match="align by index"):
        write_scene_annotations(other, cams, gts, infos)
    cams, gts, infos = _entries()
    del gts[2]
    with pytest.raises(ValueError, match="same image ids"):
        write_scene_annotations(other, cams, gts, infos)
    cams, gts, infos = _entries()
    del gts[2][0]["obj_id"]
    with pytest.raises(ValueError, match="obj_id"):
        write_scene_annotations(other, cams, gts, infos)
    assert not other.exists()


def test_test_targets(tmp_path):
    _, gts, infos = _entries()
    # Image 2: object 11 is 10 % visible (kept at the BOP19 threshold 0.1); image 10: 50 %.
    targets = image_targets(5, 2, gts[2], infos[2]) + image_targets(5, 10, gts[10], infos[10], min_visib_fract=0.6)
    assert targets == [{"im_id": 2, "inst_count": 1, "obj_id": 1, "scene_id": 5},
                       {"im_id": 2, "inst_count": 1, "obj_id": 11, "scene_id": 5},
                       {"im_id": 10, "inst_count": 1, "obj_id": 1, "scene_id": 5}]
    two = image_targets(0, 0, [gts[2][0], gts[2][0]], [infos[2][0], infos[2][0]])
    assert two == [{"im_id": 0, "inst_count": 2, "obj_id": 1, "scene_id": 0}]
    data = json.loads(write_test_targets(tmp_path, targets).read_text())
    assert data == targets
    with pytest.raises(ValueError, match="inst_count"):
        write_test_targets(tmp_path, [{"im_id": 0, "obj_id": 1, "scene_id": 0}])


def test_names():
    assert model_name(5) == "obj_000005"
    assert model_path("R", 12).as_posix() == "R/models/obj_000012.ply"
    assert scene_dir("R", "test", 2).as_posix() == "R/test/000002"
    for bad in (-1, 10**6, 1.0, True):
        with pytest.raises(ValueError, match="obj_id"):
            model_name(bad)
