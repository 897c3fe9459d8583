"""Points on a triangle mesh's surface: a deterministic grid that covers every face (symmetry tests: no surface
point far from a sample) and a fixed-size sample even by area (the model points ICP fits,
:mod:`fsnet.geometry.icp`)."""

from __future__ import annotations

import numpy as np


def surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on every face, no farther than about ``spacing`` apart (a barycentric grid per face, so the
    sample is deterministic), plus the vertices. (N, 3) float64."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces, dtype=np.int64)]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    steps = np.maximum(np.ceil(edges / spacing).astype(np.int64), 1)
    out = [v]
    for n in np.unique(steps):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        w = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=1) / n  # (P, 3) barycentric
        sel = tri[steps == n]  # (F_n, 3, 3)
        out.append(np.einsum("pk,fkc->fpc", w, sel).reshape(-1, 3))
    return np.concatenate(out)


def surface_points(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``count`` points spread evenly over the surface by area (not by vertex or face density): faces drawn with
    probability proportional to their area, a uniform point on each.

    Args:
        vertices: (V, 3) any unit.
        faces: (F, 3) vertex indices.
        count: points returned.
        seed: the draw's random seed (the same mesh and seed give the same points).

    Returns:
        (count, 3) float64, the vertices' unit.
    """
    if count < 1:
        raise ValueError(f"surface_points: expected a count >= 1, got {count}")
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        raise ValueError("surface_points: the mesh has no surface (every face is degenerate)")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0  # fold the unit square's far half back onto the triangle
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    a, b, c = tri[face, 0], tri[face, 1], tri[face, 2]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)
