"""Image-level training augmentation of the 2D detector: one random affine warp, HSV jitter, box clipping.

The geometric part is a single affine (see :mod:`fsnet.data.components.letterbox` for the coordinate
convention): the letterbox of the original frame into the input size, then a horizontal flip about the
input centre (probability ``flip``), a zoom by ``z ~ U(scale)`` about the input centre and a translation by
``U(-translate, translate)`` times the input width / height. The image is resampled once and the boxes go
through the same map; boxes then are clipped to the input and dropped when less than ``min_area_frac`` of
their (mapped) area stays inside or a side gets shorter than ``min_box_px``. With probability ``mosaic`` an
item is instead a 2x2 mosaic of four frames (:func:`mosaic_affines`), at the letterbox scale (zoomed by
``scale``), their corners meeting at a random point of the input. Colour: YOLOv5's HSV jitter
through lookup tables (hue shifted by ``U(-hsv_h, hsv_h)`` of the hue circle, saturation and value
multiplied by ``U(1 - g, 1 + g)``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import cv2
import numpy as np

from fsnet.data.components.letterbox import check_hw, letterbox_affine, to_homogeneous


@dataclass(frozen=True)
class ImageAugmentConfig:
    """Ranges of the detector's training augmentation (each one off at its neutral value).

    Attributes:
        hsv_h: hue shift, fraction of the hue circle: ``dh ~ U(-hsv_h, hsv_h)`` (0: off), in [0, 0.5].
        hsv_s: saturation gain: factor ``U(1 - hsv_s, 1 + hsv_s)`` (0: off), in [0, 1].
        hsv_v: value gain: factor ``U(1 - hsv_v, 1 + hsv_v)`` (0: off), in [0, 1].
        flip: probability of a horizontal flip, in [0, 1].
        scale: (low, high) range of the random zoom factor (``(1, 1)``: off), ``0 < low <= high``.
        translate: largest shift, fraction of the input width / height, in [0, 1).
        min_area_frac: a box is kept when at least this fraction of its area stays inside, in [0, 1].
        min_box_px: a kept box's sides are at least this long (input pixels), >= 0.
        mosaic: probability of a 2x2 mosaic of four frames instead of one frame, in [0, 1].
    """

    hsv_h: float = 0.015
    hsv_s: float = 0.7
    hsv_v: float = 0.4
    flip: float = 0.5
    scale: tuple[float, float] = (0.75, 1.25)
    translate: float = 0.1
    min_area_frac: float = 0.25
    min_box_px: float = 2.0
    mosaic: float = 0.5

    def __post_init__(self) -> None:
        limits = {"hsv_h": (0.0, 0.5), "hsv_s": (0.0, 1.0), "hsv_v": (0.0, 1.0), "flip": (0.0, 1.0),
                  "min_area_frac": (0.0, 1.0), "mosaic": (0.0, 1.0)}
        for name, (lo, hi) in limits.items():
            value = _number(getattr(self, name), name)
            if not lo <= value <= hi:
                raise ValueError(f"{name}: expected a number in [{lo:g}, {hi:g}], got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        translate = _number(self.translate, "translate")
        if not 0 <= translate < 1:
            raise ValueError(f"translate: expected a number in [0, 1), got {self.translate!r}")
        object.__setattr__(self, "translate", translate)
        min_box = _number(self.min_box_px, "min_box_px")
        if not min_box >= 0:
            raise ValueError(f"min_box_px: expected a number >= 0, got {self.min_box_px!r}")
        object.__setattr__(self, "min_box_px", min_box)
        try:
            lo, hi = (_number(v, "scale") for v in self.scale)
        except (TypeError, ValueError):
            raise ValueError(f"scale: expected (low, high) with 0 < low <= high, got {self.scale!r}") from None
        if not 0 < lo <= hi:
            raise ValueError(f"scale: expected (low, high) with 0 < low <= high, got {self.scale!r}")
        object.__setattr__(self, "scale", (lo, hi))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | ImageAugmentConfig | None) -> ImageAugmentConfig:
        """Build from a (Hydra) mapping; missing keys take the defaults, unknown keys raise ValueError."""
        if isinstance(values, ImageAugmentConfig):
            return values
        if values is not None and not isinstance(values, Mapping):
            raise ValueError(f"image augment config: expected a mapping, got {type(values).__name__}")
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known, key=str)
        if unknown:
            raise ValueError(f"image augment config: unknown key(s) {unknown}; expected some of {sorted(known)}")
        if "scale" in values and not isinstance(values["scale"], (str, bytes)):
            try:
                values["scale"] = tuple(values["scale"])
            except TypeError:
                pass  # __post_init__ reports it
        return cls(**values)

    @classmethod
    def off(cls) -> ImageAugmentConfig:
        """Every augmentation at its neutral value (the boxes are still clipped and filtered)."""
        return cls(hsv_h=0.0, hsv_s=0.0, hsv_v=0.0, flip=0.0, scale=(1.0, 1.0), translate=0.0, mosaic=0.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for tuples), e.g. for hyper-parameters."""
        out = asdict(self)
        out["scale"] = list(self.scale)
        return out


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def random_affine(orig_hw: Sequence[int], target_hw: Sequence[int], cfg: ImageAugmentConfig,
                  rng: np.random.Generator) -> np.ndarray:
    """A random original -> input map: letterbox, then flip, zoom and shift about the input centre.

    Draws, in this order: flip (one uniform), zoom factor, x shift, y shift.

    Args:
        orig_hw: (H, W) of the original image, pixels.
        target_hw: (H, W) of the network input, pixels.
        cfg: ranges.
        rng: the random stream.

    Returns:
        (2, 3) float64 affine in continuous pixel coordinates.
    """
    th, tw = check_hw(target_hw, "target_hw")
    m = to_homogeneous(letterbox_affine(orig_hw, target_hw))
    cx, cy = tw / 2.0, th / 2.0
    if rng.random() < cfg.flip:
        m = np.array([[-1.0, 0.0, float(tw)], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
    z = float(rng.uniform(*cfg.scale))
    dx, dy = rng.uniform(-cfg.translate, cfg.translate, size=2) * (tw, th)
    zoom = np.array([[z, 0.0, cx - z * cx + dx], [0.0, z, cy - z * cy + dy], [0.0, 0.0, 1.0]])
    return (zoom @ m)[:2]


def mosaic_affines(orig_hws: Sequence[Sequence[int]], target_hw: Sequence[int], cfg: ImageAugmentConfig,
                   rng: np.random.Generator) -> list[np.ndarray]:
    """Original -> input maps of the four frames of a 2x2 mosaic (top-left, top-right, bottom-left,
    bottom-right).

    Each frame is scaled as the letterbox would (times one zoom ``z ~ U(scale)`` shared by the four), flipped
    with probability ``flip``, and placed so that its inner corner lies on the junction, a random point in
    the middle half of the input; the frames do not overlap. Draws: junction (2), zoom, four flips.

    Returns:
        four (2, 3) float64 affines in continuous pixel coordinates.
    """
    if len(orig_hws) != 4:
        raise ValueError(f"mosaic: expected 4 frame sizes, got {len(orig_hws)}")
    th, tw = check_hw(target_hw, "target_hw")
    jx, jy = rng.uniform(0.25, 0.75, size=2) * (tw, th)
    z = float(rng.uniform(*cfg.scale))
    affines = []
    for q, hw in enumerate(orig_hws):
        h, w = check_hw(hw, "orig_hw")
        s = z * min(th / h, tw / w)
        sw, sh = s * w, s * h
        flip = rng.random() < cfg.flip
        x0 = jx - sw if q in (0, 2) else jx  # left frames end at the junction, right ones start there
        y0 = jy - sh if q in (0, 1) else jy
        if flip:
            affines.append(np.array([[-s, 0.0, x0 + sw], [0.0, s, y0]]))
        else:
            affines.append(np.array([[s, 0.0, x0], [0.0, s, y0]]))
    return affines


def hsv_jitter(image: np.ndarray, cfg: ImageAugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """YOLOv5-style colour jitter of an RGB image through HSV lookup tables.

    Draws three uniforms (hue, saturation, value) whatever the gains. OpenCV's 8-bit hue is 0..179.

    Args:
        image: (H, W, 3) uint8 RGB.
        cfg: gains ``hsv_h``, ``hsv_s``, ``hsv_v``.
        rng: the random stream.

    Returns:
        (H, W, 3) uint8 RGB, a new array (an unchanged copy when every gain is 0).
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
    u = rng.uniform(-1.0, 1.0, size=3)
    dh = u[0] * cfg.hsv_h
    gain_s, gain_v = 1.0 + u[1] * cfg.hsv_s, 1.0 + u[2] * cfg.hsv_v
    if dh == 0 and gain_s == 1 and gain_v == 1:
        return image.copy()
    hue, sat, val = cv2.split(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV))
    x = np.arange(256, dtype=np.float64)
    lut_h = np.mod(np.rint(x + dh * 180.0), 180).astype(np.uint8)
    lut_s = np.clip(np.rint(x * gain_s), 0, 255).astype(np.uint8)
    lut_v = np.clip(np.rint(x * gain_v), 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def box_areas(boxes: np.ndarray) -> np.ndarray:
    """(N,) areas of (N, 4) xyxy boxes (0 for inverted sides)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return (boxes[:, 2] - boxes[:, 0]).clip(0) * (boxes[:, 3] - boxes[:, 1]).clip(0)


def clip_boxes(boxes: np.ndarray, labels: np.ndarray, target_hw: Sequence[int], cfg: ImageAugmentConfig,
               original_areas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Clip mapped boxes to the input and keep those that stay large enough.

    A box is kept when its clipped area is at least ``cfg.min_area_frac * original_areas`` (and positive)
    and both clipped sides are at least ``cfg.min_box_px``.

    Args:
        boxes: (N, 4) xyxy input pixels (mapped, not yet clipped).
        labels: (N,) class indices (any dtype; returned as given).
        target_hw: (H, W) of the input.
        cfg: ``min_area_frac`` and ``min_box_px``.
        original_areas: (N,) reference areas, pixels^2 (default: the areas of ``boxes`` before clipping).

    Returns:
        (K, 4) float64 clipped boxes and (K,) labels of the kept boxes, in input order.
    """
    th, tw = check_hw(target_hw, "target_hw")
    boxes = np.asarray(boxes, dtype=np.float64)
    labels = np.asarray(labels)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes: expected an (N, 4) xyxy array, got shape {boxes.shape}")
    if labels.shape != (boxes.shape[0],):
        raise ValueError(f"labels: expected shape ({boxes.shape[0]},) like boxes, got {labels.shape}")
    ref = box_areas(boxes) if original_areas is None else np.asarray(original_areas, dtype=np.float64)
    if ref.shape != (boxes.shape[0],):
        raise ValueError(f"original_areas: expected shape ({boxes.shape[0]},), got {ref.shape}")
    clipped = boxes.copy()
    clipped[:, 0::2] = clipped[:, 0::2].clip(0.0, tw)
    clipped[:, 1::2] = clipped[:, 1::2].clip(0.0, th)
    wh = clipped[:, 2:] - clipped[:, :2]
    area = box_areas(clipped)
    keep = (area > 0) & (area >= cfg.min_area_frac * ref) & (wh >= cfg.min_box_px).all(axis=1)
    return clipped[keep], labels[keep]


__all__ = ["ImageAugmentConfig", "box_areas", "clip_boxes", "hsv_jitter", "random_affine"]
