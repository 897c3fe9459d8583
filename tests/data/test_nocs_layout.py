"""Reading and writing the NOCS folder layout (fsnet.data.components.nocs_layout)."""

from __future__ import annotations

import fractions
import os
import pickle
import shutil

import cv2
import numpy as np
import pytest
from nocs_tiny import FRAMES, H, W, build_tiny_nocs, make_frame, model_extents

from fsnet.constants import MASK_BACKGROUND
from fsnet.data.components import nocs_layout as nl
from fsnet.data.components.nocs_layout import (
    MetaEntry,
    NocsFrame,
    NocsLayout,
    decode_coord,
    encode_coord,
    frame_prefix,
    write_frame,
    write_split_list,
)
from fsnet.utils import atomic
from fsnet.utils.safe_pickle import UnsafePickleError


def _write(prefix, arrays, **kw):
    return write_frame(prefix, arrays["color"], arrays["depth"], arrays["mask"], arrays["coord"],
                       arrays["meta"], arrays["label"], **kw)


def test_round_trip_reads_back_what_was_written(tiny_nocs):
    root, written = tiny_nocs
    layout = NocsLayout(root)
    for split in ("train", "test"):
        frames = layout.split_frames(split)
        assert [f.name for f in frames] == [f"{split}/scene_{s}/{i:04d}" for s, i in FRAMES[split]]
        for frame in frames:
            ref = written[frame.name]
            assert frame.split == split and frame.is_complete() and frame.has_coord()
            np.testing.assert_array_equal(frame.load_color(), ref["color"])
            depth = frame.load_depth()
            assert depth.dtype == np.uint16
            np.testing.assert_array_equal(depth, ref["depth"])
            mask = frame.load_mask()
            assert mask.dtype == np.uint8
            np.testing.assert_array_equal(mask, ref["mask"])
            coord = frame.load_coord()
            assert coord.dtype == np.float32 and coord.shape == (H, W, 3)
            obj = mask != MASK_BACKGROUND
            assert np.abs(coord[obj] - ref["coord"][obj]).max() <= 0.5 / 255 + 1e-6
            np.testing.assert_allclose(coord[~obj], np.broadcast_to([-0.5, -0.5, 0.5], coord[~obj].shape))
            assert frame.load_meta() == [MetaEntry(*m) for m in ref["meta"]]
            label = frame.load_label()
            for key, value in ref["label"].items():
                if key == "model_list":
                    assert label[key] == value
                else:
                    np.testing.assert_array_equal(label[key], value)


def test_coord_encoding_hand_computed():
    p = np.array([[[0.5, -0.5, 0.5], [-0.5, 0.5, -0.5], [0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]], np.float32)
    bgr = encode_coord(p)
    # c = p + 0.5, c_z -> 1 - c_z, RGB -> BGR, round(255 c); NaN -> black
    np.testing.assert_array_equal(bgr[0], [[0, 0, 255], [255, 255, 0], [128, 128, 128], [0, 0, 0]])
    back = decode_coord(bgr)
    np.testing.assert_allclose(back[0, :2], p[0, :2])
    # 127.5 rounds to 128 on every channel; the flip of z turns that half step negative
    np.testing.assert_allclose(back[0, 2], [0.5 / 255, 0.5 / 255, -0.5 / 255], atol=1e-7)
    np.testing.assert_allclose(back[0, 3], [-0.5, -0.5, 0.5])  # background decodes to the black corner


def test_coord_round_trip_within_half_a_step():
    p = np.random.default_rng(1).uniform(-0.5, 0.5, size=(20, 30, 3)).astype(np.float32)
    assert np.abs(decode_coord(encode_coord(p)) - p).max() <= 0.5 / 255 + 1e-6


def test_camera_style_depth_and_three_channel_mask(tmp_path):
    depth = np.array([[0, 255, 256, 65535], [1000, 4097, 300, 12345]], dtype=np.uint16)
    enc = np.zeros((2, 4, 3), np.uint8)
    enc[..., 1], enc[..., 2] = depth >> 8, depth & 255  # depth = ch1 * 256 + ch2 (cv2 channel order)
    mask = np.array([[255, 1, 2, 255], [3, 3, 255, 1]], np.uint8)
    mask3 = np.stack([np.zeros_like(mask), np.full_like(mask, 7), mask], axis=2)
    frame = NocsFrame(tmp_path / "0000")
    cv2.imwrite(str(frame.depth_path), enc)
    cv2.imwrite(str(frame.mask_path), mask3)
    np.testing.assert_array_equal(frame.load_depth(), depth)
    np.testing.assert_array_equal(frame.load_mask(), mask)


def test_train_label_without_size_is_filled_from_the_obj(tiny_nocs, tmp_path):
    root, written = tiny_nocs
    frame = NocsLayout(root).split_frames("train")[0]
    raw = frame.load_label(complete=False)
    assert not {"size", "poses", "handle_visibility"} & raw.keys()
    label = frame.load_label()
    ext = model_extents("train")
    np.testing.assert_allclose(label["size"], np.stack([ext[m] for m in raw["model_list"]]), rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(label["size"], axis=1), 1.0, rtol=1e-6)
    s, rot, t = raw["scales"], raw["rotations"], raw["translations"]
    for i in range(2):
        np.testing.assert_allclose(label["poses"][i, :3, :3], s[i] * rot[i], rtol=1e-6)
        np.testing.assert_allclose(label["poses"][i, :3, 3], t[i])
        np.testing.assert_array_equal(label["poses"][i, 3], [0, 0, 0, 1])
    np.testing.assert_array_equal(label["handle_visibility"], [1, 1])
    assert label["size"].dtype == np.float32 and label["class_ids"].dtype == np.int64


def test_model_extents_are_read_once_and_cached(tiny_copy):
    layout = NocsLayout(tiny_copy)
    first = layout.model_extents("train", "bottle_a_norm")
    np.testing.assert_allclose(first, model_extents("train")["bottle_a_norm"], rtol=1e-6)
    layout.model_path("train", "bottle_a_norm").unlink()
    np.testing.assert_array_equal(layout.model_extents("train", "bottle_a_norm"), first)  # from the cache
    with pytest.raises(FileNotFoundError, match="bottle_a_norm"):
        NocsLayout(tiny_copy).model_extents("train", "bottle_a_norm")


def test_fill_without_layout_is_a_clear_error(tiny_nocs):
    frame = NocsLayout(tiny_nocs[0]).split_frames("train")[0]
    bare = NocsFrame(frame.prefix, "train")
    with pytest.raises(ValueError, match=r"0000_label\.pkl: cannot fill the label: label has no 'size'"):
        bare.load_label()


def test_writes_are_deterministic_byte_for_byte(tmp_path):
    arrays = make_frame("test", 0, np.random.default_rng(3))
    a, b = _write(tmp_path / "a" / "0000", arrays), _write(tmp_path / "b" / "0000", arrays)
    for kind in nl.SUFFIXES:
        assert a.path(kind).read_bytes() == b.path(kind).read_bytes(), kind
    root_a, root_b = tmp_path / "ra", tmp_path / "rb"
    build_tiny_nocs(root_a, seed=5)
    build_tiny_nocs(root_b, seed=5)
    files_a = sorted(p.relative_to(root_a) for p in root_a.rglob("*") if p.is_file())
    assert files_a == sorted(p.relative_to(root_b) for p in root_b.rglob("*") if p.is_file())
    assert all((root_a / f).read_bytes() == (root_b / f).read_bytes() for f in files_a)


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_failure_while_writing_leaves_nothing(tmp_path, monkeypatch):
    arrays = make_frame("test", 0, np.random.default_rng(0))
    real = atomic._write_temp
    calls = []

    def failing(path, data):
        calls.append(path)
        if len(calls) == 4:
            raise OSError("disk full (simulated)")
        return real(path, data)

    monkeypatch.setattr(atomic, "_write_temp", failing)
    folder = tmp_path / "scene_1"
    with pytest.raises(OSError, match="simulated"):
        _write(folder / "0000", arrays)
    assert len(calls) == 4
    assert _listing(folder) == []  # no temporary files, no half frame


def test_failure_while_renaming_leaves_an_incomplete_frame_without_temporaries(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    old, new = make_frame("test", 0, rng), make_frame("test", 0, rng)
    folder = tmp_path / "scene_1"
    frame = _write(folder / "0000", old)
    assert frame.is_complete()
    real_replace = os.replace
    calls = []

    def failing(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError("power cut (simulated)")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="simulated"):
        _write(folder / "0000", new)
    monkeypatch.setattr(os, "replace", real_replace)
    assert not any(name.endswith(".tmp") for name in _listing(folder))
    # the old label went first, so the half-rewritten frame cannot pass as complete
    assert not frame.is_complete()
    np.testing.assert_array_equal(frame.load_color(), new["color"])  # renamed before the failure
    np.testing.assert_array_equal(frame.load_mask(), old["mask"])  # not reached


def test_writer_validates_inputs(tmp_path):
    arrays = make_frame("train", 0, np.random.default_rng(0))
    prefix = tmp_path / "s" / "0000"
    bad_depth = dict(arrays, depth=arrays["depth"].astype(np.float32))
    with pytest.raises(ValueError, match=r"depth_mm: expected a \(H, W\) uint16 array, got float32"):
        _write(prefix, bad_depth)
    with pytest.raises(ValueError, match=r"mask: expected size \(H, W\) = \(48, 64\)"):
        _write(prefix, dict(arrays, mask=arrays["mask"][:-1]))
    mask = arrays["mask"].copy()
    mask[0, 0] = 9
    with pytest.raises(ValueError, match=r"mask: instance id\(s\) \[9\] not in the meta file"):
        _write(prefix, dict(arrays, mask=mask))
    label = dict(arrays["label"], class_ids=np.array([1, 7]))
    with pytest.raises(ValueError, match=r"class_ids outside 1..6: \[1\] = 7"):
        _write(prefix, dict(arrays, label=label))
    label = dict(arrays["label"], extra=fractions.Fraction(1, 2))
    with pytest.raises(ValueError, match="restricted unpickler refuses"):
        _write(prefix, dict(arrays, label=label))
    with pytest.raises(ValueError, match="listed twice"):
        _write(prefix, dict(arrays, meta=arrays["meta"] + [(1, 1, "x")]))
    assert not (tmp_path / "s").exists() or _listing(tmp_path / "s") == []


def test_coord_none_writes_no_nocs_map_and_removes_an_old_one(tmp_path):
    arrays = make_frame("train", 0, np.random.default_rng(0))
    frame = _write(tmp_path / "0000", arrays)
    assert frame.has_coord()
    _write(tmp_path / "0000", dict(arrays, coord=None))
    assert not frame.has_coord() and frame.is_complete()


def test_load_label_refuses_unsafe_and_invalid_pickles(tmp_path):
    frame = NocsFrame(tmp_path / "0000")
    frame.label_path.write_bytes(pickle.dumps({"class_ids": fractions.Fraction(1, 3)}))
    with pytest.raises(UnsafePickleError, match=r"0000_label\.pkl: refusing to load fractions\.Fraction"):
        frame.load_label()
    label = make_frame("test", 0, np.random.default_rng(0))["label"]
    label["rotations"] = label["rotations"] * 2
    frame.label_path.write_bytes(pickle.dumps(label))
    with pytest.raises(ValueError, match=r"0000_label\.pkl: rotations\[0\] is not a rotation"):
        frame.load_label()
    del label["scales"]
    frame.label_path.write_bytes(pickle.dumps(label))
    with pytest.raises(ValueError, match="missing key.* scales"):
        frame.load_label()


def test_label_problems_shapes_and_values():
    label = make_frame("test", 0, np.random.default_rng(0))["label"]
    assert nl.label_problems(label, (H, W)) == []
    assert nl.label_problems(dict(label, bboxes=label["bboxes"][:, :3])) == [
        "'bboxes' has shape (2, 3), expected (2, 4) (N = 2 instances)"]
    out = nl.label_problems(dict(label, bboxes=np.array([[0, 0, 10, 10], [5, 5, 60, 10]])), (H, W))
    assert out == ["bboxes[1] = [5, 5, 60, 10] [y1, x1, y2, x2] lies outside the 64x48 image"]
    assert nl.label_problems(dict(label, scales=np.array([0.1, np.inf], np.float32))) == [
        "'scales' has non-finite values"]
    reflected = label["rotations"].copy()
    reflected[1, :, 0] *= -1
    out = nl.label_problems(dict(label, rotations=reflected))
    assert len(out) == 2 and out[0].startswith("rotations[1] is not a rotation") and "det = -1" in out[0]
    assert out[1].startswith("poses[1] differs")
    assert nl.label_problems([1, 2]) == ["expected a dict of label arrays, got list"]


def test_consistency_bbox_against_mask_extent():
    arrays = make_frame("train", 0, np.random.default_rng(0))
    meta = [MetaEntry(*m) for m in arrays["meta"]]
    assert nl.consistency_problems(arrays["mask"], meta, arrays["label"], bbox_tol=0) == []
    label = dict(arrays["label"], bboxes=arrays["label"]["bboxes"] + np.array([[0, 0, 0, 6], [0, 0, 0, 0]]))
    assert nl.consistency_problems(arrays["mask"], meta, label, bbox_tol=5) == [
        ("label", "bboxes[0] = [5, 4, 20, 36] is 6 px from the mask extent [5, 4, 20, 30] of instance 1 "
                  "(tolerance 5 px)")]
    assert nl.consistency_problems(arrays["mask"], meta, label, bbox_tol=6) == []


def test_split_lists_globbing_and_fallbacks(tiny_copy):
    real = tiny_copy / "Real"
    (real / "train_list.txt").rename(real / "train_list_all.txt")
    layout = NocsLayout(tiny_copy)
    assert layout.list_path("train") == real / "train_list_all.txt"
    assert [f.name for f in layout.split_frames("train")] == ["train/scene_1/0000", "train/scene_2/0000"]
    (real / "train_list_all.txt").unlink()
    # globbing sorts naturally: scene_2 before scene_10
    shutil.copytree(real / "train" / "scene_2", real / "train" / "scene_10")
    assert layout.list_path("train") is None
    assert [f.name for f in layout.split_frames("train")] == [
        "train/scene_1/0000", "train/scene_2/0000", "train/scene_10/0000"]
    # models may also live in obj_models/{split}/
    (tiny_copy / "obj_models" / "real_test").rename(tiny_copy / "obj_models" / "test")
    assert layout.model_path("test", "can_c_norm") == tiny_copy / "obj_models" / "test" / "can_c_norm.obj"
    assert layout.split_frames("test")[0].load_label()["size"].shape == (2, 3)


def test_layout_errors_name_the_path(tmp_path, tiny_copy):
    with pytest.raises(FileNotFoundError, match=f"{tmp_path / 'nope'}: dataset root not found"):
        NocsLayout(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty/Real: missing"):
        NocsLayout(tmp_path / "empty")
    layout = NocsLayout(tiny_copy)
    with pytest.raises(ValueError, match=r"split must be one of \('train', 'test'\), got 'val'"):
        layout.split_frames("val")
    (tiny_copy / "Real" / "test_list.txt").unlink()
    shutil.rmtree(tiny_copy / "Real" / "test")
    with pytest.raises(FileNotFoundError,
                       match=r"Real/test: split folder missing \(and no list .*test_list\.txt"):
        layout.split_frames("test")
    (tiny_copy / "Real" / "train_list.txt").write_text("train/scene_1/0000\n../../etc/passwd\n")
    with pytest.raises(ValueError, match=r"train_list\.txt: line 2: frame '\.\./\.\./etc/passwd' must be"):
        layout.split_frames("train")
    with pytest.raises(FileNotFoundError,
                       match=r"model 'ghost' not found: looked for .*real_train/ghost\.obj"):
        layout.model_path("train", "ghost")
    with pytest.raises(ValueError, match="plain file stem"):
        layout.model_path("train", "../x")
    with pytest.raises(FileNotFoundError, match=r"0000_depth\.png: file missing"):
        NocsFrame(tmp_path / "0000").load_depth()


def test_write_split_list_accepts_frames_and_names(tmp_path):
    prefix = frame_prefix(tmp_path, "test", 3, 7)
    assert prefix == tmp_path / "Real" / "test" / "scene_3" / "0007"
    path = write_split_list(tmp_path, "test", [NocsFrame(prefix), "test/scene_1/0000"])
    assert path.read_text() == "test/scene_3/0007\ntest/scene_1/0000\n"
    with pytest.raises(ValueError, match="must be a relative path"):
        write_split_list(tmp_path, "test", ["/abs/0000"])


def test_dataset_card_round_trip(tmp_path):
    (tmp_path / "Real").mkdir()
    assert NocsLayout(tmp_path).dataset_card() is None
    nl.write_dataset_card(tmp_path, {"seed": 3, "generator": "fsnet-synth", "frames": {"train": 2}})
    card = NocsLayout(tmp_path).dataset_card()
    assert card == {"frames": {"train": 2}, "generator": "fsnet-synth", "seed": 3}
    assert (tmp_path / "dataset_card.json").read_text().startswith('{\n  "frames": {\n    "train": 2')
    (tmp_path / "dataset_card.json").write_text("{oops")
    with pytest.raises(ValueError, match="dataset_card.json: not valid JSON"):
        NocsLayout(tmp_path).dataset_card()
