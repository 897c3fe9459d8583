"""Symmetry detection on meshes (fsnet.synth.model_symmetry): known symmetric and asymmetric shapes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fsnet.synth.model_symmetry import axis_rotation, find_symmetries
from fsnet.synth.shapes import revolve


def _half_turn(axis):
    return axis_rotation(np.eye(3)[axis], np.pi)


def test_surface_of_revolution_is_continuous_about_its_axis():
    # A cone-like solid: different top and bottom, so no half turn about x or z.
    part = revolve([(0.0, -0.5), (0.3, -0.5), (0.1, 0.5), (0.0, 0.5)], segments=64)
    sym = find_symmetries(part.vertices, part.faces)
    assert len(sym.continuous) == 1 and np.allclose(sym.continuous[0], [0.0, 1.0, 0.0])
    assert sym.discrete == ()


def test_cylinder_keeps_its_flip_next_to_the_continuous_axis():
    part = revolve([(0.0, -0.5), (0.3, -0.5), (0.3, 0.5), (0.0, 0.5)], segments=64)
    sym = find_symmetries(part.vertices, part.faces)
    assert [c.tolist() for c in sym.continuous] == [[0.0, 1.0, 0.0]]
    # Upside down is a symmetry too; of the half turns about horizontal axes only one is listed per
    # generator, the rest follow from the continuous axis.
    assert sym.discrete and all(np.allclose(R @ [0, 1, 0], [0, -1, 0]) for R in sym.discrete)


def test_box_with_three_distinct_sides_has_three_half_turns():
    box = trimesh.creation.box(extents=(0.6, 0.4, 0.2))
    sym = find_symmetries(box.vertices, box.faces)
    assert sym.continuous == ()
    got = sorted(tuple(np.round(R, 9).ravel()) for R in sym.discrete)
    assert got == sorted(tuple(np.round(_half_turn(a), 9).ravel()) for a in range(3))
    assert all(np.allclose(T[:3, 3], 0) and np.allclose(T[3], [0, 0, 0, 1]) for T in sym.discrete_4x4())


def test_cube_has_the_24_rotations():
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    assert len(find_symmetries(box.vertices, box.faces).discrete) == 23  # identity left out


def test_bump_off_centre_breaks_every_symmetry():
    box = trimesh.creation.box(extents=(0.6, 0.4, 0.2))
    bump = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    bump.apply_translation([0.2, 0.25, 0.03])
    mesh = trimesh.util.concatenate([box, bump])
    sym = find_symmetries(mesh.vertices, mesh.faces)
    assert not sym.is_symmetric


def test_tolerance_decides_near_symmetries():
    # A box whose +x end is taller (in y) than its -x end by 6 % of the diameter: the half turns that swap
    # the ends (about y and z) move a corner 3 % of the diameter off the surface, the one about x none.
    box = trimesh.creation.box(extents=(0.6, 0.4, 0.2))
    v = np.asarray(box.vertices).copy()
    d = np.linalg.norm([0.6, 0.4, 0.2])
    v[v[:, 0] > 0, 1] *= 1.0 + 0.06 * d / 0.4
    loose = find_symmetries(v, box.faces, tolerance=0.1)
    strict = find_symmetries(v, box.faces, tolerance=0.01)
    assert len(loose.discrete) == 3
    assert len(strict.discrete) == 1 and np.allclose(strict.discrete[0], _half_turn(0))
    with pytest.raises(ValueError, match="tolerance"):
        find_symmetries(v, box.faces, tolerance=0.0)
