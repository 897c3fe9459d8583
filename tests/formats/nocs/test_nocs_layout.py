"""Reading the NOCS folder layout (fsnet.formats.nocs.layout): frames, labels completed from the models,
split lists, errors that name the path."""

from __future__ import annotations

import fractions
import pickle
import shutil

import numpy as np
import pytest

from fsnet.constants import MASK_BACKGROUND, NOCS_REAL_INTRINSICS
from fsnet.formats.dataset_card import write_dataset_card
from fsnet.formats.nocs import IncompleteDatasetError, MetaEntry, NocsFrame, NocsLayout
from fsnet.utils.safe_pickle import UnsafePickleError
from nocs_tiny import FRAMES, H, W, make_frame, model_extents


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


def test_an_interrupted_generation_is_refused_with_the_resume_hint(tiny_copy):
    write_dataset_card(tiny_copy, {"generator": "fsnet-synth", "complete": False})
    with pytest.raises(IncompleteDatasetError, match=rf"dataset_card.json: \"complete\": false.*"
                                                     rf"fsnet-synth root={tiny_copy} resume=true"):
        NocsLayout(tiny_copy)
    layout = NocsLayout(tiny_copy, allow_incomplete=True)  # what tools inspecting partial folders use
    assert len(layout.split_frames("train")) == 2
    write_dataset_card(tiny_copy, {"generator": "fsnet-synth", "complete": True})
    NocsLayout(tiny_copy).require_complete()


def test_intrinsics_come_from_the_card_else_nocs_real(tiny_copy):
    nocs_real = {k: NOCS_REAL_INTRINSICS[k] for k in ("fx", "fy", "cx", "cy")}
    assert NocsLayout(tiny_copy).intrinsics() == nocs_real  # no card: NOCS-REAL
    camera = {"fx": 150.0, "fy": 151.0, "cx": 80.0, "cy": 60.0, "width": 160, "height": 120}
    write_dataset_card(tiny_copy, {"camera": camera})  # what fsnet-synth writes
    assert NocsLayout(tiny_copy).intrinsics() == {"fx": 150.0, "fy": 151.0, "cx": 80.0, "cy": 60.0}
    write_dataset_card(tiny_copy, {"camera": camera, "intrinsics": {"fx": 1, "fy": 2, "cx": 3, "cy": 4}})
    assert NocsLayout(tiny_copy).intrinsics() == {"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0}
    write_dataset_card(tiny_copy, {"camera": {"fx": 150.0}})
    with pytest.raises(ValueError, match=r"dataset_card.json: 'camera' must hold numbers fx, fy, cx, cy"):
        NocsLayout(tiny_copy).intrinsics()
