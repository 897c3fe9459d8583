"""The normalised object models (``obj_models/real_{split}/<model_name>.obj``, Wavefront OBJ)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_obj_vertices(path: str | Path) -> np.ndarray:
    """Vertices of a Wavefront .obj file: (V, 3) float64 model coordinates (only ``v`` lines are read)."""
    path = Path(path)
    rows = []
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith("v "):
                rows.append(line.split()[1:4])
    try:
        vertices = np.asarray(rows, dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"{path}: malformed vertex line ({err})") from None
    if vertices.ndim != 2 or vertices.shape[0] == 0 or vertices.shape[1] != 3:
        raise ValueError(f"{path}: no vertices found")
    if not np.isfinite(vertices).all():
        raise ValueError(f"{path}: non-finite vertex coordinates")
    return vertices


def obj_extents(path: str | Path) -> np.ndarray:
    """Axis-aligned bounding-box extents ``max - min`` of an .obj model: (3,) float64 model units."""
    vertices = read_obj_vertices(path)
    return vertices.max(axis=0) - vertices.min(axis=0)
