"""Letterbox affine, warping and box maps: hand-computed values, round trips, drawn rectangles."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsnet.data.components.letterbox import (
    FILL_VALUE,
    boxes_to_original,
    boxes_to_original_torch,
    invert_affine,
    letterbox_affine,
    to_homogeneous,
    transform_boxes,
    warp_image,
)


def pixel_box(image: np.ndarray, threshold: int = 127) -> list[int]:
    """xyxy (exclusive ends) of the pixels brighter than ``threshold`` in channel 0."""
    on = image[..., 0] > threshold if image.ndim == 3 else image > threshold
    rows, cols = np.flatnonzero(on.any(axis=1)), np.flatnonzero(on.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]


def rectangle_image(hw=(480, 640), box=(301, 97, 452, 203)) -> np.ndarray:
    x1, y1, x2, y2 = box
    img = np.zeros((*hw, 3), dtype=np.uint8)
    img[y1:y2, x1:x2] = 255
    return img


@pytest.mark.parametrize(("orig", "target", "expected"), [
    ((480, 640), (320, 416), [[0.65, 0, 0], [0, 0.65, 4]]),  # 416 x 312 scaled, 8 rows of padding
    ((48, 64), (480, 640), [[10, 0, 0], [0, 10, 0]]),
    ((100, 50), (64, 64), [[0.64, 0, 16], [0, 0.64, 0]]),  # 32 x 64 scaled, 32 columns of padding
    ((480, 640), (480, 640), [[1, 0, 0], [0, 1, 0]]),
    ((10, 10), (32, 33), [[3.2, 0, 0], [0, 3.2, 0]]),  # 32 x 32 scaled, 1 column: pad floor(0.5) = 0
])
def test_letterbox_affine_hand_computed(orig, target, expected):
    np.testing.assert_allclose(letterbox_affine(orig, target), expected, atol=1e-12)


def test_letterbox_round_trip_maps_boxes_to_themselves():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, [640, 480], size=(50, 2, 2))
    boxes = np.concatenate([xy.min(axis=1), xy.max(axis=1)], axis=1)
    affine = letterbox_affine((480, 640), (320, 416))
    mapped = transform_boxes(boxes, affine)
    assert mapped[:, [0, 2]].max() <= 416 and mapped[:, [1, 3]].min() >= 4 and mapped[:, [1, 3]].max() <= 316
    np.testing.assert_allclose(boxes_to_original(mapped, affine, (480, 640)), boxes, atol=1e-4)
    back = boxes_to_original_torch(torch.tensor(mapped, dtype=torch.float32),
                                   torch.tensor(affine, dtype=torch.float32), torch.tensor([480, 640]))
    assert back.dtype == torch.float32
    np.testing.assert_allclose(back.numpy(), boxes, atol=1e-4)


def test_boxes_to_original_clips_to_the_image():
    affine = letterbox_affine((480, 640), (320, 416))  # rows 0..4 and 316..320 are padding
    boxes = np.array([[-10.0, 0.0, 100.0, 50.0], [200.0, 300.0, 430.0, 320.0]])
    expected = np.array([[0.0, 0.0, 100 / 0.65, 46 / 0.65], [200 / 0.65, 296 / 0.65, 640.0, 480.0]])
    np.testing.assert_allclose(boxes_to_original(boxes, affine, (480, 640)), expected, atol=1e-9)
    got = boxes_to_original_torch(torch.tensor(boxes), torch.tensor(affine), (480, 640))
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-9)
    assert boxes_to_original_torch(torch.zeros(0, 4), torch.tensor(affine), (480, 640)).shape == (0, 4)


def test_transform_boxes_of_a_flip_and_invert_affine():
    flip = np.array([[-1.0, 0.0, 416.0], [0.0, 2.0, 3.0]])
    boxes = np.array([[10.0, 20.0, 30.0, 40.0]])
    np.testing.assert_allclose(transform_boxes(boxes, flip), [[386.0, 43.0, 406.0, 83.0]])
    ident = to_homogeneous(invert_affine(flip)) @ to_homogeneous(flip)
    np.testing.assert_allclose(ident, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="not invertible"):
        invert_affine(np.zeros((2, 3)))


def test_warp_uses_continuous_pixel_coordinates():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    np.testing.assert_array_equal(warp_image(img, np.array([[1.0, 0, 0], [0, 1.0, 0]]), (20, 30)), img)
    # A mirror x' = W - x maps pixel column j to W - 1 - j exactly (a pixel-centre mix-up is 1 px off).
    np.testing.assert_array_equal(warp_image(img, np.array([[-1.0, 0, 30], [0, 1.0, 0]]), (20, 30)),
                                  img[:, ::-1])
    shifted = warp_image(img, np.array([[1.0, 0, 3], [0, 1.0, -2]]), (20, 30))
    np.testing.assert_array_equal(shifted[:18, 3:], img[2:, :27])
    assert (shifted[:, :3] == FILL_VALUE).all() and (shifted[18:] == FILL_VALUE).all()
    # Upscaling by 2: output column k samples source x = k / 2 - 0.25 (pixel-centre indices).
    row = rng.integers(0, 256, size=30).astype(np.float64)
    up = warp_image(np.tile(row, (20, 1)).astype(np.uint8), np.array([[2.0, 0, 0], [0, 2.0, 0]]), (40, 60))
    assert up.shape == (40, 60) and up.dtype == np.uint8
    np.testing.assert_allclose(up[5, 1:-1:2], 0.75 * row[:-1] + 0.25 * row[1:], atol=1.01)
    np.testing.assert_allclose(up[5, 2::2], 0.25 * row[:-1] + 0.75 * row[1:], atol=1.01)


def test_drawn_rectangle_follows_letterbox_and_flip():
    box = np.array([[301.0, 97.0, 452.0, 203.0]])
    img = rectangle_image(box=tuple(int(v) for v in box[0]))
    letter = letterbox_affine((480, 640), (320, 416))
    flip = np.array([[-1.0, 0.0, 416.0], [0.0, 1.0, 0.0]])
    for affine in (letter, (to_homogeneous(flip) @ to_homogeneous(letter))[:2]):
        warped = warp_image(img, affine, (320, 416), fill=0)
        assert warped.shape == (320, 416, 3)
        np.testing.assert_allclose(pixel_box(warped), transform_boxes(box, affine)[0], atol=1.5)
    flipped = warp_image(img, (to_homogeneous(flip) @ to_homogeneous(letter))[:2], (320, 416), fill=0)
    np.testing.assert_array_equal(flipped, warp_image(img, letter, (320, 416), fill=0)[:, ::-1])


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"orig_hw: expected \(H, W\)"):
        letterbox_affine((0, 10), (32, 32))
    with pytest.raises(ValueError, match="target_hw"):
        letterbox_affine((10, 10), (32,))
    with pytest.raises(ValueError, match=r"affine: expected a finite \(2, 3\)"):
        transform_boxes(np.zeros((1, 4)), np.eye(3))
    with pytest.raises(ValueError, match=r"boxes: expected an \(N, 4\)"):
        transform_boxes(np.zeros((4,)), np.eye(2, 3))
    with pytest.raises(ValueError, match="boxes: expected an"):
        boxes_to_original_torch(torch.zeros(3), torch.eye(2, 3), (10, 10))
