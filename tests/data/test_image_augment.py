"""Detector image augmentation: config, random affine (flip, zoom, shift), HSV jitter, box clipping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fsnet.data.components.image_augment import (
    ImageAugmentConfig,
    box_areas,
    clip_boxes,
    hsv_jitter,
    random_affine,
)
from fsnet.data.components.letterbox import letterbox_affine, transform_boxes, warp_image

GEOMETRY_OFF = {"flip": 0.0, "scale": (1.0, 1.0), "translate": 0.0}


def pixel_box(image: np.ndarray) -> list[int]:
    on = image[..., 0] > 127
    rows, cols = np.flatnonzero(on.any(axis=1)), np.flatnonzero(on.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]


def test_config_from_mapping_defaults_conversion_and_errors():
    cfg = ImageAugmentConfig.from_mapping({"scale": [0.5, 1.5], "flip": 1})
    assert cfg.scale == (0.5, 1.5) and cfg.flip == 1.0 and cfg.hsv_s == 0.7 and cfg.min_box_px == 2.0
    assert ImageAugmentConfig.from_mapping(None) == ImageAugmentConfig()
    assert ImageAugmentConfig.from_mapping(cfg) is cfg
    assert cfg.to_dict()["scale"] == [0.5, 1.5]
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['flipud'\]"):
        ImageAugmentConfig.from_mapping({"flipud": 0.5, "flip": 0.5})
    with pytest.raises(ValueError, match=r"flip: expected a number in \[0, 1\]"):
        ImageAugmentConfig(flip=1.5)
    with pytest.raises(ValueError, match="scale: expected"):
        ImageAugmentConfig(scale=(1.2, 0.8))
    with pytest.raises(ValueError, match="translate"):
        ImageAugmentConfig(translate=1.0)
    with pytest.raises(ValueError, match="hsv_v: expected a finite number"):
        ImageAugmentConfig(hsv_v="0.4")


def test_random_affine_without_geometry_is_the_letterbox():
    cfg = ImageAugmentConfig(**GEOMETRY_OFF)
    rng = np.random.default_rng(0)
    for _ in range(5):
        np.testing.assert_allclose(random_affine((480, 640), (320, 416), cfg, rng),
                                   letterbox_affine((480, 640), (320, 416)), atol=1e-12)


def test_flip_probability_zero_and_one():
    boxes = np.array([[10.0, 20.0, 100.0, 200.0]])
    letter = transform_boxes(boxes, letterbox_affine((480, 640), (320, 416)))
    mirrored = letter.copy()
    mirrored[:, [0, 2]] = 416 - letter[:, [2, 0]]
    rng = np.random.default_rng(1)
    for flip, expected in ((0.0, letter), (1.0, mirrored)):
        cfg = ImageAugmentConfig(**{**GEOMETRY_OFF, "flip": flip})
        for _ in range(10):
            affine = random_affine((480, 640), (320, 416), cfg, rng)
            np.testing.assert_allclose(transform_boxes(boxes, affine), expected, atol=1e-9)
    half = ImageAugmentConfig(**{**GEOMETRY_OFF, "flip": 0.5})
    signs = [np.sign(random_affine((480, 640), (320, 416), half, rng)[0, 0]) for _ in range(200)]
    assert 60 < signs.count(-1.0) < 140


def test_zoom_about_the_centre_and_translation_bounds():
    zoom = ImageAugmentConfig(flip=0.0, scale=(2.0, 2.0), translate=0.0)
    affine = random_affine((480, 640), (320, 416), zoom, np.random.default_rng(0))
    # letterbox x' = 0.65 x, y' = 0.65 y + 4; zoom 2 about (208, 160): x'' = 2 x' - 208, y'' = 2 y' - 160
    np.testing.assert_allclose(affine, [[1.3, 0, -208], [0, 1.3, -152]], atol=1e-12)
    shift = ImageAugmentConfig(flip=0.0, scale=(1.0, 1.0), translate=0.1)
    rng = np.random.default_rng(0)
    base = letterbox_affine((480, 640), (320, 416))[:, 2]
    moves = np.array([random_affine((480, 640), (320, 416), shift, rng)[:, 2] - base for _ in range(300)])
    assert (np.abs(moves) <= [41.6, 32.0]).all() and (np.abs(moves).max(axis=0) > [35.0, 27.0]).all()


@pytest.mark.parametrize("seed", range(6))
def test_drawn_rectangle_follows_the_random_affine(seed):
    box = np.array([[301.0, 97.0, 452.0, 203.0]])
    img = np.zeros((480, 640, 3), dtype=np.uint8)
    img[97:203, 301:452] = 255
    cfg = ImageAugmentConfig(flip=0.5, scale=(0.6, 1.4), translate=0.1)
    affine = random_affine((480, 640), (320, 416), cfg, np.random.default_rng(seed))
    warped = warp_image(img, affine, (320, 416), fill=0)
    expected = transform_boxes(box, affine)[0]
    assert expected.min() > 0 and expected[2] < 416 and expected[3] < 320  # stays inside for these seeds
    np.testing.assert_allclose(pixel_box(warped), expected, atol=1.5)


def test_hsv_jitter_with_zero_gains_is_the_identity():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    out = hsv_jitter(img, ImageAugmentConfig(hsv_h=0.0, hsv_s=0.0, hsv_v=0.0), rng)
    assert out.shape == img.shape and out.dtype == np.uint8 and out is not img
    np.testing.assert_array_equal(out, img)
    jittered = hsv_jitter(img, ImageAugmentConfig(), rng)
    assert jittered.shape == img.shape and jittered.dtype == np.uint8 and not np.array_equal(jittered, img)
    with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) uint8 RGB array"):
        hsv_jitter(img.astype(np.float32), ImageAugmentConfig(), rng)


def test_hsv_value_gain_scales_grey_and_hue_shift_rotates_hue():
    grey = np.full((4, 5, 3), 100, dtype=np.uint8)
    cfg_v = ImageAugmentConfig(hsv_h=0.0, hsv_s=0.0, hsv_v=0.4)
    seen = set()
    for seed in range(20):
        u = np.random.default_rng(seed).uniform(-1, 1, size=3)  # the documented draws: hue, sat, value
        out = hsv_jitter(grey, cfg_v, np.random.default_rng(seed))
        assert (out == out[0, 0, 0]).all()  # still one grey
        assert abs(int(out[0, 0, 0]) - 100 * (1 + 0.4 * u[2])) <= 1
        seen.add(int(out[0, 0, 0]))
    assert min(seen) < 80 and max(seen) > 120
    red = np.zeros((3, 3, 3), dtype=np.uint8)
    red[..., 0] = 255
    cfg_h = ImageAugmentConfig(hsv_h=0.2, hsv_s=0.0, hsv_v=0.0)
    u = np.random.default_rng(5).uniform(-1, 1, size=3)
    out = hsv_jitter(red, cfg_h, np.random.default_rng(5))
    hue = cv2.cvtColor(out, cv2.COLOR_RGB2HSV)[..., 0].astype(int)
    expected = round(u[0] * 0.2 * 180) % 180
    assert (np.minimum(np.abs(hue - expected), 180 - np.abs(hue - expected)) <= 1).all()
    assert out.max() == 255 and out.min() == 0  # saturation and value kept


def test_clip_boxes_clips_and_drops_by_the_area_rule():
    cfg = ImageAugmentConfig(min_area_frac=0.25, min_box_px=2.0)
    boxes = np.array([
        [10.0, 10.0, 50.0, 30.0],      # inside: unchanged
        [-20.0, 0.0, 20.0, 10.0],      # half outside: clipped to [0, 0, 20, 10], kept
        [-90.0, 40.0, 10.0, 60.0],     # 10 % inside: dropped
        [120.0, 10.0, 150.0, 20.0],    # fully outside: dropped
        [60.0, 5.0, 61.5, 40.0],       # inside but 1.5 px wide: dropped
        [90.0, 54.0, 110.0, 74.0],     # a quarter inside (corner): kept, [90, 54, 100, 64]
    ])
    labels = np.array([0, 1, 2, 3, 4, 5])
    kept, kept_labels = clip_boxes(boxes, labels, (64, 100), cfg)
    np.testing.assert_array_equal(kept_labels, [0, 1, 5])
    np.testing.assert_allclose(kept, [[10, 10, 50, 30], [0, 0, 20, 10], [90, 54, 100, 64]])
    # original_areas other than the unclipped ones: the rule compares against them
    _, strict = clip_boxes(boxes[:2], labels[:2], (64, 100), cfg, original_areas=np.array([800.0, 1000.0]))
    np.testing.assert_array_equal(strict, [0])
    empty, empty_labels = clip_boxes(np.zeros((0, 4)), np.zeros(0, dtype=np.int64), (64, 100), cfg)
    assert empty.shape == (0, 4) and empty_labels.shape == (0,)
    np.testing.assert_allclose(box_areas(boxes[:2]), [800.0, 400.0])
    with pytest.raises(ValueError, match=r"labels: expected shape \(6,\)"):
        clip_boxes(boxes, labels[:3], (64, 100), cfg)
