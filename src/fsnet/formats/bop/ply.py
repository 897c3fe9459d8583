"""PLY meshes as BOP distributes its object models (``models/obj_XXXXXX.ply``, millimetres).

Reading handles the two encodings BOP data sets use, ``ascii`` and ``binary_little_endian`` (big endian too,
for completeness): any elements, scalar and list properties of every PLY type. What fsnet takes from a model
is :class:`PlyMesh`: vertex positions, and where present normals (``nx ny nz``), colours (``red green blue``)
and texture coordinates (``texture_u texture_v`` or ``s t``), and the faces (``vertex_indices`` or
``vertex_index`` lists; polygons are split into triangle fans).

Writing (:func:`write_ply`) produces ``binary_little_endian 1.0``: vertex ``x y z`` (float32), optional
``nx ny nz`` (float32) and ``red green blue`` (uchar), faces as ``vertex_indices`` lists (uchar count, int32
indices). The bytes are a function of the arrays only, so identical models give identical files.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fsnet.utils.atomic import atomic_write_bytes

PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
"""PLY scalar type names -> numpy type codes (without byte order)."""

FORMATS: dict[str, str] = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
"""PLY encodings -> numpy byte order ('' for text)."""

FACE_LISTS: tuple[str, ...] = ("vertex_indices", "vertex_index")
TEXCOORDS: tuple[tuple[str, str], ...] = (("texture_u", "texture_v"), ("s", "t"), ("u", "v"))


@dataclass(frozen=True)
class PlyProperty:
    """One property of an element: ``dtype`` its numpy type code; for a list, ``count_dtype`` the type of
    the length prefix (None for a scalar)."""

    name: str
    dtype: str
    count_dtype: str | None = None


@dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    properties: tuple[PlyProperty, ...]


@dataclass(frozen=True)
class PlyMesh:
    """A triangle mesh read from a PLY file, in the file's units (BOP: millimetres).

    Attributes:
        vertices: (N, 3) float64 x, y, z.
        faces: (F, 3) int64 vertex indices (polygons split into fans; (0, 3) for a point cloud).
        normals: (N, 3) float64, or None.
        colors: (N, 3) uint8 RGB, or None.
        texcoords: (N, 2) float64 (u, v), or None.
        comments: the header's ``comment`` lines (BOP names the texture there: ``TextureFile x.png``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    texcoords: np.ndarray | None = None
    comments: tuple[str, ...] = field(default_factory=tuple)

    @property
    def texture_file(self) -> str | None:
        """The texture image named by a ``comment TextureFile <name>`` line, or None."""
        for line in self.comments:
            parts = line.split(None, 1)
            if len(parts) == 2 and parts[0] == "TextureFile":
                return parts[1].strip()
        return None


def _parse_header(data: bytes, path: Path) -> tuple[str, list[PlyElement], list[str], int]:
    """(format, elements, comments, offset of the body) of a PLY file's bytes."""
    match = re.search(rb"end_header[ \t]*(\r\n|\n|\r)", data)
    if not data.startswith(b"ply") or match is None:
        raise ValueError(f"{path}: not a PLY file (expected 'ply' ... 'end_header')")
    lines = data[:match.start()].decode("ascii", errors="replace").splitlines()
    fmt, elements, comments = None, [], []
    props: list[PlyProperty] = []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] == "obj_info":
            continue
        if words[0] == "comment":
            comments.append(line.split(None, 1)[1] if len(words) > 1 else "")
        elif words[0] == "format":
            if len(words) < 2 or words[1] not in FORMATS:
                raise ValueError(f"{path}: header line {number}: format {words[1:]}, expected one of "
                                 f"{tuple(FORMATS)}")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise ValueError(f"{path}: header line {number}: expected 'element <name> <count>', got {line!r}")
            props = []
            elements.append(PlyElement(words[1], int(words[2]), ()))
        elif words[0] == "property":
            if not elements:
                raise ValueError(f"{path}: header line {number}: property before any element")
            if len(words) == 5 and words[1] == "list" and words[2] in PLY_TYPES and words[3] in PLY_TYPES:
                props.append(PlyProperty(words[4], PLY_TYPES[words[3]], PLY_TYPES[words[2]]))
            elif len(words) == 3 and words[1] in PLY_TYPES:
                props.append(PlyProperty(words[2], PLY_TYPES[words[1]]))
            else:
                raise ValueError(f"{path}: header line {number}: unsupported property {line!r}")
            elements[-1] = PlyElement(elements[-1].name, elements[-1].count, tuple(props))
        else:
            raise ValueError(f"{path}: header line {number}: unknown keyword {words[0]!r}")
    if fmt is None:
        raise ValueError(f"{path}: header has no 'format' line")
    return fmt, elements, comments, match.end()


def _read_ascii(text: list[bytes], start: int, element: PlyElement, path: Path) -> tuple[dict, int]:
    """Columns of an element from whitespace-separated lines; returns them and the next line index."""
    columns: dict[str, list] = {p.name: [] for p in element.properties}
    for row in range(element.count):
        if start + row >= len(text):
            raise ValueError(f"{path}: element {element.name!r}: file ends at row {row} of {element.count}")
        words = text[start + row].split()
        pos = 0
        try:
            for prop in element.properties:
                if prop.count_dtype is None:
                    columns[prop.name].append(float(words[pos]))
                    pos += 1
                else:
                    n = int(words[pos])
                    columns[prop.name].append([float(w) for w in words[pos + 1: pos + 1 + n]])
                    if len(columns[prop.name][-1]) != n:
                        raise IndexError
                    pos += 1 + n
        except (IndexError, ValueError):
            raise ValueError(f"{path}: element {element.name!r} row {row}: expected the values of "
                             f"{[p.name for p in element.properties]}, got {words!r}") from None
    out = {}
    for prop in element.properties:
        values = columns[prop.name]
        out[prop.name] = (np.asarray(values, dtype=prop.dtype) if prop.count_dtype is None
                          else [np.asarray(v, dtype=prop.dtype) for v in values])
    return out, start + element.count


def _read_binary(data: bytes, offset: int, element: PlyElement, order: str, path: Path) -> tuple[dict, int]:
    """Columns of an element from binary data; returns them and the offset after the element."""
    props = element.properties
    if all(p.count_dtype is None for p in props):
        dtype = np.dtype([(p.name, order + p.dtype) for p in props])
        end = offset + dtype.itemsize * element.count
        if end > len(data):
            raise ValueError(f"{path}: element {element.name!r}: file ends inside its {element.count} rows")
        table = np.frombuffer(data, dtype=dtype, count=element.count, offset=offset)
        return {p.name: table[p.name].astype(p.dtype) for p in props}, end
    # A single list property with equal lengths (triangle faces) reads as one table; else row by row.
    if len(props) == 1 and element.count:
        prop = props[0]
        count_dt = np.dtype(order + prop.count_dtype)
        if offset + count_dt.itemsize > len(data):
            raise ValueError(f"{path}: element {element.name!r}: file ends before its first row")
        n = int(np.frombuffer(data, dtype=count_dt, count=1, offset=offset)[0])
        row_dt = np.dtype([("n", count_dt), ("v", order + prop.dtype, (n,))])
        end = offset + row_dt.itemsize * element.count
        if end <= len(data):
            table = np.frombuffer(data, dtype=row_dt, count=element.count, offset=offset)
            if bool((table["n"] == n).all()):
                return {prop.name: table["v"].astype(prop.dtype).reshape(element.count, n)}, end
    columns: dict[str, list] = {p.name: [] for p in props}
    try:
        for _ in range(element.count):
            for prop in props:
                if prop.count_dtype is None:
                    dt = np.dtype(order + prop.dtype)
                    columns[prop.name].append(np.frombuffer(data, dt, 1, offset)[0])
                    offset += dt.itemsize
                else:
                    cdt, vdt = np.dtype(order + prop.count_dtype), np.dtype(order + prop.dtype)
                    n = int(np.frombuffer(data, cdt, 1, offset)[0])
                    offset += cdt.itemsize
                    columns[prop.name].append(np.frombuffer(data, vdt, n, offset).astype(prop.dtype))
                    offset += vdt.itemsize * n
    except ValueError:  # np.frombuffer past the end
        raise ValueError(f"{path}: element {element.name!r}: file ends inside its {element.count} rows") from None
    out = {p.name: (np.asarray(columns[p.name], dtype=p.dtype) if p.count_dtype is None else columns[p.name])
           for p in props}
    return out, offset


def _triangles(faces: np.ndarray | list, n_vertices: int, path: Path) -> np.ndarray:
    """(F, 3) int64 triangles from face index lists (fans for polygons); indices checked."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        rows = [faces]
    else:
        rows = [np.asarray(f, dtype=np.int64).reshape(1, -1) for f in faces]
    tris = []
    for block in rows:
        k = block.shape[1]
        if k < 3:
            raise ValueError(f"{path}: a face with {k} vertices (expected at least 3)")
        for j in range(1, k - 1):
            tris.append(block[:, [0, j, j + 1]].astype(np.int64))
    out = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    if out.size and (out.min() < 0 or out.max() >= n_vertices):
        raise ValueError(f"{path}: face vertex index out of range 0..{n_vertices - 1} "
                         f"(got {int(out.min())}..{int(out.max())})")
    return out


def read_ply(path: str | Path) -> PlyMesh:
    """Read a PLY mesh (ascii or binary).

    Args:
        path: the ``.ply`` file.

    Returns:
        The mesh, in the file's units.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a PLY file, a malformed header or body, no ``vertex`` element with x, y, z, or
            face indices out of range (the message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file missing")
    data = path.read_bytes()
    fmt, elements, comments, offset = _parse_header(data, path)
    values: dict[str, dict] = {}
    if fmt == "ascii":
        text = [line for line in data[offset:].splitlines() if line.strip()]
        pos = 0
        for element in elements:
            values[element.name], pos = _read_ascii(text, pos, element, path)
    else:
        for element in elements:
            values[element.name], offset = _read_binary(data, offset, element, FORMATS[fmt], path)
    vertex = values.get("vertex")
    if vertex is None or not all(k in vertex for k in "xyz"):
        raise ValueError(f"{path}: expected a 'vertex' element with properties x, y, z")
    vertices = np.stack([vertex[k] for k in "xyz"], axis=1).astype(np.float64)
    if not np.isfinite(vertices).all():
        raise ValueError(f"{path}: vertex coordinates hold NaN or infinite values")
    normals = (np.stack([vertex[k] for k in ("nx", "ny", "nz")], axis=1).astype(np.float64)
               if all(k in vertex for k in ("nx", "ny", "nz")) else None)
    colors = (np.stack([vertex[k] for k in ("red", "green", "blue")], axis=1).astype(np.uint8)
              if all(k in vertex for k in ("red", "green", "blue")) else None)
    texcoords = None
    for u, v in TEXCOORDS:
        if u in vertex and v in vertex:
            texcoords = np.stack([vertex[u], vertex[v]], axis=1).astype(np.float64)
            break
    faces = np.zeros((0, 3), dtype=np.int64)
    face = values.get("face")
    if face is not None:
        key = next((k for k in FACE_LISTS if k in face), None)
        if key is None:
            raise ValueError(f"{path}: the 'face' element has none of the list properties {FACE_LISTS}")
        faces = _triangles(face[key], len(vertices), path)
    return PlyMesh(vertices, faces, normals, colors, texcoords, tuple(comments))


# ------------------------------------------------------------------------------------------------ writing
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
