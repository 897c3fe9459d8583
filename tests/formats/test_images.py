"""The generic image codecs (fsnet.formats.images)."""

from __future__ import annotations

import cv2
import numpy as np

from fsnet.formats.images import decode_depth, decode_mask, load_png


def test_camera_style_depth_and_three_channel_mask(tmp_path):
    depth = np.array([[0, 255, 256, 65535], [1000, 4097, 300, 12345]], dtype=np.uint16)
    enc = np.zeros((2, 4, 3), np.uint8)
    enc[..., 1], enc[..., 2] = depth >> 8, depth & 255  # depth = ch1 * 256 + ch2 (cv2 channel order)
    mask = np.array([[255, 1, 2, 255], [3, 3, 255, 1]], np.uint8)
    mask3 = np.stack([np.zeros_like(mask), np.full_like(mask, 7), mask], axis=2)
    cv2.imwrite(str(tmp_path / "depth.png"), enc)
    cv2.imwrite(str(tmp_path / "mask.png"), mask3)
    np.testing.assert_array_equal(load_png(tmp_path / "depth.png", decode_depth), depth)
    np.testing.assert_array_equal(load_png(tmp_path / "mask.png", decode_mask), mask)
