"""Training augmentation of batched point samples: box-cage deformation, small rotation, shift, noise.

Everything works on a collated batch (see :func:`fsnet.data.nocs_datamodule.collate_samples`) and is
vectorised over it. The order is deformation -> rotation -> shift -> noise; afterwards the targets that
depend on the points or the pose are recomputed, so every target describes the augmented sample:

- box-cage deformation (docs/design_decisions.md "Augmentation", paper Sec. 3.5): points go to the object
  frame, ``P' = R^T (P - T)``; x, y, z are scaled by factors in U(0.8, 1.2); for mug and bowl x and z are
  then tapered by ``1 + s * clamp((y - y_min) / height, 0, 1)``, s in U(-0.2, 0.2), ``y_min`` and ``height``
  those of the scaled box cage; then ``P = R P'' + T``. All points of the crop move (the paper deforms the
  whole detection crop, background included); outside the cage the taper factor is that of the nearest
  cage face (the clamp), so far background points are never flipped or blown up. The box centre stays at
  the origin, so R and T are unchanged. New size: the axis-aligned box of the deformed cage in the object
  frame, ``size * k`` and then ``x, z *= 1 + max(s, 0)`` (the wider of the two y faces), so deformed
  object points stay inside the new box.
- rotation: ``dR = Rz(c) Ry(b) Rx(a)`` with a, b, c in U(-15, 15) degrees, applied about the object centre:
  ``P = dR (P - T) + T``, ``R = dR R`` (T unchanged), so ``R^T (P - T)`` is unchanged; green and red are
  recomputed from the new R (canonicalised for symmetric instances).
- shift: ``P += d``, ``T += d``, d in U(-max_shift, max_shift) per axis (metres in the batch, mm in config).
- noise: ``P += N(0, sigma^2)`` per coordinate.

Seg labels never change; ``t_residual``, ``recon_target``, ``size_residual``, ``green`` and ``red`` are
recomputed. Why on batches, in the collate function: it runs inside the DataLoader workers (off the
training process, overlapped with the step), is vectorised over the whole batch, and keeps the
LightningModule free of data-side randomness; its random stream is the worker's, which DataLoader (and
``L.seed_everything(seed, workers=True)``) seeds reproducibly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import torch

from fsnet.constants import CATEGORIES, DEPTH_UNIT_M
from fsnet.data.components.points import circular_vector_targets, point_targets, vector_targets
from fsnet.geometry.checks import check_matrices, check_vectors


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations run, with their ranges. Each one can be switched off alone.

    Attributes:
        deform: box-cage deformation on/off.
        scale: (low, high) range of the per-axis cage scale factors.
        taper: (low, high) range of the taper strength s.
        taper_categories: class names that are tapered (mug and bowl; none for LINEMOD).
        rotate: small random rotation on/off.
        max_angle_deg: largest rotation about each axis (degrees).
        shift: random shift on/off.
        max_shift_mm: largest shift per axis (millimetres).
        noise: Gaussian point noise on/off.
        noise_std_mm: noise standard deviation (millimetres).
        class_names: the dataset's class names in index order (the DataModule sets them; default the NOCS
            categories): what ``taper_categories`` may name.
    """

    deform: bool = True
    scale: tuple[float, float] = (0.8, 1.2)
    taper: tuple[float, float] = (-0.2, 0.2)
    taper_categories: tuple[str, ...] = ("bowl", "mug")
    rotate: bool = True
    max_angle_deg: float = 15.0
    shift: bool = True
    max_shift_mm: float = 10.0
    noise: bool = True
    noise_std_mm: float = 2.0
    class_names: tuple[str, ...] = CATEGORIES

    def __post_init__(self) -> None:
        lo, hi = (float(v) for v in self.scale)
        if not 0 < lo <= hi:
            raise ValueError(f"scale: expected (low, high) with 0 < low <= high, got {self.scale}")
        t_lo, t_hi = (float(v) for v in self.taper)
        if not -1 < t_lo <= t_hi:
            raise ValueError(f"taper: expected (low, high) with -1 < low <= high, got {self.taper}")
        object.__setattr__(self, "scale", (lo, hi))
        object.__setattr__(self, "taper", (t_lo, t_hi))
        names = self.taper_categories
        names = (names,) if isinstance(names, str) else tuple(names)
        object.__setattr__(self, "class_names", tuple(self.class_names))
        bad = [n for n in names if n not in self.class_names]
        if bad:
            raise ValueError(f"taper_categories: unknown categories {bad}; "
                             f"expected names of {self.class_names}")
        object.__setattr__(self, "taper_categories", names)
        for name in ("max_angle_deg", "max_shift_mm", "noise_std_mm"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | AugmentConfig | None) -> AugmentConfig:
        """Build from a (Hydra) mapping; unknown keys raise."""
        if isinstance(values, AugmentConfig):
            return values
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"augment config: unknown key(s) {unknown}; expected some of {sorted(known)}")
        for key in ("scale", "taper", "taper_categories", "class_names"):
            if key in values and not isinstance(values[key], str):
                values[key] = tuple(values[key])
        return cls(**values)

    @classmethod
    def off(cls) -> AugmentConfig:
        """Every augmentation switched off."""
        return cls(deform=False, rotate=False, shift=False, noise=False)

    @property
    def any(self) -> bool:
        """Whether any augmentation is on."""
        return self.deform or self.rotate or self.shift or self.noise


def _uniform(shape: Sequence[int], low: float, high: float, generator: torch.Generator | None,
             like: torch.Tensor) -> torch.Tensor:
    u = torch.rand(*shape, generator=generator, dtype=torch.float64, device=generator.device if generator
                   is not None else like.device)
    return (low + (high - low) * u).to(dtype=like.dtype, device=like.device)


# ------------------------------------------------------------------------------------------ deformation


def deformed_size(size: torch.Tensor, scale: torch.Tensor, taper: torch.Tensor) -> torch.Tensor:
    """Metric size of the deformed box cage.

    Args:
        size: (..., 3) box extents (metres).
        scale: (..., 3) per-axis scale factors.
        taper: (...) taper strengths s (0: no taper).

    Returns:
        (..., 3) extents of the axis-aligned box of the deformed cage: ``size * scale`` with x and z
        multiplied by ``1 + max(s, 0)`` (the top face widens by 1 + s, the bottom face stays).
    """
    widen = 1.0 + taper.clamp_min(0.0)
    ones = torch.ones_like(widen)
    return size * scale * torch.stack([widen, ones, widen], dim=-1)


def box_cage_deform(points: torch.Tensor, R: torch.Tensor, T: torch.Tensor, size: torch.Tensor,
                    scale: torch.Tensor, taper: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Deform points with their object's box cage (scale per axis, then taper x and z along y).

    Args:
        points: (B, N, 3) metres, camera frame.
        R: (B, 3, 3) object-to-camera rotations.
        T: (B, 3) object centres (metres).
        size: (B, 3) metric box extents (metres).
        scale: (B, 3) per-axis scale factors (> 0).
        taper: (B,) taper strengths s; 0 means no taper (use 0 for categories that are not tapered).

    Returns:
        points: (B, N, 3) deformed points, camera frame.
        size: (B, 3) the deformed cage's extents (see :func:`deformed_size`).
    """
    points = check_vectors(points, "points")
    R = check_matrices(R, "R")
    if points.ndim != 3:
        raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
    B = points.shape[0]
    for name, t, shape in (("R", R, (B, 3, 3)), ("T", T, (B, 3)), ("size", size, (B, 3)),
                           ("scale", scale, (B, 3)), ("taper", taper, (B,))):
        if tuple(t.shape) != shape:
            raise ValueError(f"{name}: expected shape {shape} for B = {B}, got {tuple(t.shape)}")
    if bool((scale <= 0).any()):
        raise ValueError("scale: expected factors > 0")
    local = (points - T.unsqueeze(1)) @ R  # rows p^T R = (R^T p)^T: the object frame
    local = local * scale.unsqueeze(1)
    height = (size[:, 1] * scale[:, 1]).clamp_min(torch.finfo(points.dtype).tiny)  # (B,)
    ratio = ((local[..., 1] + 0.5 * height.unsqueeze(1)) / height.unsqueeze(1)).clamp(0.0, 1.0)
    factor = 1.0 + taper.unsqueeze(1) * ratio  # (B, N); y itself is left alone
    local = local * torch.stack([factor, torch.ones_like(factor), factor], dim=-1)
    out = local @ R.transpose(1, 2) + T.unsqueeze(1)
    return out, deformed_size(size, scale, taper)


def sample_deformation(category: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator | None = None,
                       dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Random cage parameters for a batch.

    Args:
        category: (B,) int64 class indices (into ``cfg.class_names``).
        cfg: the ranges.
        generator: optional torch generator.
        dtype: floating dtype of the result.

    Returns:
        scale: (B, 3) factors in U(cfg.scale); taper: (B,) s in U(cfg.taper) for the taper categories, else 0.
    """
    like = torch.empty(0, dtype=dtype, device=category.device)
    B = category.shape[0]
    scale = _uniform((B, 3), *cfg.scale, generator, like)
    s = _uniform((B,), *cfg.taper, generator, like)
    tapered = torch.tensor([cfg.class_names.index(n) for n in cfg.taper_categories], dtype=torch.int64,
                           device=category.device)
    on = (category.unsqueeze(-1) == tapered).any(-1)
    return scale, torch.where(on, s, torch.zeros_like(s))


# ------------------------------------------------------------------------------------------ rotation


def small_rotations(n: int, max_angle_deg: float, generator: torch.Generator | None = None,
                    dtype: torch.dtype = torch.float32,
                    device: torch.device | str | None = None) -> torch.Tensor:
    """Rotations ``Rz(c) Ry(b) Rx(a)`` with each angle in U(-max, max) degrees.

    Returns:
        (n, 3, 3) rotations.
    """
    like = torch.empty(0, dtype=torch.float64, device=device)
    angles = _uniform((n, 3), -math.radians(max_angle_deg), math.radians(max_angle_deg), generator, like)
    c, s = torch.cos(angles), torch.sin(angles)
    one, zero = torch.ones(n, dtype=torch.float64, device=like.device), torch.zeros(n, dtype=torch.float64,
                                                                                   device=like.device)
    rx = torch.stack([one, zero, zero, zero, c[:, 0], -s[:, 0], zero, s[:, 0], c[:, 0]], -1).reshape(n, 3, 3)
    ry = torch.stack([c[:, 1], zero, s[:, 1], zero, one, zero, -s[:, 1], zero, c[:, 1]], -1).reshape(n, 3, 3)
    rz = torch.stack([c[:, 2], -s[:, 2], zero, s[:, 2], c[:, 2], zero, zero, zero, one], -1).reshape(n, 3, 3)
    return (rz @ ry @ rx).to(dtype)


def rotate_about_centre(points: torch.Tensor, R: torch.Tensor, T: torch.Tensor,
                        dR: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotate samples about their object centre: ``P = dR (P - T) + T``, ``R = dR R``.

    Args:
        points: (B, N, 3); R: (B, 3, 3); T: (B, 3); dR: (B, 3, 3).

    Returns:
        points (B, N, 3), R (B, 3, 3).
    """
    centred = points - T.unsqueeze(1)
    return centred @ dR.transpose(1, 2) + T.unsqueeze(1), dR @ R


# ------------------------------------------------------------------------------------------ batches


def refresh_targets(batch: dict[str, Any]) -> dict[str, Any]:
    """Recompute the targets that follow the points and the pose (in place; returns the batch).

    Updates ``t_residual``, ``recon_target``, ``size_residual``, ``green`` and ``red`` from ``points``,
    ``labels``, ``R``, ``T``, ``size``, ``mean_size`` and ``symmetric`` (circular about y; a batch without it
    takes the NOCS rule on ``category`` and ``handle_visibility``).
    """
    t_res, recon, _ = point_targets(batch["points"], batch["labels"], batch["T"])
    has = batch["has_target"]
    batch["t_residual"] = torch.where(has.unsqueeze(-1), t_res, torch.zeros_like(t_res))
    batch["recon_target"] = torch.where(has[:, None, None], recon, torch.zeros_like(recon))
    batch["size_residual"] = torch.where(has.unsqueeze(-1), batch["size"] - batch["mean_size"],
                                         torch.zeros_like(batch["size"]))
    if batch["R"].shape[0]:
        if "symmetric" in batch:
            green, red = circular_vector_targets(batch["R"], batch["symmetric"])
        else:
            green, red = vector_targets(batch["R"], batch["category"] + 1, batch["handle_visibility"])
        batch["green"] = torch.where(has.unsqueeze(-1), green, torch.zeros_like(green))
        batch["red"] = torch.where(has.unsqueeze(-1), red, torch.zeros_like(red))
    return batch


def augment_batch(batch: Mapping[str, Any], cfg: AugmentConfig,
                  generator: torch.Generator | None = None) -> dict[str, Any]:
    """Augment a collated training batch; a new dict is returned, the input is not modified.

    Samples without a target (``has_target`` False) are left as they are. With every augmentation off the
    result holds the very same tensors as the input.

    Args:
        batch: keys of :func:`fsnet.data.components.points.make_object_sample`, stacked over B, plus
            ``handle_visibility (B,)``.
        cfg: which augmentations run.
        generator: optional torch generator (on the batch's device).

    Returns:
        The augmented batch.
    """
    out = dict(batch)
    if not cfg.any or out["points"].shape[0] == 0:
        return out
    R, T, size = out["R"], out["T"], out["size"]
    # The cut centre rides along as an extra point, so it stays where it is relative to the points.
    n = out["points"].shape[1]
    points = torch.cat([out["points"], out["centre"].unsqueeze(1)], dim=1)
    has = out["has_target"]
    B = points.shape[0]
    if cfg.deform:
        scale, taper = sample_deformation(out["category"], cfg, generator, points.dtype)
        new_points, new_size = box_cage_deform(points, R, T, size, scale, taper)
        points = torch.where(has[:, None, None], new_points, points)
        size = torch.where(has.unsqueeze(-1), new_size, size)
    if cfg.rotate:
        dR = small_rotations(B, cfg.max_angle_deg, generator, points.dtype, points.device)
        dR = torch.where(has[:, None, None], dR, torch.eye(3, dtype=dR.dtype, device=dR.device))
        points, R = rotate_about_centre(points, R, T, dR)
    if cfg.shift:
        m = cfg.max_shift_mm * DEPTH_UNIT_M
        d = _uniform((B, 3), -m, m, generator, points) * has.unsqueeze(-1)
        points, T = points + d.unsqueeze(1), T + d
    points, centre = points[:, :n], points[:, n]
    if cfg.noise:
        shape = points.shape
        noise = torch.randn(*shape, generator=generator, dtype=torch.float64,
                            device=generator.device if generator is not None else points.device)
        noise = noise.to(points) * (cfg.noise_std_mm * DEPTH_UNIT_M) * has[:, None, None]
        points = points + noise
    out.update(points=points, centre=centre, R=R, T=T, size=size)
    return refresh_targets(out)
