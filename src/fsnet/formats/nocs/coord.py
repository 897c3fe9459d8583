"""The NOCS map (``NNNN_coord.png``): model coordinates as an 8-bit BGR image, z flipped.

A pixel stores ``c = p + 0.5`` of the model coordinates ``p`` in [-0.5, 0.5] (normalised model frame) with
``c_z`` replaced by ``1 - c_z`` (the NOCS convention), as ``round(255 c)`` in BGR channel order. Background
is black, which decodes to (-0.5, -0.5, 0.5).
"""

from __future__ import annotations

import numpy as np


def encode_coord(coord_model: np.ndarray) -> np.ndarray:
    """Encode model coordinates as the 8-bit BGR NOCS map NOCS writes.

    ``c = p + 0.5``, then ``c_z = 1 - c_z`` (the NOCS convention), then RGB -> BGR and ``round(255 c)``.
    Non-finite values (background) become 0, the black of NOCS maps.

    Args:
        coord_model: (H, W, 3) float model coordinates p in [-0.5, 0.5] (normalised model frame);
            values outside are clipped.

    Returns:
        (H, W, 3) uint8 BGR image ready for ``cv2.imencode``.
    """
    coord_model = np.asarray(coord_model)
    if coord_model.ndim != 3 or coord_model.shape[2] != 3 or coord_model.dtype.kind != "f":
        raise ValueError(f"coord_model: expected a (H, W, 3) float array, got {coord_model.dtype} "
                         f"{coord_model.shape}")
    c = coord_model.astype(np.float32)  # a copy, worked on in place (this runs once per written frame)
    # (-0.5, -0.5, 0.5) encodes to black, the NOCS background
    c[~np.isfinite(c).all(axis=2)] = (-0.5, -0.5, 0.5)
    c += np.float32(0.5)
    c[..., 2] = np.float32(1.0) - c[..., 2]
    np.clip(c, 0.0, 1.0, out=c)
    c *= np.float32(255.0)
    np.rint(c, out=c)
    return np.ascontiguousarray(c[..., ::-1].astype(np.uint8))


def decode_coord(coord_bgr: np.ndarray) -> np.ndarray:
    """Decode an 8-bit BGR NOCS map (as cv2 reads it) into model coordinates.

    Args:
        coord_bgr: (H, W, 3) or (H, W, 4) uint8, cv2 channel order.

    Returns:
        (H, W, 3) float32 model coordinates ``p = c - 0.5`` in [-0.5, 0.5]. Background pixels (black)
        decode to (-0.5, -0.5, 0.5); select object pixels with the mask.
    """
    coord_bgr = np.asarray(coord_bgr)
    if coord_bgr.ndim != 3 or coord_bgr.shape[2] not in (3, 4) or coord_bgr.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit 3-channel NOCS map, got {coord_bgr.dtype} {coord_bgr.shape}")
    c = coord_bgr[..., 2::-1].astype(np.float32) / np.float32(255.0)
    c[..., 2] = 1.0 - c[..., 2]
    return c - np.float32(0.5)
