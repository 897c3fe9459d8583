"""LinemodDataModule on the tiny hand-written BOP folder: classes from models_info, samples whose targets are
the files' ground truth (metres), held-out training scenes, test items = the targets file's instances, and
detections on BOP image names."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bop_tiny import SCENES, SIZES_MM
from fsnet.data.components.bop_frames import BopFrameDataset
from fsnet.data.linemod_datamodule import LinemodDataModule
from fsnet.data.linemod_frame_datamodule import LinemodFrameDataModule
from fsnet.formats.detections import Detection, save_detections


def module(root, **kwargs):
    kwargs = {"num_workers": 0, "batch_size": 2, "val_frames": 1, "drop_last": False,
              "train_points": {"n_points": 64, "min_object_points": 5}, "test_points": {"n_points": 64},
              **kwargs}
    return LinemodDataModule(root, **kwargs)


def test_classes_splits_and_evaluation_models(tiny_bop):
    dm = module(tiny_bop[0])
    assert dm.classes.names == ("obj_000001", "obj_000010") and dm.evaluation == "add"
    frames = dm.split_frames()
    assert [im.name for im in frames["val"]] == ["train/000001/000000", "train/000001/000001"]  # a whole scene
    assert [im.name for im in frames["train"]] == ["train/000002/000000", "train/000003/000000",
                                                   "train/000003/000001"]
    assert [im.name for im in frames["test"]] == ["test/000001/000000", "test/000001/000003", "test/000002/000005"]
    models = dm.evaluation_models()
    assert models["names"] == ["obj_000001", "obj_000010"] and models["symmetric"] == [False, True]
    np.testing.assert_allclose(np.ptp(models["model_points"][0], axis=0), np.array(SIZES_MM[1]) / 1000)
    assert models["diameters"][0] == pytest.approx(np.linalg.norm(SIZES_MM[1]) / 1000)
    assert LinemodDataModule(tiny_bop[0], objects=[10]).classes.ids == (10,)


def test_model_surfaces_are_points_on_each_models_faces_in_metres(tiny_bop_copy):
    from fsnet.formats.bop.ply import write_ply

    dm = module(tiny_bop_copy)
    surfaces = dm.model_surfaces(300)
    assert [s.shape for s in surfaces] == [(300, 3), (300, 3)] and surfaces[0].dtype == np.float32
    for obj_id, points in zip(dm.classes.ids, surfaces, strict=True):
        half = np.array(SIZES_MM[obj_id]) / 2000
        assert np.all(np.abs(points) <= half + 1e-6)
        np.testing.assert_allclose(np.max(np.abs(points) / half, axis=1), 1.0, atol=1e-5)  # on a face
    np.testing.assert_array_equal(dm.model_surfaces(300)[1], surfaces[1])  # the same draw every time
    write_ply(tiny_bop_copy / "models" / "obj_000010.ply", surfaces[1] * 1000, np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match=r"obj_000010.ply: the model has no faces"):
        module(tiny_bop_copy).model_surfaces(300)


def test_samples_carry_the_files_ground_truth_in_metres(tiny_bop):
    root, written = tiny_bop
    dm = module(root)
    dm.setup("fit")
    val = dm.val_set
    assert len(val) == 3
    for k in range(len(val)):
        sample = val[k]
        image = val.frames[int(sample["frame_index"])]
        obj, R, t = SCENES["train"][image.scene.scene_id][image.im_id][int(sample["instance_id"])]
        assert int(sample["category"]) == dm.classes.index_of(obj)
        np.testing.assert_allclose(sample["R"].numpy(), R, atol=1e-7)
        np.testing.assert_allclose(sample["T"].numpy(), np.asarray(t) / 1000, rtol=1e-6)
        np.testing.assert_allclose(sample["size"].numpy(), np.asarray(SIZES_MM[obj]) / 1000, rtol=1e-6)
        assert torch.equal(sample["size"], sample["mean_size"]) and not bool(sample["symmetric"])
        # labels: the points of the instance's visible mask; object points lie at the box's front face
        mask = written["images"][("train", image.scene.scene_id, image.im_id)]["masks"][int(sample["instance_id"])]
        assert mask.any() and int(sample["labels"].sum()) == 64  # the cut holds only object points here
        z = sample["points"][sample["labels"] == 1, 2].numpy()
        front = (t[2] - 0.5 * SIZES_MM[obj][2]) / 1000
        np.testing.assert_allclose(z, front, atol=1e-3)
    batches = list(dm.train_dataloader())
    assert sum(len(b["frame"]) for b in batches) == 5 and batches[0]["points"].shape[1:] == (64, 3)


def test_test_items_are_the_targets(tiny_bop, tiny_bop_copy):
    dm = module(tiny_bop[0])
    dm.setup("test")
    targets = dm.test_set.targets()
    assert len(dm.test_set) == 4 and targets["frame_index"].tolist() == [0, 0, 1, 2]
    assert targets["category"].tolist() == [0, 1, 1, 0]
    (tiny_bop_copy / "test_targets_bop19.json").write_text(json.dumps(
        [{"scene_id": 1, "im_id": 3, "obj_id": 10, "inst_count": 1}]))
    dm = module(tiny_bop_copy)
    dm.setup("test")
    assert [im.name for im in dm.test_set.frames] == ["test/000001/000003"] and len(dm.test_set) == 1
    dm = module(tiny_bop_copy, test_targets=None)  # every visible test instance
    dm.setup("test")
    assert len(dm.test_set) == 4


def test_detections_name_bop_images_and_object_ids(tiny_bop, tmp_path):
    root, _ = tiny_bop
    dm = module(root)
    dm.setup("test")
    truth = dm.test_set[0]
    box = tuple(int(v) for v in truth["box"])
    path = save_detections(tmp_path / "d.json", [Detection("test/000001/000000", box, 1, 0.8),
                                                 Detection("test/000001/000000", box, 10, 0.3)])
    dm = module(root, test_boxes="detections", detections=str(path))
    dm.setup("test")
    first, second = dm.test_set[0], dm.test_set[1]
    assert int(first["instance_id"]) == 0 and float(first["score"]) == pytest.approx(0.8)
    assert int(second["instance_id"]) == -1  # object 10's instance is elsewhere: no targets
    save_detections(path, [Detection("test/000001/000000", box, 7)])
    dm = module(root, test_boxes="detections", detections=str(path))
    with pytest.raises(ValueError, match=r"class_id: expected one of \[1, 10\], got 7"):
        dm.setup("test")


def test_frame_datamodule_gives_the_visible_boxes_of_the_classes(tiny_bop):
    dm = LinemodFrameDataModule(tiny_bop[0], image_size=(64, 96), num_workers=0, batch_size=2, val_frames=1)
    dm.setup()
    assert isinstance(dm.test_set, BopFrameDataset) and dm.classes.ids == (1, 10)
    assert [len(b) for b in dm.test_set.frame_boxes] == [2, 1, 1]
    assert dm.test_set.frame_labels[0].tolist() == [0, 1]
    item = dm.test_set[0]
    assert item["image"].shape == (3, 64, 96) and item["frame"] == "test/000001/000000"
    image = dm.test_set.frames[0]
    y1, x1, y2, x2 = image.gts[0].box
    assert item["gt_boxes"][0].tolist() == [x1, y1, x2, y2]
    assert next(iter(dm.train_dataloader()))["images"].shape[1:] == (3, 64, 96)


def test_a_bop_folder_with_only_the_test_split_serves_the_test_stage(tiny_bop_copy):
    import shutil

    shutil.rmtree(tiny_bop_copy / "train")
    dm = module(tiny_bop_copy)
    dm.setup("test")
    assert len(dm.test_set) > 0 and dm.test_set[0] is not None
    with pytest.raises((FileNotFoundError, ValueError), match="train"):
        module(tiny_bop_copy).setup("fit")



def test_a_test_sample_is_drawn_from_the_evaluation_generator_of_its_image_and_slot(tiny_bop):
    """The generator PoseEstimator draws from too: fsnet-eval gets the test DataModule's samples."""
    from fsnet.data.components.object_items import evaluation_generator, object_item

    def sample_of_last_image(seed):
        dm = module(tiny_bop[0], seed=seed)
        dm.setup("test")
        test = dm.test_set
        last = len(test.frames) - 1
        (item,) = test.items_of_frame(last)
        depth, mask = test.frame_images(last)
        K, depth_scale = test.frame_camera(last)
        own = object_item(depth, mask, K, test.object_query(int(item)), test.cfg, last,
                          generator=evaluation_generator(seed, last, 0), depth_scale=depth_scale, classes=test.classes)
        return test[int(item)], own

    sample, own = sample_of_last_image(3)
    assert torch.equal(sample["points"], own["points"]) and int(sample["frame_index"]) == 2
    assert int(sample["instance_id"]) == int(own["instance_id"]) == 0
    assert not torch.equal(sample["points"], sample_of_last_image(4)[0]["points"])  # the seed matters
