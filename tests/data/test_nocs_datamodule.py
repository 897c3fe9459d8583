"""NocsDataModule and NocsObjectDataset on the tiny real-layout folder; collate, detections, configs, CLI."""

from __future__ import annotations

import json

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torch.utils.data import DataLoader

from fsnet.cli.data import main as data_main
from fsnet.cli.train import datamodule_config
from fsnet.data.components.augment import AugmentConfig
from fsnet.data.components.nocs_objects import (
    SAMPLE_SPEC,
    FrameGroupedSampler,
    NocsObjectDataset,
    collate_samples,
)
from fsnet.data.components.points import pixel_point
from fsnet.data.components.splits import evenly_spaced, train_frame_subset
from fsnet.data.nocs_datamodule import NocsDataModule
from fsnet.formats.dataset_card import write_dataset_card
from fsnet.formats.detections import Detection, load_detections, save_detections
from fsnet.formats.nocs import IncompleteDatasetError
from fsnet.utils.config import CONFIG_DIR
from nocs_tiny import FRAMES

POINTS = {"min_object_points": 5, "n_points": 128}


def module(root, **kw) -> NocsDataModule:
    args = dict(batch_size=2, num_workers=0, train_points=POINTS, test_points={"n_points": 128},
                drop_last=False, val_split="test", val_frames=1)
    args.update(kw)
    return NocsDataModule(root, **args)


def test_train_batches_have_the_documented_shapes_and_dtypes(tiny_nocs):
    root, _ = tiny_nocs
    dm = module(root)
    dm.setup("fit")
    assert len(dm.train_set) == 4  # 2 frames x 2 instances
    batches = list(dm.train_dataloader())
    assert sum(b["points"].shape[0] + b["dropped"] for b in batches) == 4
    batch = batches[0]
    B = batch["points"].shape[0]
    for key, (shape, dtype) in SAMPLE_SPEC.items():
        expected = (B, *(128 if d == "N" else d for d in shape))
        assert tuple(batch[key].shape) == expected and batch[key].dtype == dtype, key
        if dtype.is_floating_point:
            assert torch.isfinite(batch[key]).all(), key
    assert len(batch["frame"]) == B and isinstance(batch["dropped"], int)
    assert set(batch["labels"].unique().tolist()) <= {0, 1}
    assert set(batch["category"].tolist()) <= {0, 5}  # bottle and mug
    gt = batch["frame_gt"][0]
    assert gt["RTs"].shape[1:] == (4, 4) and gt["scales"].shape[1:] == (3,)


def test_recon_target_and_residuals_of_raw_samples(tiny_nocs):
    root, written = tiny_nocs
    dm = module(root, augment={"deform": False, "rotate": False, "shift": False, "noise": False})
    dm.setup("fit")
    for batch in dm.train_dataloader():
        obj = (batch["labels"] == 1).unsqueeze(-1)
        expected = torch.where(obj, batch["points"] - batch["T"].unsqueeze(1), torch.zeros(()))
        torch.testing.assert_close(batch["recon_target"], expected)
        for i in range(batch["points"].shape[0]):
            pts = batch["points"][i][batch["labels"][i] == 1]
            torch.testing.assert_close(batch["t_residual"][i], batch["T"][i] - pts.mean(0))
            label = written[batch["frame"][i]]["label"]
            row = list(label["instance_ids"]).index(int(batch["instance_id"][i]))
            torch.testing.assert_close(batch["R"][i], torch.from_numpy(label["rotations"][row]))
            torch.testing.assert_close(batch["T"][i], torch.from_numpy(label["translations"][row]))
            green = torch.from_numpy(label["rotations"][row][:, 1])
            if batch["symmetric"][i]:
                torch.testing.assert_close(batch["green"][i], green)
            else:
                torch.testing.assert_close(batch["green"][i], green)
                torch.testing.assert_close(batch["red"][i], torch.from_numpy(label["rotations"][row][:, 0]))


def test_augmentation_off_gives_the_raw_collated_samples(tiny_nocs):
    root, _ = tiny_nocs
    dm = module(root, augment={"deform": False, "rotate": False, "shift": False, "noise": False})
    dm.setup("fit")
    assert dm.train_dataloader().collate_fn.augment is None
    torch.manual_seed(0)
    batch = next(iter(dm.train_dataloader()))
    # The same loader with the plain collate function (no augmentation stage at all).
    torch.manual_seed(0)
    plain = DataLoader(dm.train_set, batch_size=2, sampler=FrameGroupedSampler(dm.train_set.item_frames),
                       collate_fn=lambda s: collate_samples(s, 128))
    raw = next(iter(plain))
    for key in SAMPLE_SPEC:
        assert torch.equal(batch[key], raw[key]), key
    # With augmentation on, the same draws give other points.
    on = module(root)
    on.setup("fit")
    torch.manual_seed(0)
    assert not torch.equal(next(iter(on.train_dataloader()))["points"], raw["points"])


def test_seed_everything_makes_training_batches_reproducible(tiny_nocs):
    root, _ = tiny_nocs
    dm = module(root)
    dm.setup("fit")
    L.seed_everything(7, workers=True, verbose=False)
    a = next(iter(dm.train_dataloader()))
    L.seed_everything(7, workers=True, verbose=False)
    b = next(iter(dm.train_dataloader()))
    L.seed_everything(8, workers=True, verbose=False)
    c = next(iter(dm.train_dataloader()))
    assert torch.equal(a["points"], b["points"]) and torch.equal(a["size"], b["size"])
    assert not torch.equal(a["points"], c["points"])


def test_worker_processes_yield_the_same_kind_of_batches(tiny_nocs):
    root, _ = tiny_nocs
    dm = module(root, num_workers=1, persistent_workers=True)
    dm.setup("fit")
    L.seed_everything(3, workers=True, verbose=False)
    loader = dm.train_dataloader()
    assert loader.persistent_workers and loader.worker_init_fn is not None
    first = [b["points"] for b in loader]
    L.seed_everything(3, workers=True, verbose=False)
    dm2 = module(root, num_workers=1, persistent_workers=True)
    dm2.setup("fit")
    second = [b["points"] for b in dm2.train_dataloader()]
    assert len(first) == len(second) and all(torch.equal(x, y) for x, y in zip(first, second, strict=True))


def test_eval_samples_are_deterministic(tiny_nocs):
    root, _ = tiny_nocs
    dm = module(root)
    dm.setup("test")
    a, b = dm.test_set[0], dm.test_set[0]
    assert torch.equal(a["points"], b["points"]) and a["frame"] == "test/scene_1/0000"
    assert not torch.equal(dm.test_set[0]["points"], dm.test_set[1]["points"])


def test_train_fraction_is_a_deterministic_nested_subset(tiny_nocs):
    root, _ = tiny_nocs
    frames = [f"train/scene_{k}/0000" for k in range(20)]  # any sequence of frames will do
    half = train_frame_subset(frames, 0.5, seed=0)
    assert len(half) == 10 and half == train_frame_subset(frames, 0.5, 0)
    idx = [frames.index(f) for f in half]
    assert idx == sorted(idx)  # list order is kept
    fifth = train_frame_subset(frames, 0.2, seed=0)
    assert len(fifth) == 4 and set(fifth) <= set(half)
    assert train_frame_subset(frames, 0.5, seed=1) != half
    assert train_frame_subset(frames, 1.0) == frames and len(train_frame_subset(frames, 0.01)) == 1
    for bad in (0, 0.0, -0.5, 1.5, True):
        with pytest.raises(ValueError, match="train_fraction"):
            train_frame_subset(frames, bad)
        with pytest.raises(ValueError, match="train_fraction"):
            NocsDataModule(root, train_fraction=bad)
    dm = module(root, train_fraction=0.5)
    dm.setup("fit")
    assert len(dm.train_set.frames) == 1
    assert dm.train_set.frames[0].name == module(root, train_fraction=0.5).split_frames()["train"][0].name


def test_validation_holds_out_a_training_scene_or_watches_the_test_split(tiny_nocs):
    root, _ = tiny_nocs
    assert evenly_spaced(10, 3).tolist() == [0, 3, 6] and evenly_spaced(3, None).tolist() == [0, 1, 2]
    split = module(root, val_split="train").split_frames()  # the default: whole training scenes held out
    assert [f.name for f in split["val"]] == ["train/scene_1/0000"]
    assert [f.name for f in split["train"]] == ["train/scene_2/0000"]
    with pytest.warns(UserWarning, match="TEST split"):
        split = module(root, val_split="test").split_frames()
    assert [f.name for f in split["val"]] == ["test/scene_1/0000"] and len(split["train"]) == 2
    assert NocsDataModule(root).val_split == "train"
    with pytest.raises(ValueError, match="val_frames=2: .* leaves none to train on"):
        module(root, val_split="train", val_frames=2).split_frames()
    with pytest.raises(ValueError, match="val_split"):
        module(root, val_split="holdout")


def test_too_few_object_points_are_dropped_and_counted(tiny_nocs):
    root, _ = tiny_nocs
    dm = module(root, train_points={"min_object_points": 100000, "n_points": 128}, batch_size=4)
    dm.setup("fit")
    assert all(dm.train_set[i] is None for i in range(len(dm.train_set)))
    batch = next(iter(dm.train_dataloader()))
    assert batch["dropped"] == 4 and batch["points"].shape == (0, 128, 3) and batch["frame"] == []
    # Mixed batch: the Nones go, the rest stays finite, so any loss over it is finite.
    ok = module(root)
    ok.setup("fit")
    samples = [ok.train_set[0], None, ok.train_set[1], None]
    mixed = collate_samples(samples, 128, AugmentConfig())
    assert mixed["dropped"] == 2 and mixed["points"].shape[0] == 2
    obj = mixed["labels"] == 1
    assert (obj.sum(1) > 0).all()
    loss = ((mixed["recon_target"] - (mixed["points"] - mixed["T"].unsqueeze(1))) ** 2)[obj].mean() \
        + (mixed["t_residual"] ** 2).mean() + (mixed["size_residual"] ** 2).mean()
    assert torch.isfinite(loss)


def test_frame_grouped_sampler_keeps_frames_together():
    item_frames = np.array([0, 0, 1, 2, 2, 2, 1, 3])
    torch.manual_seed(0)
    order = list(FrameGroupedSampler(item_frames))
    assert sorted(order) == list(range(8))
    seq = item_frames[order]
    assert len([k for k in range(1, 8) if seq[k] != seq[k - 1]]) == 3  # 4 frames, 3 changes
    torch.manual_seed(0)
    assert list(FrameGroupedSampler(item_frames)) == order
    assert list(FrameGroupedSampler(item_frames, shuffle=False)) == list(range(8))


def test_frame_targets_hold_the_whole_frame_ground_truth(tiny_nocs):
    root, written = tiny_nocs
    dm = module(root)
    dm.setup("test")
    gt = dm.frame_targets("test", 0)
    label = written["test/scene_1/0000"]["label"]
    np.testing.assert_allclose(gt["RTs"][:, :3, :3], label["rotations"])
    np.testing.assert_allclose(gt["RTs"][:, :3, 3], label["translations"])
    np.testing.assert_allclose(gt["scales"], label["scales"][:, None] * label["size"], rtol=1e-6)
    assert gt["class_ids"].tolist() == label["class_ids"].tolist()


def test_detections_json_drives_the_test_set(tiny_nocs, tmp_path):
    root, written = tiny_nocs
    label = written["test/scene_1/0000"]["label"]
    (y1, x1, y2, x2) = label["bboxes"][0]
    dets = [
        Detection("test/scene_1/0000", (y1 - 0.4, x1, y2 + 0.3, x2), int(label["class_ids"][0]), 0.9,
                  ((y1 + y2) // 2, (x1 + x2) // 2)),
        # The second instance's box with the first one's class: no match.
        Detection("test/scene_1/0000", tuple(label["bboxes"][1]), int(label["class_ids"][0]), 0.4),
        Detection("test/scene_1/0000", (0, 0, 10, 10), 1, 0.1),  # nothing there
    ]
    path = save_detections(tmp_path / "dets.json", dets)
    assert load_detections(path) == [Detection(d.frame, d.box, d.class_id, d.score, d.centre) for d in dets]
    assert load_detections(path)[0].box == (y1 - 1, x1, y2 + 1, x2)  # rounded outwards
    dm = module(root, test_boxes="detections", detections=path)
    dm.setup("test")
    assert len(dm.test_set) == 3
    s = [dm.test_set[i] for i in range(3)]
    assert s[0]["has_target"] and s[0]["instance_id"].item() == int(label["instance_ids"][0])
    assert s[0]["score"].item() == pytest.approx(0.9)
    depth = written["test/scene_1/0000"]["depth"]
    torch.testing.assert_close(s[0]["centre"], pixel_point(depth, dm.test_set.K, dets[0].centre, 2))
    for unmatched in s[1:]:
        assert not unmatched["has_target"] and unmatched["instance_id"].item() == -1
        assert (unmatched["labels"] == 0).all() and torch.equal(unmatched["T"], torch.zeros(3))
    batch = next(iter(dm.test_dataloader()))
    assert batch["score"].tolist() == pytest.approx([0.9, 0.4])


def test_detection_files_are_validated(tiny_nocs, tmp_path):
    root, _ = tiny_nocs
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"detections": [{"frame": "test/scene_1/0000", "box": [5, 5, 2, 9],
                                               "class_id": 1}]}))
    with pytest.raises(ValueError, match=r"bad.json\[0\]: box"):
        load_detections(bad)
    bad.write_text(json.dumps([{"frame": "f", "box": [0, 0, 2, 2], "class_id": 7}]))
    with pytest.raises(ValueError, match="class_id"):
        load_detections(bad)
    bad.write_text(json.dumps([{"frame": "f", "box": [0, 0, 2, 2], "class_id": 1, "colour": 3}]))
    with pytest.raises(ValueError, match="unknown keys"):
        load_detections(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_detections(bad)
    save_detections(bad, [Detection("test/scene_9/0000", (0, 0, 4, 4), 1)])
    with pytest.raises(ValueError, match="not in the test frames"):
        NocsObjectDataset(root, "test", detections=load_detections(bad))
    with pytest.raises(ValueError, match="detections JSON"):
        NocsDataModule(root, test_boxes="detections")


def test_hydra_configs_compose_and_instantiate(tiny_nocs, monkeypatch):
    root, _ = tiny_nocs
    monkeypatch.setenv("FSNET_NOCS_ROOT", str(root))
    monkeypatch.delenv("FSNET_DATA", raising=False)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        synth = compose(config_name=None, overrides=["+data=synthetic", "+paths=default"])
        assert synth.data.root == "data/synthetic"
        real = compose(config_name=None, overrides=["+data=nocs", "+paths=default", "data.num_workers=0",
                                                    "data.train_points.min_object_points=5",
                                                    "data.train_points.cut=slab", "data.batch_size=4",
                                                    "data.val_frames=1", "data.drop_last=false"])
        assert real.data.root == str(root) and real.data.test_points.cut == "slab"
        assert synth.data.generate.preset == "demo" and real.data.generate is None
        dm = instantiate(datamodule_config(real))
    assert isinstance(dm, NocsDataModule) and dm.train_cfg.cut == "slab" and dm.test_cfg.max_widen == 3
    assert dm.train_cfg.slab_radius_mm == {"default": 300.0, "bottle": 400.0}
    assert dm.test_cfg.slab_radius_mm == {"default": 400.0} and dm.test_cfg.centre[0] == "detection"
    dm.setup("fit")
    assert next(iter(dm.train_dataloader()))["points"].shape[1:] == (1028, 3)


def test_samples_command_writes_a_picture(tiny_nocs, tmp_path, capsys):
    root, _ = tiny_nocs
    assert data_main(["samples", str(root), "--out", str(tmp_path), "--n", "2"]) == 0
    png = tmp_path / "samples.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(png) in capsys.readouterr().out
    assert data_main(["samples", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2


def test_module_argument_validation(tiny_nocs):
    root, _ = tiny_nocs
    with pytest.raises(ValueError, match="batch_size"):
        NocsDataModule(root, batch_size=0)
    with pytest.raises(ValueError, match="val_frames"):
        NocsDataModule(root, val_frames=0)
    with pytest.raises(ValueError, match="test_boxes"):
        NocsDataModule(root, test_boxes="yolo")
    with pytest.raises(ValueError, match="unknown key"):
        NocsDataModule(root, train_points={"points": 5})
    with pytest.raises(RuntimeError, match="setup"):
        NocsDataModule(root).train_dataloader()
    assert FRAMES["train"]  # the tiny builder's layout is what these tests assume


def test_a_folder_with_only_the_test_split_serves_the_test_stage(tiny_copy):
    import shutil

    shutil.rmtree(tiny_copy / "Real" / "train")
    (tiny_copy / "Real" / "train_list.txt").unlink()
    shutil.rmtree(tiny_copy / "obj_models" / "real_train")
    dm = module(tiny_copy)
    dm.setup("test")
    assert len(dm.test_set) == 2 and dm.test_set[0] is not None
    with pytest.raises(FileNotFoundError, match="train"):
        module(tiny_copy).setup("fit")


def test_an_evaluation_sample_depends_on_its_frame_and_slot_only(tiny_nocs):
    from fsnet.data.components.object_items import evaluation_generator, object_item
    from fsnet.data.components.points import PointConfig, default_test_points

    root, written = tiny_nocs
    points = PointConfig.from_mapping({"n_points": 64}, **default_test_points())
    f0, f1 = (f"train/scene_{k}/0000" for k in (1, 2))
    boxes = {name: written[name]["label"]["bboxes"] for name in (f0, f1)}
    classes = {name: written[name]["label"]["class_ids"] for name in (f0, f1)}

    def det(name, row):
        return Detection(name, tuple(boxes[name][row]), int(classes[name][row]), 0.5)

    # The same detections in two file orders: the frames' own orders (slots) stay the same.
    a = NocsObjectDataset(root, "train", points=points, detections=[det(f0, 0), det(f1, 0), det(f0, 1)])
    b = NocsObjectDataset(root, "train", points=points, detections=[det(f1, 0), det(f0, 0), det(f0, 1)])
    assert a.items_of_frame(0).tolist() == [0, 2] and b.items_of_frame(0).tolist() == [1, 2]
    assert torch.equal(a[0]["points"], b[1]["points"]) and torch.equal(a[2]["points"], b[2]["points"])
    assert torch.equal(a[1]["points"], b[0]["points"])
    # ... and equal to the sample built directly from (seed, frame 0, slot 1).
    depth, mask = a.frame_images(0)
    direct = object_item(depth, mask, a.K, a.object_query(2), a.cfg, 0, generator=evaluation_generator(0, 0, 1))
    assert torch.equal(direct["points"], a[2]["points"])
    other = object_item(depth, mask, a.K, a.object_query(2), a.cfg, 0, generator=evaluation_generator(1, 0, 1))
    assert not torch.equal(other["points"], a[2]["points"])  # the seed matters
def test_an_interrupted_generation_is_refused_by_both_datamodules(tiny_copy):
    from fsnet.data.nocs_frame_datamodule import NocsFrameDataModule

    write_dataset_card(tiny_copy, {"generator": "fsnet-synth", "complete": False})
    for dm in (module(tiny_copy), NocsFrameDataModule(tiny_copy, image_size=(64, 96), num_workers=0)):
        with pytest.raises(IncompleteDatasetError, match="resume=true"):
            dm.setup("fit")


def test_object_samples_use_the_camera_of_the_dataset_card(tiny_copy):
    camera = {"fx": 100.0, "fy": 90.0, "cx": 30.0, "cy": 20.0, "width": 64, "height": 48}
    write_dataset_card(tiny_copy, {"generator": "fsnet-synth", "complete": True, "camera": camera})
    ds = NocsObjectDataset(tiny_copy, "train", points=POINTS)
    assert ds.K.tolist() == [[100.0, 0.0, 30.0], [0.0, 90.0, 20.0], [0.0, 0.0, 1.0]]
