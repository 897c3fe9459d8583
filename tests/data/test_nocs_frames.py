"""NocsFrameDataset, collate_frames and NocsFrameDataModule on the tiny NOCS-layout folder."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fsnet.cli.train import datamodule_config
from fsnet.constants import MASK_BACKGROUND
from fsnet.data.components.image_augment import ImageAugmentConfig
from fsnet.data.components.letterbox import FILL_VALUE, letterbox_affine, warp_image
from fsnet.data.components.nocs_frames import NocsFrameDataset, collate_frames
from fsnet.data.nocs_frame_datamodule import NocsFrameDataModule
from fsnet.formats.nocs import NocsLayout, frame_prefix, write_frame, write_split_list
from fsnet.utils.config import CONFIG_DIR
from nocs_tiny import FRAMES, H, W

SIZE = (64, 96)  # 48 x 64 frames: scale 4/3, 85 x 64 scaled, pad_x = (96 - 85) // 2 = 5, pad_y = 0
S, PAD_X = 4 / 3, 5.0


def label_xyxy(arrays: dict) -> np.ndarray:
    return arrays["label"]["bboxes"][:, [1, 0, 3, 2]].astype(np.float64)


def test_plain_item_shapes_dtypes_boxes_and_image(tiny_nocs):
    root, written = tiny_nocs
    ds = NocsFrameDataset(root, "test", image_size=SIZE)
    assert len(ds) == len(FRAMES["test"]) and ds.frames[0].name == "test/scene_1/0000"
    item = ds[0]
    arrays = written["test/scene_1/0000"]
    assert item["image"].shape == (3, *SIZE) and item["image"].dtype == torch.float32
    assert 0 <= item["image"].min() and item["image"].max() <= 1
    assert item["boxes"].dtype == torch.float32 and item["labels"].dtype == torch.int64
    assert item["frame_index"].dtype == torch.int64 and item["frame_index"].shape == () and item["frame_index"] == 0
    assert item["frame"] == "test/scene_1/0000"
    assert item["affine"].shape == (2, 3) and item["affine"].dtype == torch.float32
    assert item["orig_size"].tolist() == [H, W] and item["orig_size"].dtype == torch.int64
    xyxy = label_xyxy(arrays)
    expected = xyxy * S + np.array([PAD_X, 0.0, PAD_X, 0.0])
    np.testing.assert_allclose(item["boxes"].numpy(), expected, atol=1e-4)
    np.testing.assert_allclose(item["affine"].numpy(), [[S, 0, PAD_X], [0, S, 0]], atol=1e-6)
    np.testing.assert_array_equal(item["gt_boxes"].numpy(), xyxy)
    assert item["gt_boxes"].dtype == torch.float32 and item["gt_labels"].dtype == torch.int64
    np.testing.assert_array_equal(item["labels"].numpy(), arrays["label"]["class_ids"] - 1)
    np.testing.assert_array_equal(item["gt_labels"].numpy(), arrays["label"]["class_ids"] - 1)
    assert set(item["labels"].tolist()) == {3, 4}  # can, laptop
    image = (item["image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(image, warp_image(arrays["color"], letterbox_affine((H, W), SIZE), SIZE))
    assert (image[:, :4] == FILL_VALUE).all() and (image[:, 91:] == FILL_VALUE).all()  # bilinear edges bleed


def test_all_boxes_wh_are_the_letterboxed_sizes(tiny_nocs):
    root, written = tiny_nocs
    ds = NocsFrameDataset(root, "train", image_size=SIZE)
    wh = ds.all_boxes_wh()
    xyxy = np.concatenate([label_xyxy(written[f.name]) for f in ds.frames])
    assert wh.shape == (4, 2) and wh.dtype == np.float32
    np.testing.assert_allclose(wh, (xyxy[:, 2:] - xyxy[:, :2]) * S, atol=1e-4)
    assert ds.original_sizes() == [(H, W), (H, W)]


def test_same_torch_seed_gives_the_same_augmented_item(tiny_nocs):
    root, _ = tiny_nocs
    ds = NocsFrameDataset(root, "train", image_size=SIZE, augment={})
    torch.manual_seed(7)
    a = ds[1]
    torch.manual_seed(7)
    b = ds[1]
    for key in ("image", "boxes", "labels", "affine"):
        assert torch.equal(a[key], b[key]), key
    others = []
    for seed in range(8, 12):
        torch.manual_seed(seed)
        others.append(ds[1]["image"])
    assert any(not torch.equal(a["image"], o) for o in others)
    torch.manual_seed(7)
    c = NocsFrameDataset(root, "train", image_size=SIZE, augment={}, seed=1)[1]
    assert not torch.equal(a["image"], c["image"])  # the dataset seed is mixed in
    assert torch.equal(a["gt_boxes"], ds[1]["gt_boxes"])  # ground truth never augmented


def test_augmented_items_keep_boxes_inside_and_geometry_off_is_the_letterbox(tiny_nocs):
    root, _ = tiny_nocs
    plain = NocsFrameDataset(root, "train", image_size=SIZE)[0]
    off = NocsFrameDataset(root, "train", image_size=SIZE, augment=ImageAugmentConfig.off())[0]
    assert torch.equal(off["boxes"], plain["boxes"]) and torch.equal(off["image"], plain["image"])
    ds = NocsFrameDataset(root, "train", image_size=SIZE, augment={"scale": [0.5, 1.8], "translate": 0.3})
    torch.manual_seed(0)
    for _ in range(10):
        item = ds[0]
        boxes = item["boxes"]
        assert (boxes[:, 0] >= 0).all() and (boxes[:, 2] <= SIZE[1]).all() and (boxes[:, 3] <= SIZE[0]).all()
        assert (boxes[:, 2:] - boxes[:, :2] >= 2.0).all() and boxes.shape[0] == item["labels"].shape[0]
        assert set(item["labels"].tolist()) <= {0, 5}


@pytest.mark.parametrize("mosaic", [0.0, 1.0])
def test_augmented_boxes_follow_the_drawn_objects(tmp_path, mosaic):
    """A frame whose colour image is white exactly inside its boxes: the boxes follow the warped pixels
    (one warped frame, or a 2x2 mosaic of four copies)."""
    h, w = 96, 128
    boxes = np.array([[10, 12, 40, 50], [50, 70, 90, 121]])  # [y1, x1, y2, x2]
    color = np.zeros((h, w, 3), dtype=np.uint8)
    mask = np.full((h, w), MASK_BACKGROUND, dtype=np.uint8)
    for iid, (y1, x1, y2, x2) in enumerate(boxes, start=1):
        color[y1:y2, x1:x2] = 255
        mask[y1:y2, x1:x2] = iid
    label = {"class_ids": np.array([1, 6]), "instance_ids": np.array([1, 2]), "bboxes": boxes,
             "scales": np.ones(2, dtype=np.float32), "rotations": np.stack([np.eye(3)] * 2).astype(np.float32),
             "translations": np.array([[0, 0, 1], [0.1, 0, 1]], dtype=np.float32), "model_list": ["a", "b"]}
    root = tmp_path / "NOCS"
    write_frame(frame_prefix(root, "train", 1, 0), color, np.full((h, w), 1000, dtype=np.uint16), mask, None,
                [(1, 1, "a"), (2, 6, "b")], label)
    write_split_list(root, "train", ["train/scene_1/0000"])
    cfg = {"hsv_h": 0.0, "hsv_s": 0.0, "hsv_v": 0.0, "flip": 0.5, "scale": [0.7, 1.3], "translate": 0.05,
           "min_area_frac": 0.99, "mosaic": mosaic}
    ds = NocsFrameDataset(NocsLayout(root), "train", image_size=(64, 96), augment=cfg)
    torch.manual_seed(0)
    checked, most = 0, 0
    for _ in range(8):
        item = ds[0]
        most = max(most, len(item["boxes"]))
        image = item["image"][0].numpy()
        for box, cls in zip(item["boxes"].numpy(), item["labels"].tolist(), strict=True):
            x1, y1, x2, y2 = box
            inner = image[int(np.ceil(y1)) + 1:int(y2) - 1, int(np.ceil(x1)) + 1:int(x2) - 1]
            assert inner.size and (inner > 0.9).all(), (box, cls)  # white inside
            ring = np.concatenate([image[max(int(y1) - 2, 0):max(int(y1) - 1, 0), int(x1):int(x2)].ravel(),
                                   image[int(y2) + 1:int(y2) + 2, int(x1):int(x2)].ravel()])
            assert (ring < 0.5).all(), (box, cls)  # dark (or border) just outside
            checked += 1
    assert checked >= 8
    assert (most > 2) == bool(mosaic)  # a mosaic of four copies holds more boxes than the frame has


def test_collate_layout(tiny_nocs):
    root, _ = tiny_nocs
    ds = NocsFrameDataset(root, "train", image_size=SIZE)
    samples = [ds[1], ds[0]]
    batch = collate_frames(samples)
    assert batch["images"].shape == (2, 3, *SIZE)
    assert batch["targets"].shape == (4, 6) and batch["targets"].dtype == torch.float32
    assert batch["targets"][:, 0].tolist() == [0, 0, 1, 1]
    for b, s in enumerate(samples):
        rows = batch["targets"][batch["targets"][:, 0] == b]
        assert torch.equal(rows[:, 1].long(), s["labels"]) and torch.equal(rows[:, 2:], s["boxes"])
    assert batch["frame_index"].tolist() == [1, 0] and batch["frame"] == [ds.frames[1].name, ds.frames[0].name]
    assert batch["affine"].shape == (2, 2, 3) and batch["orig_size"].shape == (2, 2)
    assert len(batch["gt_boxes"]) == 2 and torch.equal(batch["gt_labels"][0], samples[0]["gt_labels"])
    empty = dict(samples[0], boxes=torch.zeros(0, 4), labels=torch.zeros(0, dtype=torch.int64))
    assert collate_frames([empty, samples[1]])["targets"][:, 0].tolist() == [1, 1]


def test_bad_dataset_arguments(tiny_nocs):
    root, _ = tiny_nocs
    for bad in ((480, 630), (0, 64), (64,), (64.0, 96.0)):
        with pytest.raises(ValueError, match="image_size: expected"):
            NocsFrameDataset(root, "test", image_size=bad)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['cutout'\]"):
        NocsFrameDataset(root, "test", image_size=SIZE, augment={"cutout": 1.0})


# ----------------------------------------------------------------------------------------- datamodule


def test_datamodule_setup_and_one_batch_of_each_loader(tiny_nocs):
    root, _ = tiny_nocs
    dm = NocsFrameDataModule(root, image_size=[64, 96], batch_size=2, num_workers=0, val_split="test",
                             val_frames=1)
    dm.setup()
    assert isinstance(dm.layout, NocsLayout) and dm.image_size == (64, 96)
    assert len(dm.train_set) == 2 and dm.train_set.augment == ImageAugmentConfig()
    assert dm.val_set.augment is None and dm.test_set.augment is None
    assert [f.name for f in dm.val_set.frames] == ["test/scene_1/0000"]
    for loader, b in ((dm.train_dataloader(), 2), (dm.val_dataloader(), 1), (dm.test_dataloader(), 1),
                      (dm.predict_dataloader(), 1)):
        batch = next(iter(loader))
        assert batch["images"].shape == (b, 3, 64, 96) and batch["targets"].shape[1] == 6
        assert batch["targets"][:, 0].max() < b
    assert not dm.train_dataloader().drop_last
    order = [next(iter(dm.train_dataloader()))["frame"] for _ in range(2)]
    assert order[0] == order[1]  # the training order comes from `seed`


def test_datamodule_splits_fraction_and_no_augment(tiny_nocs):
    root, _ = tiny_nocs
    dm = NocsFrameDataModule(root, image_size=(64, 96), num_workers=0, val_split="train", val_frames=1,
                             augment=None)
    dm.setup("fit")
    assert [f.name for f in dm.val_set.frames] == ["train/scene_1/0000"]
    assert [f.name for f in dm.train_set.frames] == ["train/scene_2/0000"]  # held out of training
    assert dm.train_set.augment is None and dm.test_set is None
    half = NocsFrameDataModule(root, image_size=(64, 96), num_workers=0, train_fraction=0.5, subset_seed=3,
                               val_frames=1)
    half.setup("fit")
    assert len(half.train_set) == 1
    with pytest.raises(ValueError, match="val_split"):
        NocsFrameDataModule(root, val_split="val")
    with pytest.raises(ValueError, match="image_size"):
        NocsFrameDataModule(root, image_size=(100, 96))
    with pytest.raises(ValueError, match="batch_size"):
        NocsFrameDataModule(root, batch_size=0)


def test_missing_root_raises_naming_it(tmp_path):
    missing = tmp_path / "nowhere"
    dm = NocsFrameDataModule(missing, num_workers=0)
    with pytest.raises(FileNotFoundError, match=f"data root {missing}"):
        dm.setup()
    missing.mkdir()
    with pytest.raises(FileNotFoundError, match="Real"):
        NocsFrameDataModule(missing, num_workers=0).setup("fit")


def test_hparams_are_plain_and_load_with_weights_only(tiny_nocs, tmp_path):
    root, _ = tiny_nocs
    dm = NocsFrameDataModule(root, image_size=OmegaConf.create([64, 96]),
                             augment=OmegaConf.create({"scale": [0.5, 1.5]}))
    assert dm.augment_cfg.scale == (0.5, 1.5) and dm.image_size == (64, 96)
    path = tmp_path / "hp.pt"
    torch.save({"datamodule_hyper_parameters": dict(dm.hparams)}, path)
    loaded = torch.load(path, weights_only=True)["datamodule_hyper_parameters"]
    assert loaded["image_size"] == [64, 96] and loaded["root"] == str(root)
    assert loaded["augment"]["scale"] == [0.5, 1.5] and loaded["augment"]["flip"] == 0.5
    assert NocsFrameDataModule(**loaded).augment_cfg == dm.augment_cfg


def test_frames_yaml_lists_every_argument_and_instantiates(tiny_nocs, monkeypatch):
    root, _ = tiny_nocs
    monkeypatch.delenv("FSNET_DATA", raising=False)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name=None, overrides=["+data=frames", "+paths=default"])
        assert cfg.data.root == "data/synthetic"
        params = set(inspect.signature(NocsFrameDataModule.__init__).parameters) - {"self"}
        assert set(cfg.data) - {"_target_", "generate"} == params  # generate: fsnet-train's, not the module's
        assert OmegaConf.to_container(cfg.data.augment) == ImageAugmentConfig().to_dict()
        cfg = compose(config_name=None, overrides=["+data=frames", "+paths=default", f"data.root={root}",
                                                   "data.num_workers=0", "data.image_size=[64,96]",
                                                   "data.val_split=test", "data.val_frames=1"])
        dm = instantiate(datamodule_config(cfg))
    assert isinstance(dm, NocsFrameDataModule) and dm.image_size == (64, 96)
    assert dm.augment_cfg == ImageAugmentConfig()
    dm.setup("validate")
    assert len(dm.val_set) == 1


def test_frame_datamodule_tests_on_a_folder_without_the_train_split(tiny_copy):
    import shutil

    shutil.rmtree(tiny_copy / "Real" / "train")
    (tiny_copy / "Real" / "train_list.txt").unlink()
    dm = NocsFrameDataModule(tiny_copy, image_size=[64, 96], num_workers=0)
    dm.setup("test")
    assert len(dm.test_set) == 1 and dm.train_set is None
