"""The NOCS map encoding (fsnet.formats.nocs.coord)."""

from __future__ import annotations

import numpy as np

from fsnet.formats.nocs import decode_coord, encode_coord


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
