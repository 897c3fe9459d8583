"""PLY reading: both encodings BOP uses, every property kind fsnet takes, polygons, and clear errors."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from bop_tiny import box_mesh, ply_ascii, ply_binary
from fsnet.formats.bop import read_ply


def test_binary_and_ascii_models_give_the_vertices_faces_and_attributes_written(tmp_path):
    v, f = box_mesh((60.0, 40.0, 50.0))
    (tmp_path / "b.ply").write_bytes(ply_binary(v, f))
    (tmp_path / "a.ply").write_text(ply_ascii(v, f))
    binary, text = read_ply(tmp_path / "b.ply"), read_ply(tmp_path / "a.ply")
    np.testing.assert_array_equal(binary.vertices, v.astype(np.float32))  # stored as float
    np.testing.assert_array_equal(text.vertices, v)                     # stored as double
    np.testing.assert_array_equal(binary.faces, f)
    np.testing.assert_array_equal(text.faces, f)
    np.testing.assert_allclose(binary.normals, v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-6)
    assert binary.colors.tolist() == [[200, 100, 50]] * 8 and binary.colors.dtype == np.uint8
    assert text.normals is None and text.colors is None
    assert binary.texture_file == "none.png" and text.texture_file is None


def test_polygons_become_fans_texture_coordinates_and_extra_elements_are_read(tmp_path):
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
              b"property float z\nproperty float texture_u\nproperty float texture_v\n"
              b"element face 2\nproperty list uchar uint vertex_indices\nproperty uchar flags\n"
              b"element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n")
    verts = np.arange(25, dtype=np.float32).reshape(5, 5)
    body = verts.tobytes() + struct.pack("<B4IB", 4, 0, 1, 2, 3, 7) + struct.pack("<B3IB", 3, 1, 2, 4, 0)
    body += struct.pack("<2i", 0, 4)
    (tmp_path / "m.ply").write_bytes(header + body)
    mesh = read_ply(tmp_path / "m.ply")
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 2, 4]]
    np.testing.assert_array_equal(mesh.texcoords, verts[:, 3:])


def test_big_endian_and_unequal_binary_lists_read_row_by_row(tmp_path):
    header = (b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
              b"property double z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n")
    verts = np.arange(12, dtype=">f8")
    body = verts.tobytes() + struct.pack(">B3i", 3, 0, 1, 2) + struct.pack(">B4i", 4, 0, 1, 2, 3)
    (tmp_path / "m.ply").write_bytes(header + body)
    mesh = read_ply(tmp_path / "m.ply")
    np.testing.assert_array_equal(mesh.vertices, np.arange(12.0).reshape(4, 3))
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 3]]


@pytest.mark.parametrize(("content", "message"), [
    (b"solid stl\n", "not a PLY file"),
    (b"ply\nformat binary_middle_endian 1.0\nend_header\n", "format"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
     "x, y, z"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 3\n", "file ends"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n",
     "out of range"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\0" * 12, "file ends"),
])
def test_malformed_files_are_refused_naming_the_file(tmp_path, content, message):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message) as err:
        read_ply(path)
    assert str(path) in str(err.value)
    with pytest.raises(FileNotFoundError, match="missing"):
        read_ply(tmp_path / "none.ply")
