"""A model's mesh as the renderer takes it: unindexed parts with crease-aware normals and face labels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsnet.synth.scene import PlacedObject

HANDLE_LABEL = 1
"""``face_label`` of mug handle faces in the renderer."""


@dataclass(frozen=True, eq=False)
class RenderPart:
    """One part of a model, unindexed (3 vertices per face) so creases keep their own normals."""

    part: int
    vertices: np.ndarray  # (3F, 3) model coordinates
    faces: np.ndarray  # (F, 3)
    normals: np.ndarray | None  # (3F, 3) or None (flat shading)
    labels: np.ndarray  # (F,) int32, HANDLE_LABEL on handle faces


def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    owner = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(len(owner), dtype=np.int64) - (np.cumsum(counts) - counts)[owner]
    return owner, local


def crease_normals(vertices: np.ndarray, faces: np.ndarray, angle_deg: float) -> np.ndarray:
    """Per-corner normals: the area-weighted mean of the normals of faces around the corner's vertex that
    lie within ``angle_deg`` of the corner's own face (so sharp edges stay sharp).

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int vertex indices.
        angle_deg: crease angle, degrees.

    Returns:
        (F, 3, 3) float64 unit normals of every face corner (zero for degenerate faces).
    """
    v = np.asarray(vertices, dtype=np.float64)[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # length = twice the area
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    unit = np.divide(fn, length, out=np.zeros_like(fn), where=length > 0)
    vc = np.asarray(faces, dtype=np.int64).reshape(-1)
    fc = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(vc, kind="stable")
    sv = vc[order]
    start = np.searchsorted(sv, sv, side="left")
    size = np.searchsorted(sv, sv, side="right") - start
    # Every (corner, corner sharing its vertex) pair.
    owner_pos, local = _expand(size)
    owner, partner = order[owner_pos], order[start[owner_pos] + local]
    close = np.einsum("ij,ij->i", unit[fc[owner]], unit[fc[partner]]) >= np.cos(np.deg2rad(angle_deg)) - 1e-9
    acc = np.zeros((len(vc), 3))
    np.add.at(acc, owner[close], fn[fc[partner[close]]])
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0).reshape(-1, 3, 3)


def model_parts(obj: PlacedObject, smooth: bool, crease_angle_deg: float) -> list[RenderPart]:
    """The render parts of an object's mesh (one per part index, in order)."""
    verts = np.asarray(obj.mesh.vertices, dtype=np.float64)
    faces = np.asarray(obj.mesh.faces, dtype=np.int64)
    corners = verts[faces]  # (F, 3, 3)
    normals = crease_normals(verts, faces, crease_angle_deg) if smooth else None
    handle = np.zeros(len(faces), dtype=np.int32)
    if "handle" in obj.part_names:
        handle[obj.face_parts == obj.part_names.index("handle")] = HANDLE_LABEL
    parts = []
    for k in range(len(obj.part_names)):
        sel = np.flatnonzero(obj.face_parts == k)
        if not len(sel):
            continue
        parts.append(RenderPart(k, corners[sel].reshape(-1, 3), np.arange(3 * len(sel)).reshape(-1, 3),
                           None if normals is None else normals[sel].reshape(-1, 3), handle[sel]))
    return parts
