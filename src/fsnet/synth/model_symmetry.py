"""Rotational symmetries of a mesh, found by testing candidate rotations against the mesh itself.

Candidates are rotations about the model's x, y and z axes through the origin (the bounding-box centre of a
normalised model): a continuous symmetry about an axis when every test angle maps the mesh onto itself, else
discrete rotations by 360 / n degrees (n = 2, 3, 4, 6), closed under composition. A rotation maps the mesh
onto itself when every vertex and face centre lands within ``tolerance x diameter`` of a dense, deterministic
sample of the surface. The result is what BOP's
``models_info.json`` stores (``symmetries_discrete`` as 4 x 4 transforms, ``symmetries_continuous`` as axis
and offset), for :class:`fsnet.formats.bop.models_info.ModelInfo`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fsnet.formats.bop.models_info import max_pairwise_distance
from fsnet.geometry.surface import surface_samples

AXES: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
DISCRETE_ORDERS: tuple[int, ...] = (2, 3, 4, 6)
CONTINUOUS_TEST_DEG: tuple[float, ...] = (17.0, 61.0, 113.0, 167.0, 229.0, 307.0)
"""Angles a continuous symmetry must survive (no two of them multiples of a common 360 / n, n <= 6)."""
DEFAULT_TOLERANCE = 0.01
"""Largest distance of a mapped point from the surface, as a fraction of the diameter."""


@dataclass(frozen=True)
class Symmetries:
    """Rotational symmetries of a model.

    Attributes:
        discrete: (3, 3) rotations (identity left out) mapping the model onto itself.
        continuous: unit axes (3,) through the origin about which every rotation maps it onto itself.
    """

    discrete: tuple[np.ndarray, ...] = ()
    continuous: tuple[np.ndarray, ...] = ()

    @property
    def is_symmetric(self) -> bool:
        return bool(self.discrete or self.continuous)

    def discrete_4x4(self) -> list[np.ndarray]:
        """The discrete rotations as (4, 4) transforms (zero translation: the axes pass the origin)."""
        out = []
        for R in self.discrete:
            T = np.eye(4)
            T[:3, :3] = R
            out.append(T)
        return out

    def continuous_axes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(axis, offset)`` pairs of the continuous symmetries (offset zero: the axes pass the origin)."""
        return [(a, np.zeros(3)) for a in self.continuous]


def axis_rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about a unit axis, entries within 1e-12 of an integer rounded to it (so that half and
    quarter turns are exact)."""
    x, y, z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    R = np.eye(3) + np.sin(angle_rad) * K + (1.0 - np.cos(angle_rad)) * (K @ K)
    snapped = np.round(R)
    return np.where(np.abs(R - snapped) < 1e-12, snapped, R) + 0.0


class SymmetryTester:
    """Tests rotations against one mesh.

    Args:
        vertices: (V, 3) mesh vertices (any unit).
        faces: (F, 3) vertex indices.
        tolerance: largest surface distance of a mapped point, fraction of the diameter.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, tolerance: float = DEFAULT_TOLERANCE):
        if not 0 < tolerance < 0.5:
            raise ValueError(f"tolerance: expected a fraction of the diameter in (0, 0.5), got {tolerance}")
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        self.diameter = max_pairwise_distance(v)
        self.limit = tolerance * self.diameter
        # Grid spacing = the tolerance: every surface point lies within 0.58 x tolerance of a sample, so a
        # point within 0.42 x tolerance of the surface always passes and one beyond the tolerance never does.
        self._tree = cKDTree(surface_samples(v, f, self.limit))
        self._probes = np.concatenate([v, v[f].mean(axis=1)])

    def maps_onto_itself(self, R: np.ndarray) -> bool:
        """Whether the rotation ``R`` (3, 3) about the origin maps the mesh onto itself."""
        dist, _ = self._tree.query(self._probes @ np.asarray(R).T, distance_upper_bound=2 * self.limit)
        return bool(np.all(dist <= self.limit))


def _close_group(generators: list[np.ndarray], limit: int = 48) -> list[np.ndarray]:
    """Every product of the generators (identity included), deduplicated."""
    group = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier and len(group) < limit:
        new = []
        for A in frontier:
            for G in generators:
                P = np.round(G @ A, 12) + 0.0
                if not any(np.allclose(P, Q, atol=1e-9) for Q in group):
                    group.append(P)
                    new.append(P)
        frontier = new
    return group


def find_symmetries(vertices: np.ndarray, faces: np.ndarray,
                    tolerance: float = DEFAULT_TOLERANCE) -> Symmetries:
    """The rotational symmetries of a mesh about its coordinate axes (see the module docstring).

    Args:
        vertices: (V, 3) mesh vertices; the candidate axes pass through the origin.
        faces: (F, 3) vertex indices.
        tolerance: largest surface distance of a mapped point, fraction of the diameter.

    Returns:
        The continuous axes, and the discrete rotations that are not rotations about a continuous axis.
    """
    tester = SymmetryTester(vertices, faces, tolerance)
    axes = [np.array(a) for a in AXES]
    continuous = [a for a in axes
                  if all(tester.maps_onto_itself(axis_rotation(a, np.radians(d))) for d in CONTINUOUS_TEST_DEG)]
    generators = []
    for a in axes:
        if any(a @ c > 0.5 for c in continuous):
            continue
        for n in sorted(DISCRETE_ORDERS, reverse=True):  # the largest order generates the smaller ones
            R = axis_rotation(a, 2.0 * np.pi / n)
            if tester.maps_onto_itself(R):
                generators.append(R)
                break
    discrete = []
    for R in _close_group(generators)[1:]:
        about_continuous = any(np.allclose(R @ c, c, atol=1e-9) for c in continuous)
        if not about_continuous and tester.maps_onto_itself(R):
            discrete.append(R)
    return Symmetries(tuple(discrete), tuple(continuous))
