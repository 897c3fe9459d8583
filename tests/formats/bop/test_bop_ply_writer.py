"""Writing PLY models (fsnet.formats.bop.ply): binary little-endian, readable by another reader, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fsnet.formats.bop.ply import ply_bytes, write_ply


def _mesh():
    m = trimesh.creation.icosphere(subdivisions=1, radius=50.0)
    return np.asarray(m.vertices), np.asarray(m.faces), np.asarray(m.vertex_normals)


def test_written_model_reads_back_with_trimesh(tmp_path):
    v, f, n = _mesh()
    path = write_ply(tmp_path / "obj_000001.ply", v, f, normals=n, comment="obj_id 1")
    data = path.read_bytes()
    header = data[: data.index(b"end_header\n")].decode("ascii")
    assert header.startswith("ply\nformat binary_little_endian 1.0\ncomment obj_id 1\n")
    assert f"element vertex {len(v)}" in header and f"element face {len(f)}" in header
    assert "property list uchar int vertex_indices" in header and "property float nx" in header
    back = trimesh.load(path, process=False)
    np.testing.assert_allclose(back.vertices, v.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_array_equal(back.faces, f)
    np.testing.assert_allclose(back.vertex_normals, n, atol=1e-6)


def test_colours_and_determinism(tmp_path):
    v, f, _ = _mesh()
    colors = (np.arange(3 * len(v)) % 256).reshape(-1, 3).astype(np.uint8)
    a = ply_bytes(v, f, colors=colors)
    assert a == ply_bytes(v.copy(), f.copy(), colors=colors.copy())
    assert b"property uchar red" in a and b"property float nx" not in a
    back = trimesh.load(write_ply(tmp_path / "c.ply", v, f, colors=colors), process=False)
    np.testing.assert_array_equal(back.visual.vertex_colors[:, :3], colors)


@pytest.mark.parametrize("bad", [
    dict(vertices=np.zeros((3, 2)), faces=np.zeros((1, 3), int)),
    dict(vertices=np.full((3, 3), np.nan), faces=np.zeros((1, 3), int)),
    dict(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 3]])),
    dict(vertices=np.zeros((3, 3)), faces=np.zeros((1, 3)), ),
    dict(vertices=np.zeros((3, 3)), faces=np.zeros((1, 3), int), normals=np.zeros((2, 3))),
    dict(vertices=np.zeros((3, 3)), faces=np.zeros((1, 3), int), colors=np.zeros((3, 3))),
])
def test_bad_arrays_are_refused(bad):
    with pytest.raises(ValueError):
        ply_bytes(**bad)
