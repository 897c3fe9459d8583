"""`fsnet-data check` and `fsnet-data preview` on a tiny NOCS-layout folder and broken copies of it."""

from __future__ import annotations

import fractions
import pickle

import cv2
import numpy as np
import pytest

from fsnet.cli.data import main
from fsnet.formats.dataset_card import write_dataset_card
from fsnet.utils.safe_pickle import safe_load
from nocs_tiny import H, W

FRAME = "Real/train/scene_1/0000"


def _check(root, capsys, *args):
    """``fsnet-data check`` without the geometric check: the tiny folder's depth and NOCS map are random
    noise, so only its files and their agreement are checked here (geometry: test_nocs_geometry_check.py)."""
    code = main(["check", str(root), "--no-progress", "--no-geometry", *args])
    return code, capsys.readouterr().out


def _edit_label(root, **changes):
    path = root / f"{FRAME}_label.pkl"
    label = safe_load(path)
    for key, edit in changes.items():
        label[key] = edit(label[key])
    path.write_bytes(pickle.dumps(label))


def test_good_folder_passes(tiny_nocs, capsys):
    code, out = _check(tiny_nocs[0], capsys)
    assert code == 0, out
    assert out.splitlines()[-3:] == [
        "  train: 2 frames (2 with a NOCS map), 4 labelled instances: "
        "bottle 2, bowl 0, camera 0, can 0, laptop 0, mug 2",
        "  test: 1 frames (1 with a NOCS map), 2 labelled instances: "
        "bottle 0, bowl 0, camera 0, can 1, laptop 1, mug 0",
        "no problems",
    ]
    code, out = _check(tiny_nocs[0], capsys, "--split", "test")
    assert code == 0 and "train:" not in out


def _missing_depth(root):
    (root / f"{FRAME}_depth.png").unlink()
    return "_depth.png", "file missing"


def _wrong_size(root):
    cv2.imwrite(str(root / f"{FRAME}_mask.png"), np.full((H // 2, W // 2), 255, np.uint8))
    return "_mask.png", f"size {W // 2}x{H // 2} differs from the color image {W}x{H}"


def _wrong_coord_size(root):
    cv2.imwrite(str(root / f"{FRAME}_coord.png"), np.zeros((H, W + 1, 3), np.uint8))
    return "_coord.png", f"size {W + 1}x{H} differs from the color image {W}x{H}"


def _wrong_depth_dtype(root):
    cv2.imwrite(str(root / f"{FRAME}_depth.png"), np.zeros((H, W), np.uint8))
    return "_depth.png", "expected uint16 single-channel depth"


def _mask_id_not_in_meta(root):
    path = root / f"{FRAME}_mask.png"
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    mask[-1, -1] = 9
    cv2.imwrite(str(path), mask)
    return "_mask.png", "instance id(s) [9] not in the meta file"


def _label_instance_missing_from_mask(root):
    path = root / f"{FRAME}_mask.png"
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    mask[mask == 2] = 255
    cv2.imwrite(str(path), mask)
    return "_label.pkl", "instance_ids[1] = 2 not present in the mask"


def _non_orthonormal_rotation(root):
    _edit_label(root, rotations=lambda r: r * np.float32([[1.0, 1.0, 1.3], [1, 1, 1]])[:, :, None])
    return "_label.pkl", "rotations[0] is not a rotation (max |R^T R - I| = "


def _class_id_7(root):
    _edit_label(root, class_ids=lambda c: np.array([7, c[1]]))
    return "_label.pkl", "class_ids outside 1..6: [0] = 7"


def _unreadable_pickle(root):
    (root / f"{FRAME}_label.pkl").write_bytes(b"\x80\x04not a pickle at all")
    return "_label.pkl", "not a readable pickle"


def _forbidden_class(root):
    (root / f"{FRAME}_label.pkl").write_bytes(pickle.dumps({"class_ids": fractions.Fraction(1, 2)}))
    return "_label.pkl", "pickle refused by the restricted unpickler (refusing to load fractions.Fraction"


def _bbox_off(root):
    _edit_label(root, bboxes=lambda b: b + np.array([[0, 0, 9, 0], [0, 0, 0, 0]]))
    return "_label.pkl", "bboxes[0] = [5, 4, 29, 30] is 9 px from the mask extent [5, 4, 20, 30]"


def _missing_model(root):
    (root / "obj_models/real_train/mug_b_norm.obj").unlink()
    return "_meta.txt", "instance 2: model 'mug_b_norm' not found"


def _shape_mismatch(root):
    _edit_label(root, translations=lambda t: t[:1])
    return "_label.pkl", "'translations' has shape (1, 3), expected (2, 3) (N = 2 instances)"


@pytest.mark.parametrize("breaker", [
    _missing_depth, _wrong_size, _wrong_coord_size, _wrong_depth_dtype, _mask_id_not_in_meta,
    _label_instance_missing_from_mask, _non_orthonormal_rotation, _class_id_7, _unreadable_pickle,
    _forbidden_class, _bbox_off, _shape_mismatch,
], ids=lambda f: f.__name__.strip("_"))
def test_broken_copy_reports_one_line(tiny_copy, capsys, breaker):
    suffix, text = breaker(tiny_copy)
    code, out = _check(tiny_copy, capsys, "--split", "train")
    assert code == 1
    problems = [line for line in out.splitlines() if ": " in line and not line.startswith(("  ", "checked"))]
    assert problems == [line for line in problems if line.startswith(str(tiny_copy / FRAME) + suffix + ": ")]
    assert len(problems) == 1, out
    assert problems[0].startswith(f"{tiny_copy / FRAME}{suffix}: {text}"), out
    assert out.splitlines()[-1] == "1 problem"


def test_missing_model_is_reported_for_every_frame_using_it(tiny_copy, capsys):
    suffix, text = _missing_model(tiny_copy)
    code, out = _check(tiny_copy, capsys, "--split", "train")
    lines = [line for line in out.splitlines() if text in line]
    assert code == 1 and len(lines) == 2  # both train frames list the mug
    assert lines[0].startswith(f"{tiny_copy / FRAME}{suffix}: {text}")


def test_missing_root_list_and_frames(tmp_path, tiny_copy, capsys):
    code, out = _check(tmp_path / "nope", capsys)
    assert code == 1 and out.splitlines()[0] == f"{tmp_path / 'nope'}: dataset root not found (expected a " \
        "folder holding Real/ and obj_models/)"
    (tiny_copy / "Real/test_list.txt").write_text("test/scene_1/0000\ntest/scene_9/0003\ntest/scene_1/0000\n")
    code, out = _check(tiny_copy, capsys, "--split", "test")
    assert code == 1
    missing = [f"{tiny_copy}/Real/test/scene_9/0003{s}: file missing"
               for s in ("_color.png", "_depth.png", "_mask.png", "_meta.txt", "_label.pkl")]
    assert missing[0] in out and all(line in out.splitlines() for line in missing)
    assert f"{tiny_copy / 'Real/test_list.txt'}: frame test/scene_1/0000 listed twice" in out.splitlines()
    assert out.splitlines()[-1] == "6 problems"


def test_an_interrupted_generation_is_a_problem_with_the_resume_hint(tiny_copy, capsys):
    write_dataset_card(tiny_copy, {"generator": "fsnet-synth", "complete": False})
    code, out = _check(tiny_copy, capsys)
    assert code == 1
    assert f'{tiny_copy / "dataset_card.json"}: "complete": false' in out and "resume=true" in out
    assert out.splitlines()[-1] == "1 problem"  # the frames written so far are still checked


def test_bbox_tolerance_option(tiny_copy, capsys):
    _bbox_off(tiny_copy)
    assert _check(tiny_copy, capsys, "--split", "train", "--bbox-tol", "9")[0] == 0


def test_preview_writes_side_by_side_pngs(tiny_nocs, tmp_path, capsys):
    out_dir = tmp_path / "previews"
    assert main(["preview", str(tiny_nocs[0]), "--split", "train", "--frames", "0", "1", "--out",
                 str(out_dir)]) == 0
    paths = sorted(out_dir.iterdir())
    assert [p.name for p in paths] == ["train_scene_1_0000.png", "train_scene_2_0000.png"]
    assert capsys.readouterr().out.split() == [str(out_dir / p.name) for p in paths]
    image = cv2.imread(str(paths[0]), cv2.IMREAD_UNCHANGED)
    assert image.shape == (H, 4 * W, 3) and image.dtype == np.uint8
    mask_panel = image[:, 2 * W:3 * W]
    assert (mask_panel[0, 0] == 0).all() and (mask_panel[10, 10] != 0).any()  # background black, instance not


def test_preview_errors(tiny_nocs, tmp_path, capsys):
    args = ["preview", str(tiny_nocs[0]), "--split", "test", "--frames", "5", "--out", str(tmp_path)]
    assert main(args) == 2
    assert "frame index(es) [5] out of range: split 'test' has 1 frames" in capsys.readouterr().err
