"""PLY meshes as BOP stores its object models (``models/obj_XXXXXX.ply``, millimetres).

Written as ``binary_little_endian 1.0``: vertex ``x y z`` (float32), optional ``nx ny nz`` (float32) and
``red green blue`` (uchar), faces as ``vertex_indices`` lists (uchar count, int32 indices). The bytes are a
function of the arrays only, so identical models give identical files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fsnet.utils.atomic import atomic_write_bytes


def _float_array(values: np.ndarray, name: str, n: int | None) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = f"({n if n is not None else 'V'}, 3)"
        raise ValueError(f"{name}: expected a {want} array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None,
              colors: np.ndarray | None = None, comment: str | None = None) -> bytes:
    """The binary little-endian PLY file of a triangle mesh.

    Args:
        vertices: (V, 3) positions (BOP models: millimetres); stored as float32.
        faces: (F, 3) int vertex indices (counter-clockwise seen from outside).
        normals: optional (V, 3) unit vertex normals; stored as float32.
        colors: optional (V, 3) uint8 RGB vertex colours.
        comment: optional one-line header comment (ASCII).

    Returns:
        The file's bytes.
    """
    v = _float_array(vertices, "vertices", None)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise ValueError(f"faces: expected an int (F, 3) array, got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces: indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    columns = [v]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
        columns.append(_float_array(normals, "normals", len(v)))
    if colors is not None:
        c = np.asarray(colors)
        if c.shape != (len(v), 3) or c.dtype != np.uint8:
            raise ValueError(f"colors: expected a ({len(v)}, 3) uint8 array, got {c.dtype} {c.shape}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        columns.append(c)
    if comment is not None and ("\n" in comment or not comment.isascii()):
        raise ValueError(f"comment: expected one line of ASCII text, got {comment!r}")

    vert = np.empty(len(v), dtype=fields)
    names = [name for name, _ in fields]
    for k, col in enumerate(np.concatenate([np.asarray(c, dtype=np.float64) for c in columns], axis=1).T):
        vert[names[k]] = col  # colours are exact in float64, so one concatenation serves every column
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    header = ["ply", "format binary_little_endian 1.0"]
    if comment:
        header.append(f"comment {comment}")
    header.append(f"element vertex {len(v)}")
    header += [f"property {'float' if t == '<f4' else 'uchar'} {name}" for name, t in fields]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()


def write_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None,
              colors: np.ndarray | None = None, comment: str | None = None) -> Path:
    """Write a mesh as a binary little-endian PLY file, atomically (see :func:`ply_bytes`)."""
    return atomic_write_bytes(path, ply_bytes(vertices, faces, normals, colors, comment))
