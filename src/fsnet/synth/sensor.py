"""Depth sensor effects for synthetic frames: noise, missing pixels, quantisation to uint16 millimetres.

Every effect is switchable and draws its randomness from the numpy ``Generator`` passed in, so the same
input, config and generator state give the same image. The generator is split into one independent
stream per effect up front (always four draws), so switching one effect on or off does not change what
the others do.

Effects, all computed from the clean depth (so noise cannot create or hide edges):
    * range: pixels outside [min_range_m, max_range_m] are missing.
    * noise: Gaussian axial noise with sigma(z) = a + b z^2 millimetres (z in metres), the usual
      Kinect / RealSense model.
    * edge dropout: pixels within ``edge_width_px`` (Chebyshev distance) of a depth discontinuity go
      missing with probability ``edge_drop_prob``. A discontinuity is a 4-neighbour pair whose depths differ
      by more than ``edge_threshold_m + edge_threshold_rel * min(z1, z2)``, or (``edge_include_missing``) a
      valid pixel next to a missing one; both pixels of the pair count.
    * grazing dropout: pixels whose surface normal makes an angle above ``grazing_max_angle_deg`` with the
      viewing ray go missing with probability ``grazing_drop_prob``.
    * blob dropout: a Poisson number of random filled ellipses of missing pixels (off by default).
Missing pixels are 0 in the output.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import cv2
import numpy as np

from fsnet.constants import DEPTH_UNIT_M

_UINT16_MAX = np.iinfo(np.uint16).max


@dataclass(frozen=True)
class DepthSensorConfig:
    """Depth sensor model; the defaults are a mid-range RGB-D camera. ``none()`` turns everything off.

    Attributes:
        noise: add axial Gaussian noise.
        noise_a_mm: constant part of sigma, millimetres.
        noise_b_mm_per_m2: quadratic part of sigma, millimetres per square metre of depth.
        edge_dropout: drop pixels near depth discontinuities.
        edge_threshold_m, edge_threshold_rel: a jump counts when |dz| > threshold_m + rel * min depth.
        edge_width_px: Chebyshev radius (pixels) of the band around discontinuity pixels, >= 0.
        edge_drop_prob: probability of dropping a band pixel, [0, 1].
        edge_include_missing: the border between valid and missing pixels counts as a discontinuity.
        grazing_dropout: drop pixels seen at grazing angles (needs normals).
        grazing_max_angle_deg: largest normal-to-ray angle kept, degrees in (0, 90].
        grazing_drop_prob: probability of dropping a grazing pixel, [0, 1].
        blob_dropout: drop random elliptical blobs.
        blob_mean_count: Poisson mean of the number of blobs per image.
        blob_radius_px: (min, max) semi-axis lengths, pixels.
        range_clip: drop pixels outside [min_range_m, max_range_m].
        min_range_m, max_range_m: sensor range, metres.
    """

    noise: bool = True
    noise_a_mm: float = 1.0
    noise_b_mm_per_m2: float = 1.5
    edge_dropout: bool = True
    edge_threshold_m: float = 0.01
    edge_threshold_rel: float = 0.02
    edge_width_px: int = 1
    edge_drop_prob: float = 0.6
    edge_include_missing: bool = True
    grazing_dropout: bool = True
    grazing_max_angle_deg: float = 80.0
    grazing_drop_prob: float = 1.0
    blob_dropout: bool = False
    blob_mean_count: float = 1.0
    blob_radius_px: tuple[float, float] = (2.0, 8.0)
    range_clip: bool = True
    min_range_m: float = 0.1
    max_range_m: float = 6.0

    def __post_init__(self) -> None:
        checks = {
            "noise_a_mm": self.noise_a_mm >= 0,
            "noise_b_mm_per_m2": self.noise_b_mm_per_m2 >= 0,
            "edge_threshold_m": self.edge_threshold_m >= 0,
            "edge_threshold_rel": self.edge_threshold_rel >= 0,
            "edge_width_px": int(self.edge_width_px) == self.edge_width_px and self.edge_width_px >= 0,
            "edge_drop_prob": 0 <= self.edge_drop_prob <= 1,
            "grazing_max_angle_deg": 0 < self.grazing_max_angle_deg <= 90,
            "grazing_drop_prob": 0 <= self.grazing_drop_prob <= 1,
            "blob_mean_count": self.blob_mean_count >= 0,
            "blob_radius_px": len(self.blob_radius_px) == 2
            and 0 < self.blob_radius_px[0] <= self.blob_radius_px[1],
            "min_range_m": 0 <= self.min_range_m < self.max_range_m,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
            raise ValueError(f"DepthSensorConfig: invalid {values}")

    @classmethod
    def none(cls) -> DepthSensorConfig:
        """All effects off: ``apply_depth_effects`` is then exactly ``quantise_depth``."""
        return cls(**{f.name: False for f in fields(cls) if f.type in ("bool", bool)})

    @property
    def any_enabled(self) -> bool:
        return self.noise or self.edge_dropout or self.grazing_dropout or self.blob_dropout or self.range_clip


def quantise_depth(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres to uint16 millimetres (nearest), 0 = missing.

    Args:
        depth_m: (H, W) float depth, metres; values <= 0 or non-finite are missing.

    Returns:
        (H, W) uint16 millimetres; depths that round to 0 mm or beyond 65535 mm become 0 (missing).
    """
    depth = _check_depth(depth_m)
    valid = np.isfinite(depth) & (depth > 0)
    mm = np.rint(np.where(valid, depth, 0.0) / DEPTH_UNIT_M)
    mm[mm > _UINT16_MAX] = 0
    return mm.astype(np.uint16)


def noise_sigma_mm(depth_m: np.ndarray, config: DepthSensorConfig) -> np.ndarray:
    """Axial noise standard deviation a + b z^2, millimetres, for depth (...) metres."""
    z = np.asarray(depth_m, dtype=np.float64)
    return config.noise_a_mm + config.noise_b_mm_per_m2 * z * z


def discontinuity_mask(depth_m: np.ndarray, config: DepthSensorConfig) -> np.ndarray:
    """(H, W) bool: pixels that belong to a 4-neighbour pair with a depth jump (see module doc).

    Args:
        depth_m: (H, W) float depth, metres; <= 0 or non-finite is missing.
        config: supplies edge_threshold_m, edge_threshold_rel and edge_include_missing.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, np.float32(0.0))
    out = np.zeros(z.shape, dtype=bool)
    thr_abs, thr_rel = np.float32(config.edge_threshold_m), np.float32(config.edge_threshold_rel)
    pairs = ((np.s_[:-1], np.s_[1:]), (np.s_[:, :-1], np.s_[:, 1:]))  # vertical, horizontal neighbours
    for sa, sb in pairs:
        za, zb, va, vb = z[sa], z[sb], valid[sa], valid[sb]
        jump = np.abs(za - zb) > thr_abs + thr_rel * np.minimum(za, zb)
        jump = (jump & va & vb) | (va ^ vb) if config.edge_include_missing else jump & va & vb
        out[sa] |= jump
        out[sb] |= jump
    return out


def grazing_mask(normals: np.ndarray, K: np.ndarray, max_angle_deg: float) -> np.ndarray:
    """(H, W) bool: pixels whose normal is more than ``max_angle_deg`` from the viewing ray (either side).

    Args:
        normals: (H, W, 3) camera frame (any length; zero vectors never count as grazing).
        K: (3, 3) intrinsics, pixel centres at integer coordinates.
        max_angle_deg: threshold angle, degrees.
    """
    h, w = normals.shape[:2]
    u = ((np.arange(w) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    v = ((np.arange(h) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
    nx, ny, nz = (np.asarray(normals[..., i], dtype=np.float32) for i in range(3))
    dot = nx * u + ny * v + nz
    n2 = nx * nx + ny * ny + nz * nz
    r2 = u * u + v * v + np.float32(1.0)
    # |cos| < cos(max): dot^2 < cos^2 |n|^2 |r|^2, without square roots.
    cos2 = np.float32(np.cos(np.deg2rad(max_angle_deg)) ** 2)
    return (n2 > 0) & (dot * dot < cos2 * n2 * r2)


def _blob_mask(shape: tuple[int, int], rng: np.random.Generator, config: DepthSensorConfig) -> np.ndarray:
    h, w = shape
    out = np.zeros(shape, dtype=bool)
    n = int(rng.poisson(config.blob_mean_count))
    centres = rng.uniform((0.0, 0.0), (w, h), size=(n, 2))
    radii = rng.uniform(*config.blob_radius_px, size=(n, 2))
    angles = rng.uniform(0.0, np.pi, size=n)
    for (cu, cv), (ra, rb), ang in zip(centres, radii, angles, strict=True):  # a handful of blobs
        r = int(np.ceil(max(ra, rb)))
        u0, u1 = max(int(cu) - r, 0), min(int(cu) + r + 1, w)
        v0, v1 = max(int(cv) - r, 0), min(int(cv) + r + 1, h)
        du = np.arange(u0, u1)[None, :] - cu
        dv = np.arange(v0, v1)[:, None] - cv
        c, s = np.cos(ang), np.sin(ang)
        out[v0:v1, u0:u1] |= ((c * du + s * dv) / ra) ** 2 + ((-s * du + c * dv) / rb) ** 2 <= 1.0
    return out


def apply_depth_effects(depth_m: np.ndarray, normals: np.ndarray | None, K: np.ndarray,
                        rng: np.random.Generator, config: DepthSensorConfig | None = None) -> np.ndarray:
    """Simulate a depth sensor on a rendered depth map.

    Args:
        depth_m: (H, W) float depth, metres, 0 = no surface.
        normals: (H, W, 3) camera-frame normals (needed only when grazing dropout is on; else may be None).
        K: (3, 3) intrinsics (pixel centres at integer coordinates).
        rng: numpy Generator, the only source of randomness.
        config: sensor model (default ``DepthSensorConfig()``).

    Returns:
        (H, W) uint16 depth, millimetres, 0 = missing.
    """
    config = DepthSensorConfig() if config is None else config
    if not isinstance(config, DepthSensorConfig):
        raise ValueError(f"config: expected a DepthSensorConfig, got {type(config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
    depth = _check_depth(depth_m).astype(np.float64)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K: expected (3, 3) intrinsics with last row [0, 0, 1] and fx, fy > 0, got "
                         f"{K.tolist()}")
    if config.grazing_dropout:
        if normals is None:
            raise ValueError("normals: grazing_dropout needs (H, W, 3) normals, got None")
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != (*depth.shape, 3):
            raise ValueError(f"normals: expected shape {(*depth.shape, 3)}, got {normals.shape}")
    # One stream per effect, drawn unconditionally so the effects do not influence each other.
    rng_noise, rng_edge, rng_grazing, rng_blob = (np.random.default_rng(s) for s in
                                                  rng.integers(0, 2**63 - 1, size=4, dtype=np.int64))
    valid = np.isfinite(depth) & (depth > 0)
    clean = np.where(valid, depth, 0.0)
    drop = np.zeros(depth.shape, dtype=bool)
    if config.range_clip:
        drop |= valid & ((clean < config.min_range_m) | (clean > config.max_range_m))
    # Random numbers are drawn only for the candidate pixels (a deterministic function of the input).
    if config.edge_dropout:
        band = discontinuity_mask(clean, config)
        if config.edge_width_px > 0:
            k = 2 * int(config.edge_width_px) + 1
            band = cv2.dilate(band.view(np.uint8), np.ones((k, k), np.uint8)).view(bool)
        _drop_some(drop, band & valid, config.edge_drop_prob, rng_edge)
    if config.grazing_dropout:
        graze = grazing_mask(normals, K, config.grazing_max_angle_deg) & valid
        _drop_some(drop, graze, config.grazing_drop_prob, rng_grazing)
    if config.blob_dropout:
        drop |= _blob_mask(depth.shape, rng_blob, config)
    out = clean
    if config.noise:
        idx = np.flatnonzero(valid)
        z = clean.reshape(-1)[idx]
        noisy = z + rng_noise.standard_normal(len(idx)) * (noise_sigma_mm(z, config) * DEPTH_UNIT_M)
        out = np.zeros_like(clean)
        out.reshape(-1)[idx] = np.maximum(noisy, 0.0)
    out[drop] = 0.0
    return quantise_depth(out)


def _drop_some(drop: np.ndarray, candidates: np.ndarray, prob: float, rng: np.random.Generator) -> None:
    """Set ``drop`` (in place) on each True pixel of ``candidates`` with probability ``prob``."""
    idx = np.flatnonzero(candidates)
    if prob < 1.0:
        idx = idx[rng.random(len(idx)) < prob]
    drop.reshape(-1)[idx] = True


def _check_depth(depth_m: object) -> np.ndarray:
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth_m: expected a float (H, W) array in metres, got {depth.dtype} {depth.shape}")
    return depth
