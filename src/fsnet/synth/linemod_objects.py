"""Procedural stand-ins for the 13 LINEMOD objects of the papers (instance-level, fixed shapes).

Each object id of the LINEMOD subset (1 2 4 5 6 8 9 10 11 12 13 14 15) gets one fixed model built from
closed primitive shells (:mod:`fsnet.synth.shapes`), with LINEMOD's name and diameter, so that a
config written for real LM data and the synthetic default agree on ids. The shapes are clearly distinct and,
like LM, all but two have no rotational symmetry: 10 (``eggbox``, a tray with 2 x 3 egg domes) is unchanged
by a half turn about y, 11 (``glue``, a surface of revolution) by any rotation about y. Models are y up
with the front toward +z and, as every model, normalised (bounding box centred, diagonal 1); the true size
is ``ShapeModel.size_m``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from fsnet.formats.bop.models_info import max_pairwise_distance
from fsnet.formats.bop.paths import model_name
from fsnet.synth.shapes import (
    CATEGORY_BUILDERS,
    Part,
    ShapeModel,
    assemble,
    convex_part,
    normalise_mesh,
    revolve,
    rounded_box,
    sweep_tube,
)

LINEMOD_OBJECT_IDS: tuple[int, ...] = (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15)
"""The 13 objects of the LINEMOD papers (3, the bowl, and 7, the cup, left out)."""

# ------------------------------------------------------------------------------------------- primitives


def _ellipsoid(radii: Sequence[float], centre: Sequence[float], name: str = "body") -> Part:
    unit = trimesh.creation.icosphere(subdivisions=2).vertices
    return convex_part(unit * np.asarray(radii) + np.asarray(centre), name)


def _align_y(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking +y onto the unit vector ``direction``."""
    y = np.array([0.0, 1.0, 0.0])
    d = direction / np.linalg.norm(direction)
    axis = np.cross(y, d)
    s, c = np.linalg.norm(axis), float(y @ d)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _solid_along(profile: Sequence[tuple[float, float]], start: Sequence[float], end: Sequence[float],
                 name: str = "body", segments: int = 32) -> Part:
    """A solid of revolution whose profile (r, s), s in [0, 1] of the length, runs from ``start`` to
    ``end``."""
    p0, p1 = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    length = float(np.linalg.norm(p1 - p0))
    part = revolve([(r, s * length) for r, s in profile], segments=segments, name=name)
    return Part(name, part.vertices @ _align_y(p1 - p0).T + p0, part.faces)


def _cylinder(start: Sequence[float], end: Sequence[float], radius: float, name: str = "body",
              segments: int = 32) -> Part:
    return _solid_along([(0.0, 0.0), (radius, 0.0), (radius, 1.0), (0.0, 1.0)], start, end, name, segments)


def _tube(points: Sequence[Sequence[float]], radius: float, name: str = "body", samples: int = 24) -> Part:
    """A round tube along the quadratic B-spline through ``points`` (a smooth bend), closed by caps."""
    ctrl = np.asarray(points, dtype=np.float64)
    t = np.linspace(0.0, 1.0, samples)[:, None]
    if len(ctrl) == 3:
        path = (1 - t) ** 2 * ctrl[0] + 2 * (1 - t) * t * ctrl[1] + t**2 * ctrl[2]
    else:
        path = (1 - t) * ctrl[0] + t * ctrl[-1]
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    ref = np.array([0.0, 1.0, 0.0]) if abs(tangent[0, 1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normals = np.cross(ref, tangent)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    binormals = np.cross(tangent, normals)
    return sweep_tube(path, normals, binormals, radius, radius, name=name)


def _prism(outline_xz: Sequence[tuple[float, float]], y0: float, y1: float, name: str = "body") -> Part:
    """Convex prism over a convex (x, z) outline between heights y0 and y1."""
    pts = [(x, y, z) for x, z in outline_xz for y in (y0, y1)]
    return convex_part(pts, name)


# ------------------------------------------------------------------------------------------- objects


def _ape() -> list[Part]:
    parts = [_ellipsoid((0.30, 0.36, 0.26), (0.0, 0.36, 0.0)),
             _ellipsoid((0.22, 0.21, 0.20), (0.0, 0.86, 0.04)),
             _ellipsoid((0.12, 0.08, 0.10), (0.0, 0.80, 0.22))]
    for sx in (-1.0, 1.0):
        parts += [_ellipsoid((0.06, 0.08, 0.03), (0.22 * sx, 0.92, 0.0)),
                  _tube([(0.26 * sx, 0.56, 0.05), (0.38 * sx, 0.30, 0.12), (0.28 * sx, 0.10, 0.24)], 0.07),
                  _ellipsoid((0.10, 0.06, 0.16), (0.15 * sx, 0.05, 0.20))]
    return parts


def _benchvise() -> list[Part]:
    return [rounded_box((0.90, 0.12, 0.55), 0.03, centre=(0.0, 0.06, 0.0)),
            rounded_box((0.35, 0.45, 0.40), 0.03, centre=(-0.10, 0.34, -0.05)),
            rounded_box((0.55, 0.22, 0.12), 0.02, centre=(-0.10, 0.62, -0.20)),
            rounded_box((0.55, 0.20, 0.12), 0.02, centre=(-0.10, 0.61, 0.14)),
            _cylinder((-0.10, 0.42, 0.10), (-0.10, 0.42, 0.62), 0.04),
            _cylinder((-0.40, 0.42, 0.62), (0.25, 0.42, 0.62), 0.025),
            _ellipsoid((0.05, 0.05, 0.05), (-0.42, 0.42, 0.62)),
            _ellipsoid((0.05, 0.05, 0.05), (0.27, 0.42, 0.62)),
            _cylinder((0.07, 0.30, -0.05), (0.30, 0.30, -0.05), 0.06)]


_CAMERA_PARAMS = {"width": 0.13, "height": 0.7, "depth": 0.4, "rounding": 0.12, "lens_radius": 0.36,
                  "lens_length": 0.55, "lens_position": 0.6, "lens_height": -0.05, "focus_ring": True,
                  "has_grip": True, "grip_width": 0.2, "grip_protrusion": 0.5, "has_viewfinder": True,
                  "viewfinder_width": 0.28, "viewfinder_height": 0.25, "has_button": True}


def _camera() -> list[Part]:
    return CATEGORY_BUILDERS["camera"].build(dict(_CAMERA_PARAMS))  # the category builder, one fixed instance


def _watering_can() -> list[Part]:
    body = revolve([(0.0, 0.0), (0.28, 0.0), (0.30, 0.02), (0.30, 0.45), (0.25, 0.53), (0.12, 0.56),
                    (0.0, 0.56)])
    return [body,
            _tube([(0.0, 0.12, 0.22), (0.0, 0.35, 0.50), (0.0, 0.62, 0.72)], 0.035),
            _ellipsoid((0.06, 0.04, 0.06), (0.0, 0.64, 0.74)),
            _tube([(0.0, 0.52, -0.05), (0.0, 0.85, -0.22), (0.0, 0.40, -0.32)], 0.03)]


def _cat() -> list[Part]:
    parts = [_ellipsoid((0.22, 0.30, 0.32), (0.0, 0.30, -0.05)),
             _ellipsoid((0.17, 0.25, 0.15), (0.0, 0.42, 0.15)),
             _ellipsoid((0.17, 0.15, 0.15), (0.0, 0.74, 0.20)),
             _ellipsoid((0.07, 0.05, 0.05), (0.0, 0.70, 0.34)),
             _tube([(0.0, 0.08, -0.30), (0.30, 0.05, -0.32), (0.35, 0.10, 0.05)], 0.04)]
    for sx in (-1.0, 1.0):
        parts += [convex_part([(0.04 * sx, 0.84, 0.14), (0.14 * sx, 0.84, 0.14), (0.09 * sx, 0.84, 0.24),
                               (0.10 * sx, 0.98, 0.18)], "body"),
                  _ellipsoid((0.06, 0.04, 0.09), (0.08 * sx, 0.04, 0.25))]
    return parts


def _driller() -> list[Part]:
    motor = _solid_along([(0.0, 0.0), (0.12, 0.0), (0.16, 0.08), (0.16, 1.0), (0.0, 1.0)],
                         (0.0, 0.80, -0.45), (0.0, 0.80, 0.30))
    tilt = np.radians(-15.0)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(tilt), -np.sin(tilt)], [0.0, np.sin(tilt), np.cos(tilt)]])
    return [motor,
            _cylinder((0.0, 0.80, 0.30), (0.0, 0.80, 0.50), 0.08),
            _cylinder((0.0, 0.80, 0.50), (0.0, 0.80, 0.75), 0.02),
            rounded_box((0.18, 0.55, 0.22), 0.05, centre=(0.0, 0.45, -0.20), rotation=rot),
            rounded_box((0.30, 0.16, 0.45), 0.03, centre=(0.0, 0.08, -0.20)),
            rounded_box((0.06, 0.10, 0.06), 0.01, centre=(0.0, 0.62, -0.04))]


def _duck() -> list[Part]:
    parts = [_ellipsoid((0.30, 0.24, 0.42), (0.0, 0.24, 0.0)),
             convex_part([(-0.10, 0.30, -0.28), (0.10, 0.30, -0.28), (0.0, 0.46, -0.52), (0.0, 0.20, -0.36),
                          (0.0, 0.36, -0.30)], "body"),
             _ellipsoid((0.16, 0.17, 0.16), (0.0, 0.58, 0.25)),
             _ellipsoid((0.08, 0.03, 0.12), (0.0, 0.55, 0.43))]
    parts += [_ellipsoid((0.06, 0.14, 0.26), (0.26 * sx, 0.30, -0.02)) for sx in (-1.0, 1.0)]
    return parts


def _eggbox() -> list[Part]:
    parts = [rounded_box((1.0, 0.28, 0.62), 0.04, centre=(0.0, 0.14, 0.0))]
    parts += [_ellipsoid((0.13, 0.10, 0.13), (x, 0.28, z)) for x in (-0.32, 0.0, 0.32) for z in (-0.15, 0.15)]
    return parts


def _glue() -> list[Part]:
    return [revolve([(0.0, 0.0), (0.19, 0.0), (0.21, 0.02), (0.21, 0.60), (0.225, 0.62), (0.225, 0.80),
                     (0.20, 0.84), (0.12, 0.88), (0.05, 0.98), (0.04, 1.04), (0.0, 1.05)])]


def _holepuncher() -> list[Part]:
    lever = convex_part([(x, y, z) for x in (-0.20, 0.20)
                         for y, z in ((0.36, -0.42), (0.46, -0.40), (0.22, 0.42), (0.28, 0.42))], "body")
    return [rounded_box((0.55, 0.08, 0.90), 0.02, centre=(0.0, 0.04, 0.0)),
            rounded_box((0.45, 0.28, 0.40), 0.04, centre=(0.0, 0.22, -0.22)),
            lever,
            _cylinder((-0.12, 0.08, -0.02), (-0.12, 0.30, -0.02), 0.05),
            _cylinder((0.12, 0.08, -0.02), (0.12, 0.30, -0.02), 0.05),
            rounded_box((0.04, 0.06, 0.50), 0.01, centre=(0.30, 0.11, 0.12))]


def _iron() -> list[Part]:
    outline = [(-0.30, -0.45), (0.30, -0.45), (0.30, 0.05), (0.18, 0.35), (0.0, 0.55), (-0.18, 0.35),
               (-0.30, 0.05)]
    return [_prism(outline, 0.0, 0.12),
            _prism([(0.8 * x, 0.8 * z - 0.04) for x, z in outline], 0.12, 0.30),
            _tube([(0.0, 0.28, -0.34), (0.0, 0.78, -0.20), (0.0, 0.30, 0.30)], 0.05),
            _cylinder((0.0, 0.20, -0.40), (0.0, 0.20, -0.52), 0.07)]


def _lamp() -> list[Part]:
    base = revolve([(0.0, 0.0), (0.28, 0.0), (0.30, 0.03), (0.26, 0.08), (0.0, 0.08)])
    base = Part("body", base.vertices + np.array([0.0, 0.0, -0.25]), base.faces)
    shade = _solid_along([(0.0, 0.0), (0.20, 0.0), (0.06, 0.8), (0.03, 1.0), (0.0, 1.0)],
                         (0.0, 0.62, 0.46), (0.0, 0.82, 0.32))
    return [base,
            _cylinder((0.0, 0.06, -0.25), (0.0, 0.75, -0.05), 0.03),
            _ellipsoid((0.05, 0.05, 0.05), (0.0, 0.75, -0.05)),
            _cylinder((0.0, 0.75, -0.05), (0.0, 0.82, 0.32), 0.03),
            shade]


def _phone() -> list[Part]:
    base = convex_part([(x, y, z) for x in (-0.35, 0.35) for y, z in ((0.0, -0.40), (0.0, 0.40), (0.28, -0.40),
                                                                        (0.12, 0.40))], "body")
    return [base,
            _cylinder((-0.30, 0.34, -0.22), (0.30, 0.34, -0.22), 0.06),
            _ellipsoid((0.10, 0.07, 0.12), (-0.30, 0.33, -0.22)),
            _ellipsoid((0.10, 0.07, 0.12), (0.30, 0.33, -0.22)),
            rounded_box((0.20, 0.05, 0.12), 0.01, centre=(0.15, 0.21, 0.05)),
            _tube([(-0.36, 0.30, -0.22), (-0.46, 0.12, -0.10), (-0.40, 0.04, 0.15)], 0.02)]


@dataclass(frozen=True)
class ObjectSpec:
    """One procedural instance-level object.

    Attributes:
        name: LINEMOD's name of the object it stands in for.
        diameter_mm: the model's diameter (largest vertex distance), LINEMOD's rounded to millimetres.
        build: ``() -> parts`` (pure; builder units, normalised afterwards).
    """

    name: str
    diameter_mm: float
    build: Callable[[], list[Part]]


LINEMOD_OBJECTS: dict[int, ObjectSpec] = {
    1: ObjectSpec("ape", 102.0, _ape),
    2: ObjectSpec("benchvise", 248.0, _benchvise),
    4: ObjectSpec("camera", 172.0, _camera),
    5: ObjectSpec("can", 201.0, _watering_can),
    6: ObjectSpec("cat", 155.0, _cat),
    8: ObjectSpec("driller", 261.0, _driller),
    9: ObjectSpec("duck", 109.0, _duck),
    10: ObjectSpec("eggbox", 165.0, _eggbox),
    11: ObjectSpec("glue", 176.0, _glue),
    12: ObjectSpec("holepuncher", 146.0, _holepuncher),
    13: ObjectSpec("iron", 278.0, _iron),
    14: ObjectSpec("lamp", 283.0, _lamp),
    15: ObjectSpec("phone", 212.0, _phone),
}
assert tuple(LINEMOD_OBJECTS) == LINEMOD_OBJECT_IDS


def make_linemod_object(obj_id: int) -> ShapeModel:
    """The normalised model of object ``obj_id`` (named ``obj_OOOOOO``, its own class, in both splits)."""
    if obj_id not in LINEMOD_OBJECTS:
        raise ValueError(f"obj_id: expected one of the LINEMOD objects {LINEMOD_OBJECT_IDS}, got {obj_id!r}")
    spec = LINEMOD_OBJECTS[obj_id]
    raw, face_parts, _ = assemble(spec.build())
    mesh, norm = normalise_mesh(raw)
    name = model_name(obj_id)
    size_m = spec.diameter_mm / 1000.0 / max_pairwise_distance(mesh.vertices)  # diagonal giving that diameter
    # One part: the object's colours are drawn per scene as a whole, like a real object's texture.
    return ShapeModel(name=name, category=name, split=None, mesh=mesh, face_parts=np.zeros_like(face_parts),
                      part_names=("body",), params={"linemod_name": spec.name}, normalisation=norm,
                      size_m=size_m, object_id=obj_id)
