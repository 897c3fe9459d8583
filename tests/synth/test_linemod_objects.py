"""The procedural LINEMOD-like objects (fsnet.synth.linemod_objects): ids, sizes, shapes, symmetries."""

from __future__ import annotations

import numpy as np
import pytest

from fsnet.formats.bop.models_info import max_pairwise_distance
from fsnet.synth.linemod_objects import LINEMOD_OBJECT_IDS, LINEMOD_OBJECTS, make_linemod_object
from fsnet.synth.model_symmetry import find_symmetries


@pytest.fixture(scope="module")
def objects():
    return {i: make_linemod_object(i) for i in LINEMOD_OBJECT_IDS}


def test_ids_names_and_true_sizes(objects):
    assert LINEMOD_OBJECT_IDS == (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15)
    assert (LINEMOD_OBJECTS[10].name, LINEMOD_OBJECTS[11].name) == ("eggbox", "glue")
    for i, m in objects.items():
        assert m.name == m.category == f"obj_{i:06d}" and m.object_id == i and m.split is None
        assert m.mesh.is_watertight
        assert np.linalg.norm(m.mesh.extents) == pytest.approx(1.0)  # normalised like every model
        diameter_mm = 1000.0 * m.size_m * max_pairwise_distance(m.mesh.vertices)
        assert diameter_mm == pytest.approx(LINEMOD_OBJECTS[i].diameter_mm)
    with pytest.raises(ValueError, match="LINEMOD"):
        make_linemod_object(3)


def test_shapes_are_distinct(objects):
    # Sorted extents ratios differ between every pair: no two objects are the same box at another size.
    shapes = {i: np.sort(m.mesh.extents) for i, m in objects.items()}
    ids = list(shapes)
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            assert np.abs(shapes[ids[a]] - shapes[ids[b]]).max() > 0.01, (ids[a], ids[b])


def test_only_eggbox_and_glue_are_symmetric(objects):
    found = {i: find_symmetries(m.mesh.vertices, m.mesh.faces) for i, m in objects.items()}
    assert [i for i, s in found.items() if s.is_symmetric] == [10, 11]
    egg, glue = found[10], found[11]
    assert egg.continuous == () and len(egg.discrete) == 1
    assert np.allclose(egg.discrete[0], np.diag([-1.0, 1.0, -1.0]))  # a half turn about y
    assert glue.discrete == () and [c.tolist() for c in glue.continuous] == [[0.0, 1.0, 0.0]]
