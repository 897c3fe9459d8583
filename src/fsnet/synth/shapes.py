"""Procedural category-level object models in the NOCS canonical frame.

Every category has a builder that draws shape parameters from a ``numpy.random.Generator`` (the same
generator state gives the same model) and turns them into closed triangle shells. The result is
normalised like the NOCS object models: y is up, the axis-aligned bounding box is centred on the origin
and its diagonal is exactly 1.

Each part of a model (bottle body, mug handle, camera lens, ...) is its own watertight shell with
outward normals; parts may overlap (no boolean union is done), which is invisible from outside and
keeps the mesh watertight in the ``trimesh.Trimesh.is_watertight`` sense.

Canonical orientation per category (the model-space "front"):

- bottle, bowl, can: surfaces of revolution about +y (bottom at -y, opening / cap at +y); x and z
  carry no meaning (circular symmetry).
- mug: body revolved about +y, open top at +y; the handle lies in the xy plane on the **+x** side
  (mirror-symmetric in z).
- laptop: the base lies in the xz plane with its top face (keyboard) normal along **+y**; the hinge
  axis runs along **x** at the back edge of the base (smallest z); the keyboard extends toward **+z**
  (toward the user); the screen rises from the hinge and, once opened past 90 degrees, leans toward
  **-z**. The opening angle is measured between the base (pointing +z from the hinge) and the screen.
- camera: the lens barrel points along **+z** (front), the top (shutter button, viewfinder hump) is
  **+y**, the hand grip is on the **-x** side (the photographer's right when looking through the
  camera toward +z).

Builder parameters are in metre-like units before normalisation (a bottle is ~0.2 high); only their
ratios survive the normalisation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from fsnet.constants import CATEGORIES, HANDLE_CATEGORY, category_id

Params = dict[str, Any]
"""Shape parameters of one instance: floats, bools and short strings."""

# Segments around the axis of revolved parts; 48 keeps a bottle near 2k triangles.
_REVOLVE_SEGMENTS = 48
_LENS_SEGMENTS = 40
_TUBE_SEGMENTS = 14


# --------------------------------------------------------------------------------------------------
# Mesh primitives (all return closed shells with outward normals)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One closed shell of a model.

    Attributes:
        name: part label (``"body"``, ``"handle"``, ``"lens"``, ...).
        vertices: (V, 3) float64, builder units.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed triangle shell (positive for outward normals)."""
    tri = vertices[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def _outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces flipped if needed so the (consistently wound) shell has positive volume."""
    return faces[:, ::-1].copy() if _signed_volume(vertices, faces) < 0 else faces


def _rings_to_shell(rings: np.ndarray, pole_start: np.ndarray, pole_end: np.ndarray) -> tuple:
    """Closed shell from L rings of M points capped by one pole vertex at each end.

    Args:
        rings: (L, M, 3) ring vertices; consecutive rings are joined by quads, ring j to j+1 cyclic.
        pole_start: (3,) vertex fanned to the first ring.
        pole_end: (3,) vertex fanned to the last ring.

    Returns:
        vertices (L*M + 2, 3) and faces (2*M*L, 3), outward.
    """
    n_rings, m = rings.shape[:2]
    vertices = np.concatenate([rings.reshape(-1, 3), pole_start[None], pole_end[None]])
    idx = np.arange(n_rings * m).reshape(n_rings, m)
    nxt = np.roll(idx, -1, axis=1)
    a, b = idx[:-1].ravel(), nxt[:-1].ravel()
    c, d = nxt[1:].ravel(), idx[1:].ravel()
    quads = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    p0, p1 = n_rings * m, n_rings * m + 1
    fan0 = np.stack([np.full(m, p0), nxt[0], idx[0]], 1)
    fan1 = np.stack([np.full(m, p1), idx[-1], nxt[-1]], 1)
    faces = np.concatenate([fan0, quads, fan1]).astype(np.int64)
    return vertices, _outward(vertices, faces)


def _clean_profile(profile: Any) -> np.ndarray:
    """(P, 2) profile without consecutive duplicate points."""
    p = np.asarray(profile, dtype=np.float64)
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9
    return p[keep]


def revolve(profile: Any, segments: int = _REVOLVE_SEGMENTS, name: str = "body") -> Part:
    """Solid of revolution about +y.

    Args:
        profile: (P, 2) points (r, y), r >= 0, a simple open polyline that starts and ends on the
            axis (r == 0) and has r > 0 in between; the region it encloses with the axis is revolved.
        segments: number of segments around the axis.
        name: part label.

    Returns:
        The closed shell.
    """
    p = _clean_profile(profile)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"profile must be (P>=3, 2) points (r, y), got shape {np.shape(profile)}")
    if abs(p[0, 0]) > 1e-12 or abs(p[-1, 0]) > 1e-12 or np.any(p[1:-1, 0] <= 0):
        raise ValueError("profile must start and end on the axis (r == 0) with r > 0 in between")
    phi = np.arange(segments) * (2.0 * np.pi / segments)
    r, y = p[1:-1, 0:1], p[1:-1, 1:2]
    rings = np.stack([r * np.cos(phi), np.broadcast_to(y, (len(r), segments)), r * np.sin(phi)], -1)
    v, f = _rings_to_shell(rings, np.array([0.0, p[0, 1], 0.0]), np.array([0.0, p[-1, 1], 0.0]))
    return Part(name, v, f)


def sweep_tube(
    path: np.ndarray,
    normals: np.ndarray,
    binormals: np.ndarray,
    radius_n: float,
    radius_b: float,
    segments: int = _TUBE_SEGMENTS,
    name: str = "tube",
) -> Part:
    """Tube of elliptic cross-section swept along a path, closed by flat caps.

    Args:
        path: (K, 3) centre line.
        normals: (K, 3) unit vectors perpendicular to the path tangent.
        binormals: (K, 3) unit vectors perpendicular to tangent and normal.
        radius_n: semi-axis of the cross-section along ``normals``.
        radius_b: semi-axis along ``binormals``.
        segments: points per cross-section.
        name: part label.
    """
    phi = np.arange(segments) * (2.0 * np.pi / segments)
    offs = (radius_n * np.cos(phi))[None, :, None] * normals[:, None] + (radius_b * np.sin(phi))[
        None, :, None
    ] * binormals[:, None]
    v, f = _rings_to_shell(path[:, None] + offs, path[0], path[-1])
    return Part(name, v, f)


def box(extents: Any, centre: Any = (0.0, 0.0, 0.0), name: str = "box") -> Part:
    """Axis-aligned box of the given extents (3,) centred at ``centre`` (3,)."""
    m = trimesh.creation.box(extents=np.asarray(extents, dtype=np.float64))
    return Part(name, np.asarray(m.vertices) + np.asarray(centre, dtype=np.float64), np.asarray(m.faces))


def rounded_box(
    extents: Any,
    radius: float,
    centre: Any = (0.0, 0.0, 0.0),
    rotation: np.ndarray | None = None,
    name: str = "box",
) -> Part:
    """Box with all edges rounded by ``radius`` (convex hull of corner spheres), optionally rotated.

    Args:
        extents: (3,) outer size.
        radius: edge radius, clipped to just under half the smallest extent; 0 gives a sharp box.
        centre: (3,) position of the box centre.
        rotation: (3, 3) rotation applied about the box centre before translation.
        name: part label.
    """
    ext = np.asarray(extents, dtype=np.float64)
    radius = float(min(radius, 0.49 * ext.min()))
    if radius <= 1e-9:
        m = trimesh.creation.box(extents=ext)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    else:
        sphere = trimesh.creation.icosphere(subdivisions=1, radius=radius).vertices
        half = ext / 2.0 - radius
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        pts = (corners[:, None] + sphere[None]).reshape(-1, 3)
        hull = trimesh.convex.convex_hull(pts)
        v, f = np.asarray(hull.vertices), np.asarray(hull.faces)
    if rotation is not None:
        v = v @ np.asarray(rotation, dtype=np.float64).T
    v = v + np.asarray(centre, dtype=np.float64)
    return Part(name, v, _outward(v, f))


def convex_part(points: Any, name: str) -> Part:
    """Convex hull of (N, 3) points as a closed shell."""
    hull = trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))
    v, f = np.asarray(hull.vertices), np.asarray(hull.faces)
    return Part(name, v, _outward(v, f))


def _rot_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _arc(centre: tuple[float, float], radius: float, a0: float, a1: float, n: int) -> list:
    """n points (r, y) on a circular arc from angle a0 to a1 (radians), both ends included."""
    a = np.linspace(a0, a1, n)
    return list(zip(centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), strict=True))


# --------------------------------------------------------------------------------------------------
# Category builders: sample(rng) -> params, build(params) -> parts
# --------------------------------------------------------------------------------------------------
def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _sample_bottle(rng: np.random.Generator) -> Params:
    return {
        "body_radius": _u(rng, 0.028, 0.045),
        "body_height": _u(rng, 0.08, 0.17),
        "body_taper": _u(rng, -0.08, 0.05),
        "waist": _u(rng, 0.02, 0.08) if rng.random() < 0.3 else 0.0,
        "bottom_bevel": _u(rng, 0.05, 0.18),
        "shoulder_height": _u(rng, 0.5, 2.0),
        "shoulder_roundness": _u(rng, 0.0, 1.0),
        "shoulder_exponent": _u(rng, 1.5, 3.0),
        "neck_radius": _u(rng, 0.28, 0.55),
        "neck_height": _u(rng, 0.015, 0.07),
        "has_lip": bool(rng.random() < 0.6),
        "lip_radius": _u(rng, 1.08, 1.3),
        "lip_height": _u(rng, 0.003, 0.01),
    }


def _build_bottle(p: Params) -> list[Part]:
    """Bottle: bevelled base, (tapered, waisted) body, shoulder, neck, optional lip; closed cap.

    Relative parameters: ``shoulder_height`` x body radius, ``neck_radius`` and ``bottom_bevel`` x body
    radius, ``lip_radius`` x neck radius.
    """
    rb, hb = p["body_radius"], p["body_height"]
    bev = p["bottom_bevel"] * rb
    rn = p["neck_radius"] * rb
    hs = p["shoulder_height"] * rb
    r0 = rb * (1.0 - p["body_taper"])  # radius at the bottom; rb is reached at the top of the body

    def body_r(y: np.ndarray) -> np.ndarray:
        t = y / hb
        return r0 + (rb - r0) * t - p["waist"] * rb * np.sin(np.pi * t)

    prof: list = [(0.0, 0.0)]
    prof += _arc((r0 - bev, bev), bev, -np.pi / 2, 0.0, 4)
    ys = np.linspace(bev, hb, 7)[1:]
    prof += list(zip(body_r(ys), ys, strict=True))
    u = np.linspace(0.0, 1.0, 10)[1:]
    w, e = p["shoulder_roundness"], p["shoulder_exponent"]
    frac = w * (1.0 - u**e) ** (1.0 / e) + (1.0 - w) * 0.5 * (1.0 + np.cos(np.pi * u))
    prof += list(zip(rn + (rb - rn) * frac, hb + hs * u, strict=True))
    y_neck = hb + hs + p["neck_height"]
    prof.append((rn, y_neck))
    if p["has_lip"]:
        rl, hl = p["lip_radius"] * rn, p["lip_height"]
        prof += [(rl, y_neck + 0.2 * hl), (rl, y_neck + hl)]
        top = y_neck + hl
        prof += [(0.9 * rn, top)]
    else:
        top = y_neck + 0.1 * rn
        prof += [(0.95 * rn, top)]
    prof.append((0.0, top))
    return [revolve(prof, name="body")]


def _sample_bowl(rng: np.random.Generator) -> Params:
    return {
        "rim_radius": _u(rng, 0.06, 0.095),
        "depth": _u(rng, 0.55, 1.05),
        "wall": _u(rng, 0.03, 0.07),
        "base_radius": _u(rng, 0.3, 0.55),
        "wall_exponent": _u(rng, 1.4, 3.0),
        "has_foot": bool(rng.random() < 0.7),
        "foot_height": _u(rng, 0.02, 0.06),
        "foot_width": _u(rng, 0.08, 0.25),
    }


def _build_bowl(p: Params) -> list[Part]:
    """Bowl: thin-walled revolved solid (outer and inner surface joined by a rounded rim), foot ring.

    Relative parameters (x rim radius): ``depth``, ``wall``, ``base_radius``, ``foot_height``;
    ``foot_width`` x base radius. The outer wall is y = depth * u**wall_exponent over the radius range.
    """
    R = p["rim_radius"]
    d, t, r0 = p["depth"] * R, p["wall"] * R, p["base_radius"] * R
    ex = p["wall_exponent"]
    f = p["foot_height"] * R if p["has_foot"] else 0.0
    prof: list = []
    if f > 0:
        rfi = r0 * (1.0 - p["foot_width"])
        c = 0.3 * min(f, r0 - rfi)  # small chamfers on the foot ring
        prof += [(0.0, f), (rfi, f), (rfi, c), (rfi + c, 0.0), (r0 - c, 0.0), (r0, c)]
        prof.append((r0, f))
    else:
        prof += [(0.0, 0.0), (r0, 0.0)]  # the wall leaves the flat bottom tangentially (exponent > 1)
    # Outer wall, denser near the rim where it bends.
    u = 1.0 - (1.0 - np.linspace(0.0, 1.0, 12)[1:]) ** 1.5
    prof += list(zip(r0 + (R - r0) * u, f + d * u**ex, strict=True))
    prof += _arc((R - t / 2, f + d), t / 2, 0.0, np.pi, 6)[1:]
    # Inner wall from the rim down to the inner bottom at height f + t (inside the outer wall).
    ri_top = R - t
    u_in = np.linspace(1.0, 0.0, 12)[1:]
    y_in = f + t + (d - t) * u_in**ex
    prof += list(zip(r0 + (ri_top - r0) * u_in, y_in, strict=True))
    prof.append((0.0, f + t))
    return [revolve(prof, name="body")]


def _sample_can(rng: np.random.Generator) -> Params:
    return {
        "radius": _u(rng, 0.025, 0.045),
        "aspect": _u(rng, 1.1, 2.6),
        "style": "beverage" if rng.random() < 0.6 else "food",
        "bevel": _u(rng, 0.04, 0.15),
        "neck": _u(rng, 0.04, 0.14),
        "rim": _u(rng, 0.01, 0.04),
        "lid_recess": _u(rng, 0.02, 0.06),
    }


def _build_can(p: Params) -> list[Part]:
    """Can: cylinder of height ``aspect`` x diameter with rims.

    ``beverage``: bevelled bottom, necked-in top with a rolled rim and a recessed lid. ``food``:
    straight body with a protruding bead at both ends and recessed lids. ``bevel``, ``neck``, ``rim``
    and ``lid_recess`` are fractions of the radius.
    """
    r = p["radius"]
    h = 2.0 * r * p["aspect"]
    rim, rec = p["rim"] * r, p["lid_recess"] * r
    if p["style"] == "beverage":
        bev = p["bevel"] * r
        rn = r * (1.0 - p["neck"])
        hn = 1.5 * p["neck"] * r
        prof = [(0.0, 1.5 * rec), (0.6 * (r - bev), 0.4 * rec), (r - bev, 0.0), (r, 1.5 * bev)]
        prof += [(r, h - hn - rim), (0.5 * (r + rn), h - 0.4 * hn - rim), (rn, h - rim)]
        prof += _arc((rn, h - rim / 2), rim / 2, -np.pi / 2, np.pi / 2, 7)[1:]  # rolled rim
        prof += [(rn - rim, h - rec), (0.0, h - rec)]
    else:
        rr = r + rim
        bead = 2.0 * rim
        prof = [(0.0, rec), (r - rim, rec), (r - rim, 0.0), (rr, 0.0), (rr, bead), (r, bead + 0.5 * rim)]
        prof += [(r, h - bead - 0.5 * rim), (rr, h - bead), (rr, h), (r - rim, h), (r - rim, h - rec)]
        prof += [(0.0, h - rec)]
    return [revolve(prof, name="body")]


def _sample_mug(rng: np.random.Generator) -> Params:
    return {
        "radius": _u(rng, 0.035, 0.05),
        "height": _u(rng, 1.3, 2.6),
        "taper": _u(rng, -0.12, 0.2),
        "wall": _u(rng, 0.05, 0.09),
        "bottom": _u(rng, 0.06, 0.14),
        "bevel": _u(rng, 0.03, 0.12),
        "hollow": bool(rng.random() < 0.75),
        "fill_level": _u(rng, 0.6, 0.9),
        "handle_top": _u(rng, 0.72, 0.9),
        "handle_height": _u(rng, 0.4, 0.72),
        "handle_reach": _u(rng, 0.35, 0.8),
        "handle_thickness": _u(rng, 0.06, 0.11),
        "handle_width_ratio": _u(rng, 1.0, 1.8),
    }


def _mug_handle(
    p: Params, r_out: Callable[[float], float], r_in: Callable[[float], float], h: float, y_min: float
) -> Part:
    """Handle tube on +x: straight stubs buried in the wall joined by a half-ellipse arc.

    The tube ends are flat caps kept inside the wall (between the inner and outer body surfaces), so
    nothing pokes into the mug's cavity.
    """
    r = p["radius"]
    rho_n = p["handle_thickness"] * r
    rho_b = rho_n * p["handle_width_ratio"]
    a = p["handle_reach"] * r
    y_top = min(p["handle_top"] * h, h - 1.3 * rho_n)
    y_bot = max(y_top - p["handle_height"] * h, y_min + 1.3 * rho_n)
    b = 0.5 * (y_top - y_bot)
    yc = 0.5 * (y_top + y_bot)
    # The tube must not fold over itself where the arc bends most (radii a^2/b and b^2/a).
    rho_n = min(rho_n, 0.8 * a * a / b, 0.8 * b * b / a)
    rho_b = min(rho_b, 1.8 * rho_n)
    xc = max(r_out(y_top), r_out(y_bot))
    phi = np.arange(_TUBE_SEGMENTS) * (2.0 * np.pi / _TUBE_SEGMENTS)

    def embed_depth(y_end: float, rho_n: float, rho_b: float) -> float | None:
        # Cap vertices sit at x = r_out(y_end) - depth, offset (dy, dz); keep each between the walls.
        dy, dz = rho_n * np.cos(phi), rho_b * np.sin(phi)
        ys = y_end + dy
        ro = np.array([r_out(y) for y in ys])
        ri = np.array([r_in(y) for y in ys])
        lo = np.max(r_out(y_end) - np.sqrt(np.maximum(ro**2 - dz**2, 0.0)))
        hi = np.min(r_out(y_end) - np.sqrt(np.maximum(ri**2 - dz**2, 0.0)))
        return 0.5 * (lo + hi) if hi - lo > 1e-6 else None

    for _ in range(20):  # shrink the tube until its caps fit inside the wall (rarely needed)
        d_top, d_bot = embed_depth(y_top, rho_n, rho_b), embed_depth(y_bot, rho_n, rho_b)
        if d_top is not None and d_bot is not None:
            break
        rho_n, rho_b = 0.85 * rho_n, 0.85 * rho_b
    else:
        raise RuntimeError(f"mug handle does not fit into the wall for parameters {p}")
    x_top, x_bot = r_out(y_top) - d_top, r_out(y_bot) - d_bot

    n_stub, n_arc = 4, 24
    top = np.stack([np.linspace(x_top, xc, n_stub), np.full(n_stub, y_top)], 1)
    th = np.linspace(np.pi / 2, -np.pi / 2, n_arc)
    arc = np.stack([xc + a * np.cos(th), yc + b * np.sin(th)], 1)
    bot = np.stack([np.linspace(xc, x_bot, n_stub), np.full(n_stub, y_bot)], 1)
    pts2 = np.concatenate([top[:-1], arc, bot[1:]])
    tangent = np.gradient(pts2, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    path = np.column_stack([pts2, np.zeros(len(pts2))])
    normals = np.column_stack([-tangent[:, 1], tangent[:, 0], np.zeros(len(pts2))])
    binormals = np.tile([0.0, 0.0, 1.0], (len(pts2), 1))
    return sweep_tube(path, normals, binormals, rho_n, rho_b, name="handle")


def _build_mug(p: Params) -> list[Part]:
    """Mug: revolved (tapered) body, hollow or filled to ``fill_level``, and a handle on +x.

    Relative parameters (x ``radius``, the outer bottom radius): ``height``, ``wall``, ``bottom``
    (floor thickness), ``bevel``, ``handle_reach``, ``handle_thickness``; ``taper`` is the relative
    radius change bottom -> top; ``handle_top``, ``handle_height`` and ``fill_level`` are fractions of
    the height.
    """
    r = p["radius"]
    h = p["height"] * r
    r_top = r * (1.0 + p["taper"])
    t, tb, bev = p["wall"] * r, p["bottom"] * r, p["bevel"] * r

    def r_out(y: float) -> float:
        return r + (r_top - r) * y / h

    def r_in(y: float) -> float:
        return r_out(y) - t

    prof: list = [(0.0, 0.0)]
    prof += _arc((r - bev, bev), bev, -np.pi / 2, 0.0, 4)
    prof += [(r_out(h), h)]
    prof += _arc((r_out(h) - t / 2, h), t / 2, 0.0, np.pi, 6)[1:]
    y_floor = h * p["fill_level"] if not p["hollow"] else tb
    fil = min(0.5 * tb, 0.3 * t) if p["hollow"] else 0.0
    if fil > 0:
        prof += [(r_in(y_floor + fil), y_floor + fil)]
        prof += _arc((r_in(y_floor + fil) - fil, y_floor + fil), fil, 0.0, -np.pi / 2, 4)[1:]
    else:
        prof += [(r_in(y_floor), y_floor)]
    prof += [(0.0, y_floor)]
    body = revolve(prof, name="body")
    return [body, _mug_handle(p, r_out, r_in, h, bev)]


def _sample_laptop(rng: np.random.Generator) -> Params:
    return {
        "width": _u(rng, 0.28, 0.4),
        "depth": _u(rng, 0.62, 0.78),
        "base_thickness": _u(rng, 0.012, 0.028),
        "screen_thickness": _u(rng, 0.005, 0.012),
        "screen_depth": _u(rng, 0.88, 1.0),
        "screen_width": _u(rng, 0.97, 1.0),
        "corner_radius": _u(rng, 0.3, 0.5),
        "opening_deg": _u(rng, 60.0, 130.0),
    }


def _build_laptop(p: Params) -> list[Part]:
    """Laptop: base slab, hinge barrel along x at the back edge, screen slab opened by ``opening_deg``.

    ``depth`` x width is the base depth (z); ``screen_depth`` / ``screen_width`` are fractions of the
    base's; ``corner_radius`` x slab thickness rounds the slab edges.
    """
    alpha = float(p["opening_deg"])
    if not 0.0 < alpha < 180.0:
        raise ValueError(f"laptop opening_deg must be in (0, 180), got {alpha}")
    w = p["width"]
    db, tb, ts = p["depth"] * w, p["base_thickness"], p["screen_thickness"]
    ds, ws = p["screen_depth"] * db, p["screen_width"] * w
    cr = p["corner_radius"]
    base = rounded_box((w, tb, db), cr * tb, centre=(0.0, tb / 2, db / 2), name="base")
    rh = 0.55 * ts
    axis = np.array([0.0, tb + 0.8 * rh, rh])
    hinge_prof = [(0.0, -0.42 * w), (rh, -0.42 * w), (rh, 0.42 * w), (0.0, 0.42 * w)]
    hinge = revolve(hinge_prof, segments=16, name="hinge")
    # Revolved about y, lay it along x: (x, y, z) -> (y, z, x)-style swap keeps orientation (cyclic).
    hinge = Part("hinge", hinge.vertices[:, [1, 2, 0]] + axis, hinge.faces)
    # Screen: a slab in its local frame (length along +z from the hinge), rotated about x so that its
    # direction u = (0, sin a, cos a) makes the opening angle a with the base direction +z.
    rot = _rot_x(-np.radians(alpha))
    centre = axis + rot @ np.array([0.0, 0.0, ds / 2])
    screen = rounded_box((ws, ts, ds), cr * ts, centre=centre, rotation=rot, name="screen")
    return [base, hinge, screen]


def _sample_camera(rng: np.random.Generator) -> Params:
    return {
        "width": _u(rng, 0.10, 0.15),
        "height": _u(rng, 0.55, 0.8),
        "depth": _u(rng, 0.25, 0.55),
        "rounding": _u(rng, 0.0, 0.25) if rng.random() < 0.7 else 0.0,
        "lens_radius": _u(rng, 0.25, 0.42),
        "lens_length": _u(rng, 0.2, 0.9),
        "lens_position": _u(rng, 0.0, 1.0),
        "lens_height": _u(rng, -0.12, 0.05),
        "focus_ring": bool(rng.random() < 0.6),
        "has_grip": bool(rng.random() < 0.7),
        "grip_width": _u(rng, 0.14, 0.24),
        "grip_protrusion": _u(rng, 0.25, 0.7),
        "has_viewfinder": bool(rng.random() < 0.6),
        "viewfinder_width": _u(rng, 0.2, 0.35),
        "viewfinder_height": _u(rng, 0.15, 0.3),
        "has_button": bool(rng.random() < 0.8),
    }


def _lens_profile(rl: float, length: float, embed: float, focus_ring: bool) -> list:
    """(r, s) profile of the lens barrel, s along the optical axis from inside the body (s = -embed)."""
    rm = 1.12 * rl
    s_m = 0.12 * length
    prof = [(0.0, -embed), (rm, -embed), (rm, s_m), (rl, s_m + 0.02 * length)]
    if focus_ring:
        prof += [(rl, 0.4 * length), (1.06 * rl, 0.42 * length), (1.06 * rl, 0.7 * length)]
        prof += [(rl, 0.72 * length)]
    prof += [(rl, 0.92 * length), (1.04 * rl, 0.94 * length), (1.04 * rl, length)]
    rg = 0.82 * rl
    prof += [(rg, length), (0.95 * rg, length - 0.05 * length), (0.0, length - 0.05 * length)]
    return prof


def _build_camera(p: Params) -> list[Part]:
    """Camera: (rounded) body box, lens barrel along +z, optional grip (-x), viewfinder and button (+y).

    ``height`` and ``depth`` are fractions of the body ``width``; ``rounding`` x smallest body size;
    ``lens_radius`` x body height; ``lens_length`` x body width; ``lens_position`` in [0, 1] places the
    lens across the free front area; ``lens_height`` x body height shifts it vertically;
    ``grip_width`` x width; ``grip_protrusion`` x depth; viewfinder sizes x width / height.
    """
    w = p["width"]
    hc, d = p["height"] * w, p["depth"] * w
    rr = p["rounding"] * min(w, hc, d)
    parts = [rounded_box((w, hc, d), rr, name="body")]
    gw = p["grip_width"] * w if p["has_grip"] else 0.0
    if p["has_grip"]:
        gp = p["grip_protrusion"] * d
        gh = 0.92 * hc
        gd = 0.6 * d + gp
        g_centre = (-w / 2 + gw / 2, -0.04 * hc, d / 2 + gp - gd / 2)
        parts.append(rounded_box((gw, gh, gd), 0.35 * min(gw, gd), centre=g_centre, name="grip"))
    # Lens: fits the flat front area (inside the rounding) and clears the grip.
    margin = 0.03 * w
    y_l = p["lens_height"] * hc
    rl = min(p["lens_radius"] * hc, (hc / 2 - rr - abs(y_l) - margin) / 1.12)
    x_lo = -w / 2 + max(rr, gw) + margin + 1.12 * rl
    x_hi = w / 2 - rr - margin - 1.12 * rl
    if x_hi < x_lo:  # narrow body: shrink the lens to fit the free width
        rl = max((w - max(rr, gw) - rr - 2 * margin) / (2 * 1.12) * 0.98, 0.05 * hc)
        x_lo = x_hi = -w / 2 + max(rr, gw) + margin + 1.12 * rl
    x_l = x_lo + p["lens_position"] * (x_hi - x_lo)
    length = p["lens_length"] * w
    lens = revolve(_lens_profile(rl, length, 0.3 * d, p["focus_ring"]), segments=_LENS_SEGMENTS, name="lens")
    # Revolved about +y; rotate +y onto +z (about x by +90 deg) and move onto the front face.
    v = lens.vertices @ _rot_x(np.pi / 2).T + np.array([x_l, y_l, d / 2])
    parts.append(Part("lens", v, lens.faces))
    if p["has_viewfinder"]:
        vw, vh = p["viewfinder_width"] * w, p["viewfinder_height"] * hc
        vd = 0.7 * d
        y0 = hc / 2 - max(rr, 0.01 * hc)  # start below the rounded top so the hump sits on flat body
        bot = [(x, y0, z) for x in (x_l - vw / 2, x_l + vw / 2) for z in (-vd / 2, vd / 2)]
        top = [(x, hc / 2 + vh, z) for x in (x_l - 0.3 * vw, x_l + 0.3 * vw) for z in (-0.3 * vd, 0.25 * vd)]
        parts.append(convex_part(bot + top, name="viewfinder"))
    if p["has_button"]:
        rbtn = 0.045 * w
        xb = -w / 2 + max(gw / 2, rr + rbtn + margin)
        btn = revolve(
            [
                (0.0, -0.05 * hc),
                (rbtn, -0.05 * hc),
                (rbtn, 0.04 * hc),
                (0.85 * rbtn, 0.05 * hc),
                (0.0, 0.05 * hc),
            ],
            segments=16,
            name="button",
        )
        parts.append(Part("button", btn.vertices + np.array([xb, hc / 2, 0.15 * d]), btn.faces))
    return parts


@dataclass(frozen=True)
class CategoryBuilder:
    """Draws parameters of one category and builds its parts.

    Attributes:
        sample: ``rng -> params``; every call consumes the generator deterministically.
        build: ``params -> parts`` (pure).
    """

    sample: Callable[[np.random.Generator], Params]
    build: Callable[[Params], list[Part]]


CATEGORY_BUILDERS: Mapping[str, CategoryBuilder] = {
    "bottle": CategoryBuilder(_sample_bottle, _build_bottle),
    "bowl": CategoryBuilder(_sample_bowl, _build_bowl),
    "camera": CategoryBuilder(_sample_camera, _build_camera),
    "can": CategoryBuilder(_sample_can, _build_can),
    "laptop": CategoryBuilder(_sample_laptop, _build_laptop),
    "mug": CategoryBuilder(_sample_mug, _build_mug),
}
assert tuple(CATEGORY_BUILDERS) == CATEGORIES  # same order as the NOCS ids


# --------------------------------------------------------------------------------------------------
# Normalisation and models
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Normalisation:
    """How a mesh was normalised: ``normalised = (original - centre) * scale``.

    Attributes:
        centre: (3,) bounding-box centre of the original mesh, original units.
        scale: factor applied (1 / original bounding-box diagonal).
    """

    centre: np.ndarray
    scale: float


def normalise_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, Normalisation]:
    """Centre a mesh on its axis-aligned bounding box and scale the box diagonal to 1 (NOCS).

    Args:
        mesh: any mesh with at least one face; it is not modified.

    Returns:
        A normalised copy (same face order) and the :class:`Normalisation` applied.
    """
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"expected a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError("cannot normalise a mesh without faces")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(v).all():
        raise ValueError("mesh has non-finite vertices")
    used = v[np.unique(np.asarray(mesh.faces))]  # unreferenced vertices must not move the box
    lo, hi = used.min(0), used.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if diag <= 1e-12:
        raise ValueError("mesh bounding box is degenerate (diagonal 0)")
    centre = 0.5 * (lo + hi)
    scale = 1.0 / diag
    out = trimesh.Trimesh((v - centre) * scale, np.asarray(mesh.faces), process=False)
    return out, Normalisation(centre=centre, scale=scale)


@dataclass
class ShapeModel:
    """One normalised object model with what the renderer and labeller need.

    Attributes:
        name: unique model name (``bottle_train_003``), also the file stem on export.
        category: the class scenes draw by: a NOCS category name, or for an instance-level object its own
            name (each object is its own class).
        split: ``"train"`` or ``"test"``; None for an instance-level object, which appears in both.
        mesh: normalised mesh (bounding box centred, diagonal 1).
        face_parts: (F,) int index into ``part_names`` per face.
        part_names: names of the parts (``("body", "handle")`` for a generated mug).
        params: builder parameters (empty for user meshes).
        normalisation: what :func:`normalise_mesh` applied.
        source: file the mesh came from (user meshes) or ``None``.
        size_m: metric bounding-box diagonal of an object with one true size (instance-level data); None:
            scenes draw the size around the category's mean size.
        object_id: the object's id in an instance-level dataset (BOP ``obj_id``), else None.
    """

    name: str
    category: str
    split: str | None
    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    part_names: tuple[str, ...]
    params: Params = field(default_factory=dict)
    normalisation: Normalisation | None = None
    source: str | None = None
    size_m: float | None = None
    object_id: int | None = None

    @property
    def extents(self) -> np.ndarray:
        """(3,) size of the normalised model along x, y, z (model units; diagonal 1)."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    @property
    def category_id(self) -> int:
        """NOCS class id (1..6)."""
        return category_id(self.category)

    @property
    def is_handle(self) -> np.ndarray:
        """(F,) bool, faces of the mug handle (all False for other categories or unknown handles)."""
        if "handle" not in self.part_names:
            return np.zeros(len(self.mesh.faces), dtype=bool)
        return self.face_parts == self.part_names.index("handle")


def assemble(parts: list[Part]) -> tuple[trimesh.Trimesh, np.ndarray, tuple[str, ...]]:
    """Concatenate closed shells into one mesh, keeping the face order of ``parts``.

    Returns:
        mesh (unnormalised, ``process=False``), face_parts (F,) int, part_names.
    """
    names: list[str] = []
    verts, faces, tags = [], [], []
    offset = 0
    for part in parts:
        if part.name not in names:
            names.append(part.name)
        verts.append(part.vertices)
        faces.append(part.faces + offset)
        tags.append(np.full(len(part.faces), names.index(part.name), dtype=np.int64))
        offset += len(part.vertices)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    return mesh, np.concatenate(tags), tuple(names)


def make_model(
    category: str,
    rng: np.random.Generator,
    name: str | None = None,
    split: str = "train",
    **overrides: Any,
) -> ShapeModel:
    """Draw one instance of a category and return it normalised.

    Args:
        category: one of ``fsnet.constants.CATEGORIES``.
        rng: source of the parameter draw (consumed deterministically).
        name: model name; defaults to the category name.
        split: ``"train"`` or ``"test"``.
        **overrides: parameter values that replace the drawn ones (e.g. ``opening_deg=120.0``).

    Returns:
        The normalised :class:`ShapeModel`.
    """
    if category not in CATEGORY_BUILDERS:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    builder = CATEGORY_BUILDERS[category]
    params = builder.sample(rng)
    unknown = sorted(set(overrides) - set(params))
    if unknown:
        raise ValueError(f"unknown {category} parameters {unknown}; expected some of {sorted(params)}")
    params.update(overrides)
    raw, face_parts, part_names = assemble(builder.build(params))
    mesh, norm = normalise_mesh(raw)
    return ShapeModel(
        name=name or category,
        category=category,
        split=split,
        mesh=mesh,
        face_parts=face_parts,
        part_names=part_names,
        params=params,
        normalisation=norm,
    )


def make_shape(category: str, rng: np.random.Generator, **overrides: Any) -> trimesh.Trimesh:
    """Normalised mesh of one drawn instance (see :func:`make_model` for the arguments)."""
    return make_model(category, rng, **overrides).mesh


def estimate_handle_faces(mesh: trimesh.Trimesh, n_levels: int = 24, margin: float = 0.03) -> np.ndarray:
    """Heuristic handle faces of a canonical mug (y up, handle toward +x), for user meshes.

    Normalisation centres the bounding box, which includes the handle, so the body axis is not at
    x = 0. The mesh is cut by ``n_levels`` horizontal planes; per cut the body radius is the largest
    |z| of the cut (a handle is narrower than the body in z) and the axis lies at min x + radius.
    Faces on the +x side whose centroid lies farther from the axis than the body radius at its
    height (plus ``margin`` x radius) count as handle.

    Args:
        mesh: normalised mug.
        n_levels: number of horizontal cuts.
        margin: relative tolerance above the body radius.

    Returns:
        (F,) bool.
    """
    v = np.asarray(mesh.vertices)
    cen = np.asarray(mesh.triangles_center)
    lo, hi = v[:, 1].min(), v[:, 1].max()
    levels = lo + (np.arange(n_levels) + 0.5) / n_levels * (hi - lo)
    edges = np.asarray(mesh.edges_unique)
    va, vb = v[edges[:, 0]], v[edges[:, 1]]
    # (L, E) crossings of every edge with every cut plane; others are masked out.
    da, db = va[None, :, 1] - levels[:, None], vb[None, :, 1] - levels[:, None]
    cross = da * db < 0
    t = np.where(cross, da / np.where(cross, da - db, 1.0), 0.0)
    pts = va[None] + t[..., None] * (vb - va)[None]
    r_lvl = np.where(cross, np.abs(pts[..., 2]), -np.inf).max(1)
    x_lvl = np.where(cross, pts[..., 0], np.inf).min(1)
    ok = np.isfinite(r_lvl) & np.isfinite(x_lvl)
    if not ok.any():
        return np.zeros(len(cen), dtype=bool)
    axis_x = float(np.median((x_lvl + r_lvl)[ok]))
    r_face = np.interp(cen[:, 1], levels[ok], r_lvl[ok])
    dist = np.hypot(cen[:, 0] - axis_x, cen[:, 2])
    return (cen[:, 0] > axis_x) & (dist > r_face * (1.0 + margin))


__all__ = [
    "CATEGORY_BUILDERS",
    "HANDLE_CATEGORY",
    "CategoryBuilder",
    "Normalisation",
    "Part",
    "ShapeModel",
    "assemble",
    "box",
    "convex_part",
    "estimate_handle_faces",
    "make_model",
    "make_shape",
    "normalise_mesh",
    "revolve",
    "rounded_box",
    "sweep_tube",
]
