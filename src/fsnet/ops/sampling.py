"""Subsets and orders of points: farthest-point sampling, the pooling layers' choice, a Z-order curve."""

from __future__ import annotations

import torch
from torch import Tensor

from fsnet.ops.gather import gather_points

POOL_SAMPLING_MODES = ("random", "fps", "stride")
"""How a pooling layer chooses the points it keeps: ``random`` (a uniformly random subset per batch element,
as the reference; needs training mode), ``fps`` (farthest-point sampling; in eval mode it starts at the point
farthest from the centroid, which makes it independent of the point order; in training mode at a random
point), ``stride`` (every ``N // m``-th point in input order; free, deterministic, and a uniformly random
subset whenever the input points come in random order)."""


def farthest_point_sample(points: Tensor, m: int, start: Tensor | None = None) -> Tensor:
    """Farthest-point sampling.

    Args:
        points: (B, N, 3) any length unit.
        m: number of points to keep, 1 <= m <= N.
        start: (B,) index of the first point; default: the point farthest from the centroid, which makes
            the chosen set independent of the input order (up to exact distance ties).

    Returns:
        (B, m) long indices into N, in the order they were chosen.
    """
    b, n, _ = points.shape
    if start is None:
        centred = points - points.mean(dim=1, keepdim=True)
        start = (centred * centred).sum(-1).argmax(dim=1)
    chosen = torch.empty(b, m, dtype=torch.long, device=points.device)
    chosen[:, 0] = start
    min_d = torch.full((b, n), float("inf"), dtype=points.dtype, device=points.device)
    last = start
    for i in range(1, m):
        diff = points - gather_points(points, last.view(b, 1))
        torch.minimum(min_d, (diff * diff).sum(-1), out=min_d)
        last = min_d.argmax(dim=1)
        chosen[:, i] = last
    return chosen


def _spread_bits(x: Tensor) -> Tensor:
    """Insert two zero bits after each of the 10 low bits of x (for 3D Morton codes)."""
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


def spatial_order(points: Tensor) -> Tensor:
    """A permutation that visits the points along a Z-order (Morton) curve, so that consecutive points are
    close in space. Used only to order work; it does not change any result.

    Args:
        points: (B, N, 3) any length unit (quantised to 1024 steps of each axis's extent per batch element).

    Returns:
        (B, N) long permutation per batch element.
    """
    lo = points.amin(dim=1, keepdim=True)
    span = (points.amax(dim=1, keepdim=True) - lo).clamp_min(1e-12)
    q = ((points - lo) / span * 1023.0).long().clamp_(0, 1023)
    code = _spread_bits(q[..., 0]) | (_spread_bits(q[..., 1]) << 1) | (_spread_bits(q[..., 2]) << 2)
    return code.argsort(dim=1)


def pool_sample_indices(
    points: Tensor, m: int, mode: str, generator: torch.Generator | None = None, random_start: bool = False
) -> Tensor:
    """Which points a pooling layer keeps.

    Args:
        points: (B, N, 3) any length unit.
        m: number of points to keep, 1 <= m <= N.
        mode: one of :data:`POOL_SAMPLING_MODES`.
        generator: random source of ``random`` and of a random ``fps`` start (global RNG when None).
        random_start: ``fps`` only: start at a random point instead of the one farthest from the centroid.

    Returns:
        (B, m) long indices into N.
    """
    b, n, _ = points.shape
    if not 1 <= m <= n:
        raise ValueError(f"pool_sample_indices: expected 1 <= m <= N = {n}, got m={m}")
    if mode == "stride":
        idx = torch.arange(m, device=points.device) * n // m
        return idx.unsqueeze(0).expand(b, m).contiguous()
    if mode == "random":
        keys = torch.rand(b, n, generator=generator, device=points.device)
        return keys.argsort(dim=1)[:, :m]
    if mode == "fps":
        start = torch.randint(0, n, (b,), generator=generator, device=points.device) if random_start else None
        return farthest_point_sample(points, m, start=start)
    raise ValueError(f"pool sampling: expected one of {POOL_SAMPLING_MODES}, got {mode!r}")
