"""PNG files and the generic colour, depth and mask codecs (dataset-agnostic).

The decoders take images exactly as ``cv2.imdecode(..., cv2.IMREAD_UNCHANGED)`` returns them (BGR channel
order, stored bit depth) and return arrays in the project's conventions: RGB colour, uint16 depth in the
dataset's depth unit, uint8 instance ids.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

PNG_COMPRESSION = 3
"""zlib level of every PNG the project writes; fixed so that writes are deterministic byte for byte."""


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an image in cv2 channel order (uint8 or uint16, 1, 3 or 4 channels)."""
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:  # pragma: no cover - cv2 only fails here for unsupported dtypes, which callers exclude
        raise ValueError(f"cv2 could not encode a {image.dtype} {image.shape} image as PNG")
    return buf.tobytes()


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG unchanged (bit depth and channels as stored, cv2 channel order); errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file missing")
    data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    raw = None
    if data.size:
        try:
            raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        except cv2.error:
            raw = None
    if raw is None:
        raise ValueError(f"{path}: not a readable image")
    return raw


def load_png(path: str | Path, decode: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """:func:`read_png` then ``decode`` (e.g. :func:`decode_depth`); a decoding error names the file."""
    raw = read_png(path)
    try:
        return decode(raw)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def decode_color(raw: np.ndarray) -> np.ndarray:
    """(H, W, 3|4) uint8 BGR(A) or (H, W) grey, as cv2 reads them, -> (H, W, 3) uint8 RGB."""
    if raw.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit colour image, got dtype {raw.dtype}")
    if raw.ndim == 2:
        return np.repeat(raw[..., None], 3, axis=2)
    if raw.ndim == 3 and raw.shape[2] in (3, 4):
        return np.ascontiguousarray(raw[..., 2::-1])
    raise ValueError(f"expected a 3-channel colour image, got shape {raw.shape}")


def decode_depth(raw: np.ndarray) -> np.ndarray:
    """Depth image as cv2 reads it -> (H, W) uint16 (millimetres for NOCS).

    Accepts single-channel uint16 and the 3-channel 8-bit encoding ``depth = ch1 * 256 + ch2`` (cv2 channel
    order) of the NOCS CAMERA renders.
    """
    if raw.ndim == 2 and raw.dtype == np.uint16:
        return raw
    if raw.ndim == 3 and raw.shape[2] in (3, 4) and raw.dtype == np.uint8:
        return (raw[..., 1].astype(np.uint16) << 8) | raw[..., 2].astype(np.uint16)
    raise ValueError(f"expected uint16 single-channel depth (or 3-channel 8-bit CAMERA encoding), "
                     f"got {raw.dtype} {raw.shape}")


def decode_mask(raw: np.ndarray) -> np.ndarray:
    """Instance mask as cv2 reads it -> (H, W) uint8 ids; 3-channel masks use channel 2 (red)."""
    if raw.dtype != np.uint8:
        raise ValueError(f"expected a uint8 instance mask, got dtype {raw.dtype}")
    if raw.ndim == 2:
        return raw
    if raw.ndim == 3 and raw.shape[2] in (3, 4):
        return np.ascontiguousarray(raw[..., 2])
    raise ValueError(f"expected a single-channel instance mask, got shape {raw.shape}")
