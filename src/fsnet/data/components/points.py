"""Per-object point samples from an RGB-D frame: box jitter, crop, back-projection, cut, sampling, targets.

The steps (docs/design_decisions.md, "Point extraction"):

1. a 2D box ``[y1, x1, y2, x2]`` (pixels, ``y2``/``x2`` exclusive) selects pixels: the ground-truth box
   with jitter (scale U(0.9, 1.2) per side length, centre shift U(-10 %, +10 %) of the side) in training,
   the ground-truth or a detector's box at test time;
2. the depth inside the box is back-projected to camera-frame points (metres);
3. a centre is chosen from an ordered list of sources (:data:`CENTRE_SOURCES`; the first that yields a
   point wins) and the points are cut around it, either with the paper's 3D sphere
   (``|p - c| < r``, ``r = sphere_factor * diameter`` of the class: the mean-size box diagonal of a NOCS
   category, the object's diameter at instance level) or with the reference code's depth slab
   (``|z - z_c| < r``, ``r`` per class in mm); when fewer than
   ``min_cut_points`` remain the radius is widened by ``widen_factor`` up to ``max_widen`` times;
4. a fixed number of points is sampled (without replacement when enough remain, else every point once
   plus random repeats, flagged ``resampled``);
5. per-point labels (1 object, 0 background) come from the instance mask, and the regression targets
   from the ground-truth pose.

All geometry is torch, float32, metres, camera frame (x right, y down, z forward). Randomness comes from
an optional ``torch.Generator`` (None: torch's global generator, which DataLoader seeds per worker). What is
per class (mean size, diameter, symmetries) comes from an :class:`ObjectClasses` table (default: the NOCS
categories).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from fsnet.constants import CATEGORIES, DEPTH_UNIT_M
from fsnet.data.components.object_classes import ObjectClasses
from fsnet.geometry.camera import depth_to_points
from fsnet.geometry.rotation import rotation_to_vectors
from fsnet.geometry.symmetry import canonical_rotation_for_category, canonicalize_circular
from fsnet.ops.randperm_prefix import randperm_prefix
from fsnet.utils.config import CONFIG_DIR

CUT_MODES: tuple[str, ...] = ("sphere", "slab")
CENTRE_SOURCES: tuple[str, ...] = ("detection", "random_object_point", "box_centre", "box_median",
                                   "mask_median")
"""Where the cut centre comes from.

- ``detection``: the detection's centre pixel (row, col) back-projected with its depth (median of the valid
  depth in a small window, so a single hole does not lose it);
- ``random_object_point``: a random object point of the crop (training, as the reference; uses the mask);
- ``box_centre``: the box's centre pixel, like ``detection``;
- ``box_median``: the per-axis median of all points in the box (no mask needed);
- ``mask_median``: the per-axis median of the object points (an oracle: it uses the ground-truth mask).
"""

NOCS_CLASSES = ObjectClasses.nocs()
"""The default class table: the six NOCS categories."""

TEST_POINTS_CONFIG: Path = CONFIG_DIR / "data" / "points" / "test_time.yaml"
"""The test-time point settings, composed into the data configs' ``data.test_points``."""


# --------------------------------------------------------------------------------------------- config


@dataclass(frozen=True)
class PointConfig:
    """How one stage (train or test) turns an object box into a point sample.

    Attributes:
        n_points: points per sample (the reference uses 2000/1500, later work 1028).
        cut: ``'sphere'`` (the paper's 3D sphere) or ``'slab'`` (the reference's depth slab).
        sphere_factor: sphere radius as a multiple of the class's diameter (:class:`ObjectClasses`; for a NOCS
            category its mean-size box diagonal). With 1.0 a sphere around any point of the object contains
            the whole object.
        slab_radius_mm: half width of the depth slab per class name, with key ``'default'`` for the rest.
        min_cut_points: widen the cut while fewer points than this remain.
        widen_factor: radius multiplier of each widening step (> 1).
        max_widen: how many times the radius may be widened (0: never).
        centre: centre sources tried in order (see :data:`CENTRE_SOURCES`).
        centre_window: half size (pixels) of the window whose median depth a centre pixel takes.
        min_object_points: a sample with fewer distinct object points than this is dropped (0: never
            dropped for lack of object points; only an empty cut is).
        jitter_scale: (low, high) factor range of the box side lengths, or None for no jitter.
        jitter_shift: largest box-centre shift as a fraction of the side length.
        class_names: the class names ``slab_radius_mm`` may name (the DataModule sets its dataset's; default
            the NOCS categories).
    """

    n_points: int = 1028
    cut: str = "sphere"
    sphere_factor: float = 1.0
    slab_radius_mm: Mapping[str, float] = field(default_factory=lambda: {"default": 300.0, "bottle": 400.0})
    min_cut_points: int = 50
    widen_factor: float = 1.5
    max_widen: int = 0
    centre: tuple[str, ...] = ("random_object_point",)
    centre_window: int = 2
    min_object_points: int = 50
    jitter_scale: tuple[float, float] | None = (0.9, 1.2)
    jitter_shift: float = 0.1
    class_names: tuple[str, ...] = CATEGORIES

    def __post_init__(self) -> None:
        if isinstance(self.n_points, bool) or not isinstance(self.n_points, int) or self.n_points < 1:
            raise ValueError(f"n_points: expected an int >= 1, got {self.n_points!r}")
        if self.cut not in CUT_MODES:
            raise ValueError(f"cut: expected one of {CUT_MODES}, got {self.cut!r}")
        if not self.sphere_factor > 0:
            raise ValueError(f"sphere_factor: expected > 0, got {self.sphere_factor}")
        radii = dict(self.slab_radius_mm)
        if "default" not in radii:
            raise ValueError(f"slab_radius_mm: expected a 'default' entry, got keys {sorted(radii)}")
        object.__setattr__(self, "class_names", tuple(self.class_names))
        unknown = sorted(set(radii) - {"default", *self.class_names})
        if unknown:
            raise ValueError(f"slab_radius_mm: unknown categories {unknown}; expected names of {self.class_names}")
        if not all(float(r) > 0 for r in radii.values()):
            raise ValueError(f"slab_radius_mm: radii must be > 0 mm, got {radii}")
        object.__setattr__(self, "slab_radius_mm", {k: float(v) for k, v in radii.items()})
        counts = (self.min_cut_points, self.max_widen, self.min_object_points, self.centre_window)
        if min(counts) < 0:
            raise ValueError("min_cut_points, max_widen, min_object_points and centre_window must be >= 0, "
                             f"got {counts}")
        if not self.widen_factor > 1:
            raise ValueError(f"widen_factor: expected > 1, got {self.widen_factor}")
        centre = (self.centre,) if isinstance(self.centre, str) else tuple(self.centre)
        bad = [c for c in centre if c not in CENTRE_SOURCES]
        if not centre or bad:
            raise ValueError(f"centre: expected a non-empty list of {CENTRE_SOURCES}, got {list(centre)}")
        object.__setattr__(self, "centre", centre)
        if self.jitter_scale is not None:
            lo, hi = (float(v) for v in self.jitter_scale)
            if not 0 < lo <= hi:
                raise ValueError(f"jitter_scale: expected (low, high) with 0 < low <= high, got "
                                 f"{self.jitter_scale}")
            object.__setattr__(self, "jitter_scale", (lo, hi))
        if not 0 <= self.jitter_shift < 0.5:
            raise ValueError(f"jitter_shift: expected a fraction in [0, 0.5), got {self.jitter_shift}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | PointConfig | None, **defaults: Any) -> PointConfig:
        """Build from a (Hydra) mapping; ``defaults`` fill keys the mapping lacks; unknown keys raise."""
        if isinstance(values, PointConfig):
            return values
        merged = dict(defaults)
        merged.update(dict(values or {}))
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(merged) - known)
        if unknown:
            raise ValueError(f"point config: unknown key(s) {unknown}; expected some of {sorted(known)}")
        for key in ("centre", "jitter_scale", "class_names"):
            if merged.get(key) is not None and not isinstance(merged[key], str):
                merged[key] = tuple(merged[key])
        return cls(**merged)

    def radius(self, category: int, classes: ObjectClasses | None = None) -> float:
        """Cut radius in metres for a class index of ``classes`` (default: the NOCS categories), before any
        widening."""
        classes = NOCS_CLASSES if classes is None else classes
        if self.cut == "sphere":
            return float(self.sphere_factor * classes.diameter(category))
        name = classes.names[category]
        return self.slab_radius_mm.get(name, self.slab_radius_mm["default"]) * DEPTH_UNIT_M


def default_test_points() -> dict[str, Any]:
    """The :class:`PointConfig` fields test time sets (:data:`TEST_POINTS_CONFIG`: 400 mm slab, widened up to 3
    times, centre from the detection's pixel, else the box centre, else the median of the box points, never
    dropped for lack of object points, no jitter), for DataModules built without Hydra. The others keep the
    :class:`PointConfig` defaults; the data configs tie ``n_points``, ``cut`` and ``sphere_factor`` to training's.
    """
    return OmegaConf.to_container(OmegaConf.load(TEST_POINTS_CONFIG), resolve=True)


# --------------------------------------------------------------------------------------------- boxes


def _box_values(box: Any, name: str = "box") -> tuple[float, float, float, float]:
    values = np.asarray(box, dtype=np.float64)
    if values.shape != (4,):
        raise ValueError(f"{name}: expected [y1, x1, y2, x2], got shape {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError(f"{name}: expected finite values, got {values.tolist()}")
    y1, x1, y2, x2 = values.tolist()
    return y1, x1, y2, x2


def clip_box(box: Any, image_hw: tuple[int, int]) -> torch.Tensor:
    """Round a box outwards to whole pixels and clip it to the image.

    Args:
        box: (4,) [y1, x1, y2, x2] pixels (float or int; y2, x2 exclusive).
        image_hw: (H, W).

    Returns:
        (4,) int64 box inside the image with at least one pixel per side.

    Raises:
        ValueError: the box lies entirely outside the image or is inverted.
    """
    b = _box_values(box)
    h, w = int(image_hw[0]), int(image_hw[1])
    y1, x1, y2, x2 = math.floor(b[0]), math.floor(b[1]), math.ceil(b[2]), math.ceil(b[3])
    if y2 <= y1 or x2 <= x1:
        raise ValueError(f"box: expected y2 > y1 and x2 > x1 ([y1, x1, y2, x2]), got {list(b)}")
    y1, x1, y2, x2 = max(y1, 0), max(x1, 0), min(y2, h), min(x2, w)
    if y2 <= y1 or x2 <= x1:
        raise ValueError(f"box {list(b)} [y1, x1, y2, x2] lies outside the {w}x{h} image")
    return torch.tensor([y1, x1, y2, x2], dtype=torch.int64)


def jitter_box(box: Any, image_hw: tuple[int, int], scale: tuple[float, float] = (0.9, 1.2),
               shift: float = 0.1, generator: torch.Generator | None = None) -> torch.Tensor:
    """Randomly rescale and shift a 2D box (training-time detector noise).

    Height and width are scaled independently by factors in U(scale); the centre moves by U(-shift, shift)
    times the height (rows) and the width (columns).

    Args:
        box: (4,) [y1, x1, y2, x2] pixels.
        image_hw: (H, W) of the image, to clip the result.
        scale: (low, high) range of the side-length factors.
        shift: largest centre shift as a fraction of the side length.
        generator: optional torch generator.

    Returns:
        (4,) int64 jittered box, clipped to the image.
    """
    y1, x1, y2, x2 = _box_values(box)
    u = torch.rand(4, generator=generator, dtype=torch.float64).tolist()
    h, w = y2 - y1, x2 - x1
    cy = 0.5 * (y1 + y2) + h * shift * (2.0 * u[2] - 1.0)
    cx = 0.5 * (x1 + x2) + w * shift * (2.0 * u[3] - 1.0)
    half_h = 0.5 * max(h * (scale[0] + (scale[1] - scale[0]) * u[0]), 1.0)
    half_w = 0.5 * max(w * (scale[0] + (scale[1] - scale[0]) * u[1]), 1.0)
    try:
        return clip_box((cy - half_h, cx - half_w, cy + half_h, cx + half_w), image_hw)
    except ValueError:  # shifted off the image entirely (tiny box at the border): keep the original
        return clip_box((y1, x1, y2, x2), image_hw)


def box_iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of 2D boxes.

    Args:
        a: (P, 4) [y1, x1, y2, x2]; b: (G, 4) the same.

    Returns:
        (P, G) float64 IoU.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(hi - lo, 0, None).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


# --------------------------------------------------------------------------------------------- points


def crop_points(depth: np.ndarray, K: torch.Tensor, box: torch.Tensor, depth_scale: float = DEPTH_UNIT_M,
                with_pixels: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Back-project the valid depth pixels inside a box.

    Only the crop is converted (the principal point moves by the box corner), which keeps a 640x480 frame
    cheap.

    Args:
        depth: (H, W) uint16 depth (``depth_scale`` metres per unit; NOCS: millimetres).
        K: (3, 3) intrinsics (pixels) of the full image.
        box: (4,) int64 [y1, x1, y2, x2] inside the image (see :func:`clip_box`).
        depth_scale: metres per depth unit.
        with_pixels: also return the pixels (False: None, when no mask is to be read at them).

    Returns:
        points: (M, 3) float32 metres, camera frame, row-major pixel order.
        pixels: (M, 2) int64 (row, col) in the full image, or None.
    """
    y1, x1, y2, x2 = (int(v) for v in box)
    K_crop = torch.as_tensor(K).detach().cpu().numpy().astype(np.float64)  # a copy; numpy's small ops are cheaper
    K_crop[0, 2] -= x1
    K_crop[1, 2] -= y1
    points, pixels = depth_to_points(depth[y1:y2, x1:x2], K_crop, depth_scale=depth_scale, dtype=torch.float32,
                                     with_pixels=with_pixels)
    if pixels is not None:
        pixels += torch.tensor([y1, x1], dtype=torch.int64)
    return points, pixels


def pixel_point(depth: np.ndarray, K: torch.Tensor, pixel: Sequence[int], window: int = 2,
                depth_scale: float = DEPTH_UNIT_M) -> torch.Tensor | None:
    """The 3D point seen at a pixel, its depth the median of the valid depth in a small window.

    Args:
        depth: (H, W) depth map (units of ``depth_scale``).
        K: (3, 3) intrinsics.
        pixel: (row, col).
        window: half size of the window in pixels (0: the pixel alone).
        depth_scale: metres per depth unit.

    Returns:
        (3,) float32 metres, or None when the window has no valid depth or the pixel is off the image.
    """
    r, c = int(pixel[0]), int(pixel[1])
    h, w = depth.shape
    if not (0 <= r < h and 0 <= c < w):
        return None
    patch = np.asarray(depth[max(r - window, 0): r + window + 1, max(c - window, 0): c + window + 1],
                       dtype=np.float64)
    valid = np.sort(patch[np.isfinite(patch) & (patch > 0)], axis=None)
    if valid.size == 0:
        return None
    # The median as np.median takes it (the middle value, or the mean of the two), without its overhead.
    half = valid.size // 2
    z = float(valid[half] if valid.size % 2 else (valid[half - 1] + valid[half]) / 2) * depth_scale
    (fx, _, cx), (_, fy, cy), _ = torch.as_tensor(K).tolist()
    x = (c - cx) / fx * z
    y = (r - cy) / fy * z
    return torch.tensor([x, y, z], dtype=torch.float32)


def sphere_cut(points: torch.Tensor, centre: torch.Tensor, radius: float) -> torch.Tensor:
    """(M,) bool: points strictly inside the sphere ``|p - centre| < radius`` (metres), in the points' precision.

    In numpy, column by column: the same bits as torch's ``((points - centre) ** 2).sum(-1) < radius ** 2``
    at a fraction of its cost on a few thousand points (torch reduces a last dimension of 3 slowly).
    """
    d = _numpy(points) - _numpy(centre)
    d *= d
    squared = d[:, 0] + d[:, 1]
    squared += d[:, 2]
    return torch.from_numpy(squared < d.dtype.type(radius * radius))


def slab_cut(points: torch.Tensor, centre: torch.Tensor, radius: float) -> torch.Tensor:
    """(M,) bool: points strictly inside the depth slab ``|z - centre_z| < radius`` (metres)."""
    z = _numpy(points)[:, 2]
    z = z - z.dtype.type(float(centre[2]))  # torch computes in the points' dtype with a scalar centre
    return torch.from_numpy(np.abs(z) < z.dtype.type(radius))


def _numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def cut_points(points: torch.Tensor, centre: torch.Tensor, cut: str, radius: float, min_points: int = 0,
               widen_factor: float = 1.5, max_widen: int = 0) -> tuple[torch.Tensor, float]:
    """Cut points around a centre, widening the radius while too few remain.

    Args:
        points: (M, 3) metres.
        centre: (3,) metres (the slab uses only z).
        cut: ``'sphere'`` or ``'slab'``.
        radius: initial radius (metres).
        min_points: widen while fewer points than this are kept.
        widen_factor: radius multiplier per step.
        max_widen: largest number of widening steps.

    Returns:
        keep: (M,) bool.
        radius: the radius finally used (metres).
    """
    if cut not in CUT_MODES:
        raise ValueError(f"cut: expected one of {CUT_MODES}, got {cut!r}")
    fn = sphere_cut if cut == "sphere" else slab_cut
    keep = fn(points, centre, radius)
    steps = 0
    while int(keep.sum()) < min_points and steps < max_widen:
        radius *= widen_factor
        keep = fn(points, centre, radius)
        steps += 1
    return keep, radius


def sample_fixed(m: int, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, bool]:
    """Indices of a fixed-size random sample of ``m`` items.

    With ``m >= n`` a sample without replacement; with ``0 < m < n`` every item once plus ``n - m``
    repeats drawn with replacement (so no point is lost), shuffled.

    Args:
        m: how many items.
        n: the sample's size.
        generator: the sample's own random source, left wherever the draw leaves it; None: torch's default
            generator, advanced as ``torch.randperm`` advances it.

    Returns:
        idx: (n,) int64 indices into 0..m-1.
        resampled: True when items repeat (``m < n``).
    """
    if m <= 0:
        raise ValueError(f"sample_fixed: need at least one item to sample from, got m = {m}")
    if m >= n:
        # A given generator is the sample's own, discarded afterwards: the shuffle's draws past the prefix are
        # skipped; torch's default generator (training) is advanced as torch.randperm advances it.
        return randperm_prefix(m, n, generator, advance=generator is None), False
    extra = torch.randint(m, (n - m,), generator=generator)
    idx = torch.cat([torch.arange(m), extra])
    return idx[torch.randperm(n, generator=generator)], True


# --------------------------------------------------------------------------------------------- targets


def vector_targets(R: torch.Tensor, class_ids: Any,
                   handle_visibility: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The green (y axis) and red (x axis) targets; symmetric instances use the canonicalised rotation.

    Args:
        R: (..., 3, 3) object-to-camera rotations.
        class_ids: (...) class ids 1..6.
        handle_visibility: optional (...) 0/1 (mugs count as symmetric where it is 0).

    Returns:
        green (..., 3), red (..., 3): unit vectors, camera frame.
    """
    return rotation_to_vectors(canonical_rotation_for_category(R, class_ids, handle_visibility))


def circular_vector_targets(R: torch.Tensor, circular: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The green and red targets, the rotation canonicalised where ``circular`` (symmetric about y).

    Args:
        R: (..., 3, 3) object-to-camera rotations.
        circular: (...) bool.

    Returns:
        green (..., 3), red (..., 3).
    """
    return rotation_to_vectors(torch.where(circular[..., None, None], canonicalize_circular(R, "y"), R))


def point_targets(points: torch.Tensor, labels: torch.Tensor,
                  T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Targets that depend on the points: translation residual and reconstruction target.

    Args:
        points: (..., N, 3) metres, camera frame.
        labels: (..., N) int64, 1 object / 0 background.
        T: (..., 3) ground-truth translation (metres).

    Returns:
        t_residual: (..., 3) ``T - mean(object points)`` (``T`` itself when there is no object point, so
            never NaN; such samples are dropped or flagged by the caller).
        recon_target: (..., N, 3) ``object points - T``; zero at background points.
        num_object: (...) int64 object points among the N.
    """
    obj = (labels == 1).unsqueeze(-1)
    num = obj.sum(-2)  # (..., 1)
    mean = torch.where(obj, points, torch.zeros_like(points)).sum(-2) / num.clamp_min(1).to(points.dtype)
    t_residual = T - mean
    recon = torch.where(obj, points - T.unsqueeze(-2), torch.zeros_like(points))
    return t_residual, recon, num.squeeze(-1)


# --------------------------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class ObjectTarget:
    """Ground truth of one instance.

    Attributes:
        instance_id: id in the instance mask.
        class_id: the class's id (NOCS 1..6, BOP obj_id).
        R: (3, 3) object-to-camera rotation.
        T: (3,) metres.
        size: (3,) metric box extents (metres).
        handle_visibility: 0/1.
    """

    instance_id: int
    class_id: int
    R: np.ndarray
    T: np.ndarray
    size: np.ndarray
    handle_visibility: int = 1


def _centre(source: str, points: torch.Tensor, labels: torch.Tensor, depth: np.ndarray, K: torch.Tensor,
            box: torch.Tensor, centre_pixel: Sequence[int] | None, window: int, depth_scale: float,
            generator: torch.Generator | None) -> torch.Tensor | None:
    if source == "detection":
        return None if centre_pixel is None else pixel_point(depth, K, centre_pixel, window, depth_scale)
    if source == "box_centre":
        y1, x1, y2, x2 = (int(v) for v in box)
        return pixel_point(depth, K, ((y1 + y2 - 1) // 2, (x1 + x2 - 1) // 2), window, depth_scale)
    if source == "box_median":
        return points.median(dim=0).values if points.shape[0] else None
    obj = labels.nonzero().squeeze(1)
    if obj.numel() == 0:
        return None
    if source == "mask_median":
        return points[obj].median(dim=0).values
    return points[obj[int(torch.randint(obj.numel(), (1,), generator=generator))]]  # random_object_point


def make_object_sample(depth: np.ndarray, mask: np.ndarray | None, K: torch.Tensor, box: Any, class_id: int,
                       cfg: PointConfig, target: ObjectTarget | None = None,
                       centre_pixel: Sequence[int] | None = None, jitter: bool = False,
                       generator: torch.Generator | None = None, depth_scale: float = DEPTH_UNIT_M,
                       classes: ObjectClasses | None = None) -> tuple[dict[str, torch.Tensor] | None, str]:
    """Build one object's point sample and its targets.

    Args:
        depth: (H, W) uint16 depth map.
        mask: (H, W) uint8 instance mask (255 background), or None (all labels 0; no target possible).
        K: (3, 3) intrinsics (pixels).
        box: (4,) [y1, x1, y2, x2] pixels (ground truth or detection).
        class_id: the id of the class the sample is processed as (detection's class at test time).
        cfg: the stage's :class:`PointConfig`.
        target: the instance's ground truth (None for an unmatched detection).
        centre_pixel: the detector's centre (row, col), for the ``detection`` centre source.
        jitter: apply the training box jitter of ``cfg``.
        generator: optional torch generator (jitter, centre choice, sampling).
        depth_scale: metres per depth unit.
        classes: the dataset's classes (default: the NOCS categories).

    Returns:
        (sample, reason): ``sample`` is None when dropped, ``reason`` says why (``'ok'``, ``'no_centre'``,
        ``'empty_cut'``, ``'few_object_points'``). Sample keys: ``points (N,3) f32``, ``labels (N,) i64``,
        ``category () i64`` the class index, ``R (3,3)``, ``T (3,)``, ``size (3,)`` metric, ``mean_size (3,)``,
        ``symmetric () bool`` (circular about y), ``handle_visibility () i64``, ``green (3,)``, ``red (3,)``,
        ``t_residual (3,)``, ``size_residual (3,)``,
        ``recon_target (N,3)``, ``has_target () bool``, ``centre (3,)``, ``radius ()`` metres,
        ``box (4,) i64`` (the box used), ``resampled () bool``, ``num_object_points () i64`` (distinct
        object points in the sample). Without a target the pose fields are zero (identity R) and
        ``has_target`` is False. Everything is finite.
    """
    classes = NOCS_CLASSES if classes is None else classes
    category = classes.index_of(class_id)
    circular = classes[category].is_circular
    image_hw = depth.shape[:2]
    box_t = clip_box(box, image_hw)
    if jitter and cfg.jitter_scale is not None:
        box_t = jitter_box(box_t, image_hw, cfg.jitter_scale, cfg.jitter_shift, generator)
    labelled = mask is not None and target is not None
    points, pixels = crop_points(depth, K, box_t, depth_scale, with_pixels=labelled)
    if labelled:
        labels = torch.from_numpy(
            np.ascontiguousarray(mask[pixels[:, 0].numpy(), pixels[:, 1].numpy()] == target.instance_id)
        ).to(torch.int64)
    else:
        labels = torch.zeros(points.shape[0], dtype=torch.int64)

    centre = None
    for source in cfg.centre:
        centre = _centre(source, points, labels, depth, K, box_t, centre_pixel, cfg.centre_window,
                         depth_scale, generator)
        if centre is not None:
            break
    if centre is None:
        return None, "no_centre"
    keep, radius = cut_points(points, centre, cfg.cut, cfg.radius(category, classes), cfg.min_cut_points,
                              cfg.widen_factor, cfg.max_widen)
    kept = torch.from_numpy(np.flatnonzero(keep.numpy()))
    if kept.numel() == 0:
        return None, "empty_cut"
    idx, resampled = sample_fixed(kept.numel(), cfg.n_points, generator)
    sel = kept[idx]
    pts, lab = points[sel], labels[sel]
    # Distinct object points: a resampled sample holds every kept point at least once.
    n_obj = int(labels[kept].sum()) if resampled else int(lab.sum())
    if n_obj < cfg.min_object_points:
        return None, "few_object_points"

    mean_size = classes.mean_size(category)
    has_target = target is not None and n_obj > 0
    if has_target:
        R = torch.as_tensor(np.asarray(target.R, dtype=np.float32))
        T = torch.as_tensor(np.asarray(target.T, dtype=np.float32))
        size = torch.as_tensor(np.asarray(target.size, dtype=np.float32))
        hv = int(target.handle_visibility)
        symmetric = torch.tensor(circular(bool(hv)))
        # The scalar path of vector_targets (same result, a fraction of the small-op overhead per sample).
        green, red = rotation_to_vectors(canonicalize_circular(R, "y") if symmetric else R)
        t_residual, recon, _ = point_targets(pts, lab, T)
        size_residual = size - mean_size
    else:
        R, T, size = torch.eye(3), torch.zeros(3), torch.zeros(3)
        green, red = torch.zeros(3), torch.zeros(3)
        symmetric = torch.tensor(circular(True))
        t_residual, size_residual = torch.zeros(3), torch.zeros(3)
        recon = torch.zeros_like(pts)
    sample = {
        "points": pts,
        "labels": lab,
        "category": torch.tensor(category, dtype=torch.int64),
        "R": R,
        "T": T,
        "size": size,
        "mean_size": mean_size.clone(),
        "symmetric": symmetric.reshape(()),
        "handle_visibility": torch.tensor(int(target.handle_visibility) if target is not None else 1,
                                          dtype=torch.int64),
        "green": green,
        "red": red,
        "t_residual": t_residual,
        "size_residual": size_residual,
        "recon_target": recon,
        "has_target": torch.tensor(has_target),
        "centre": centre.to(torch.float32),
        "radius": torch.tensor(radius, dtype=torch.float32),
        "box": box_t,
        "resampled": torch.tensor(resampled),
        "num_object_points": torch.tensor(n_obj, dtype=torch.int64),
    }
    return sample, "ok"
