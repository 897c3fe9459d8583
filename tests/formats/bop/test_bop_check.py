"""Checking a BOP folder: a clean folder has no problems; each kind of fault is one line naming its file."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from fsnet.formats.bop import BopLayout, check_image, check_models, check_scene, check_targets


def all_problems(root) -> list[str]:
    layout = BopLayout(root)
    problems = list(check_models(layout)) + list(check_targets(layout))
    cam = layout.camera()
    for split in layout.splits():
        for scene in layout.scenes(split):
            scene_problems = check_scene(scene)
            problems += scene_problems
            if scene_problems:
                continue
            for image in scene.images:
                problems += check_image(image, layout.models_info,
                                        (int(cam["height"]), int(cam["width"]))).problems
    return problems


def test_the_hand_written_folder_is_clean_and_instances_are_counted(tiny_bop):
    root, _ = tiny_bop
    assert all_problems(root) == []
    image = BopLayout(root).scene("test", 1).image(0)
    assert dict(check_image(image, None).instances) == {1: 1, 10: 1}


def edit_json(path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize(("break_it", "file", "message"), [
    (lambda r: (r / "test/000001/depth/000003.png").unlink(), "test/000001/depth/000003.png", "file missing"),
    (lambda r: cv2.imwrite(str(r / "test/000001/depth/000003.png"), np.zeros((60, 80, 3), np.uint16)),
     "test/000001/depth/000003.png", "expected uint16 single-channel depth"),
    (lambda r: cv2.imwrite(str(r / "test/000001/rgb/000003.png"), np.zeros((50, 80, 3), np.uint8)),
     "test/000001/rgb/000003.png", "differs from camera.json"),
    (lambda r: (r / "test/000002/mask_visib/000005_000000.png").unlink(), "test/000002/mask_visib/000005_000000.png",
     "file missing"),
    (lambda r: cv2.imwrite(str(r / "test/000002/mask_visib/000005_000000.png"), np.zeros((60, 80), np.uint8)),
     "test/000002/mask_visib/000005_000000.png", "empty mask, but scene_gt_info gives bbox_visib"),
    (lambda r: edit_json(r / "test/000002/scene_gt_info.json", lambda d: d["5"][0].update(
        bbox_visib=[d["5"][0]["bbox_visib"][0] + 3, *d["5"][0]["bbox_visib"][1:]])),
     "test/000002/mask_visib/000005_000000.png", "is more than 1 px from the mask's extent"),
    (lambda r: edit_json(r / "test/000002/scene_gt_info.json", lambda d: d["5"][0].update(px_count_visib=3)),
     "test/000002/mask_visib/000005_000000.png", "px_count_visib 3"),
    (lambda r: [edit_json(r / "test/000002/scene_gt.json", lambda d: d["5"][0].update(obj_id=7)),
                edit_json(r / "test_targets_bop19.json", lambda d: d[3].update(obj_id=7))],
     "test/000002: image 5, instance 0", "obj_id 7 not in models/models_info.json"),
    (lambda r: edit_json(r / "test/000002/scene_gt.json", lambda d: d["5"][0].update(
        cam_R_m2c=[1, 0, 0, 0, 1, 0, 0, 0, 1.5])), "test/000002: image 5, instance 0", "not a rotation"),
    (lambda r: edit_json(r / "test/000002/scene_gt.json", lambda d: d["5"][0].update(cam_t_m2c=[0, 0, -4])),
     "test/000002: image 5, instance 0", "behind the camera"),
    (lambda r: edit_json(r / "test/000002/scene_gt.json", lambda d: d["5"][0].pop("obj_id")),
     "test/000002/scene_gt.json", "lacks field 'obj_id'"),
    (lambda r: edit_json(r / "models/models_info.json", lambda d: d["1"].update(size_x=70.0)),
     "models/obj_000001.ply", "models_info.json gives min"),
    (lambda r: edit_json(r / "models/models_info.json", lambda d: d["1"].update(diameter=10.0)),
     "models/obj_000001.ply", "diameter 10.0 mm"),
    (lambda r: (r / "models/obj_000010.ply").unlink(), "models/obj_000010.ply", "file missing"),
    (lambda r: edit_json(r / "test_targets_bop19.json", lambda d: d[0].update(inst_count=2)),
     "test_targets_bop19.json", "target 0: inst_count 2 of obj_id 1, but image 0 of scene 1 annotates 1"),
    (lambda r: edit_json(r / "test_targets_bop19.json", lambda d: d[0].update(im_id=9)),
     "test_targets_bop19.json", "target 0: image 9 not in"),
])
def test_each_fault_is_one_line_naming_its_file(tiny_bop_copy, break_it, file, message):
    break_it(tiny_bop_copy)
    problems = all_problems(tiny_bop_copy)
    assert len(problems) == 1, problems
    assert str(tiny_bop_copy / file) in problems[0] and message in problems[0], problems[0]
