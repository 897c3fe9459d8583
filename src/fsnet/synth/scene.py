"""Random table-top scenes: a bounded table, objects resting on it without interpenetration, distractors,
and camera viewpoints looking at them.

Frames:
    * Table frame (the scene's world frame): y is up, the table top is the plane y = 0, the table is the
      axis-aligned rectangle ``|x| <= half_extent[0]``, ``|z| <= half_extent[1]``. Metres.
    * Model frame: the normalised NOCS model frame (y up, bounding box centred on the origin, diagonal 1).
      An object maps model points p to the table frame as ``X = scale * R p + t``; ``scale`` is the metric
      bounding-box diagonal and ``t`` the position of the bounding-box centre (the NOCS label convention).
    * Camera frame: OpenCV's (x right, y down, z forward), as in :mod:`fsnet.synth.render`.

Placement: every object gets an orientation (upright, tilted or lying on its side, then a random yaw), is
lifted so that its lowest vertex touches the table (y = 0) and is then moved in the table plane until its
footprint (the convex hull of its vertices projected onto the table) keeps ``gap_m`` from every footprint
placed before. Each object lies inside the vertical prism over its footprint, so disjoint footprints
guarantee that no two meshes interpenetrate, whatever their shapes. Footprints are tested with the
separating axis theorem on the edge normals of both hulls (conservative: a pair is accepted only when
some axis separates it by at least the gap, which bounds the true distance from below).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from fsnet.constants import CATEGORIES, MEAN_SIZES_M
from fsnet.synth.render import PlaneTexture, TablePlane
from fsnet.synth.shapes import ShapeModel, normalise_mesh

POSE_KINDS: tuple[str, ...] = ("upright", "tilted", "lying")
DISTRACTOR_KINDS: tuple[str, ...] = ("box", "pyramid", "cone", "ellipsoid", "torus", "blob")
"""Shapes of clutter. No cylinders or capsules: unannotated look-alikes of cans and bottles would teach a
network to miss real ones."""
_UP = np.array([0.0, 1.0, 0.0])


def _pair(value: object, name: str, lo: float = 0.0, integer: bool = False,
          strict_lo: bool = False) -> tuple:
    """A validated ``(min, max)`` pair with ``lo <= min <= max`` (``lo < min`` when ``strict_lo``)."""
    try:
        a, b = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ValueError(f"SceneConfig.{name}: expected a (min, max) pair, got {value!r}") from None
    cast = int if integer else float
    if integer and not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in (a, b)):
        raise ValueError(f"SceneConfig.{name}: expected integers, got {value!r}")
    a, b = cast(a), cast(b)
    if not (np.isfinite(a) and np.isfinite(b)) or a > b or a < lo or (strict_lo and a <= lo):
        bound = f"> {lo}" if strict_lo else f">= {lo}"
        raise ValueError(f"SceneConfig.{name}: expected {bound} and min <= max, got {value!r}")
    return (a, b)


@dataclass(frozen=True)
class SceneConfig:
    """How scenes and viewpoints are drawn (lengths in metres, angles in degrees).

    Attributes:
        objects: (min, max) annotated objects per scene.
        distinct_categories: draw a scene's categories without replacement while there are enough.
        distractors: (min, max) distractor objects (simple shapes of no category) per scene.
        distractor_size_m: (min, max) bounding-box diagonal of a distractor.
        scale_jitter: an object's diagonal is its category's mean-size diagonal times U(1 - j, 1 + j)
            (objects of one true size, ``ShapeModel.size_m``, keep it).
        tilt_prob: probability that an object is tilted.
        tilt_deg: (min, max) tilt angle about a random horizontal axis.
        lying_prob: probability that an object of ``lying_categories`` lies on its side (checked first).
        lying_categories: categories that may lie on their side.
        gap_m: smallest clearance between two footprints.
        place_radius_m: radius of the disc the footprint centres are drawn in; it grows when the objects
            do not fit (more than ``packing`` of its area needed, or ``placement_tries`` failures).
        packing: largest fraction of the disc area the footprints may cover, in (0, 1].
        placement_tries: random positions tried per object before the disc grows (distractors that do not
            fit are left out).
        table_margin_m: (min, max) table border beyond the outermost footprint, drawn per side.
        camera_distance_m: (min, max) distance from the camera to the look-at point.
        camera_elevation_deg: (min, max) angle between the viewing direction and the table plane, in (0, 89].
        camera_roll_deg: largest absolute roll about the viewing direction.
        target_jitter_m: the look-at point is the objects' centre moved by up to this much on the table.
        target_height_m: (min, max) height of the look-at point above the table.
        camera_clearance_m: smallest distance from the camera to the box around every object.
    """

    objects: tuple[int, int] = (3, 6)
    distinct_categories: bool = True
    distractors: tuple[int, int] = (0, 3)
    distractor_size_m: tuple[float, float] = (0.05, 0.16)
    scale_jitter: float = 0.15
    tilt_prob: float = 0.1
    tilt_deg: tuple[float, float] = (5.0, 20.0)
    lying_prob: float = 0.15
    lying_categories: tuple[str, ...] = ("bottle", "can", "mug")
    gap_m: float = 0.01
    place_radius_m: float = 0.25
    packing: float = 0.35
    placement_tries: int = 200
    table_margin_m: tuple[float, float] = (0.1, 0.6)
    camera_distance_m: tuple[float, float] = (0.4, 1.2)
    camera_elevation_deg: tuple[float, float] = (20.0, 75.0)
    camera_roll_deg: float = 10.0
    target_jitter_m: float = 0.08
    target_height_m: tuple[float, float] = (0.0, 0.08)
    camera_clearance_m: float = 0.1

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        put("objects", _pair(self.objects, "objects", lo=1, integer=True))
        put("distractors", _pair(self.distractors, "distractors", lo=0, integer=True))
        put("distractor_size_m", _pair(self.distractor_size_m, "distractor_size_m", strict_lo=True))
        put("tilt_deg", _pair(self.tilt_deg, "tilt_deg"))
        put("table_margin_m", _pair(self.table_margin_m, "table_margin_m", strict_lo=True))
        put("camera_distance_m", _pair(self.camera_distance_m, "camera_distance_m", strict_lo=True))
        put("camera_elevation_deg", _pair(self.camera_elevation_deg, "camera_elevation_deg", strict_lo=True))
        put("target_height_m", _pair(self.target_height_m, "target_height_m"))
        cats = (self.lying_categories,) if isinstance(self.lying_categories, str) else self.lying_categories
        put("lying_categories", tuple(str(c) for c in cats))
        checks = {
            "objects": self.objects[1] < 255,
            "scale_jitter": 0 <= self.scale_jitter < 1,
            "tilt_prob": 0 <= self.tilt_prob <= 1,
            "tilt_deg": self.tilt_deg[1] < 90,
            "lying_prob": 0 <= self.lying_prob <= 1 and self.tilt_prob + self.lying_prob <= 1,
            "lying_categories": all(c in CATEGORIES for c in self.lying_categories),
            "gap_m": self.gap_m >= 0,
            "place_radius_m": self.place_radius_m > 0,
            "packing": 0 < self.packing <= 1,
            "placement_tries": isinstance(self.placement_tries, int | np.integer)
            and self.placement_tries >= 1,
            "camera_elevation_deg": self.camera_elevation_deg[1] <= 89,
            "camera_roll_deg": 0 <= self.camera_roll_deg <= 180,
            "target_jitter_m": self.target_jitter_m >= 0,
            "camera_clearance_m": self.camera_clearance_m >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
            raise ValueError(f"SceneConfig: invalid {values} (see the SceneConfig docstring for the ranges; "
                             f"tilt_prob + lying_prob must be <= 1, lying_categories from {CATEGORIES})")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


@dataclass(frozen=True, eq=False)
class PlacedObject:
    """One object resting on the table.

    Attributes:
        instance_id: id of its pixels in the rendered instance buffer (annotated objects 1..N, distractors
            after them).
        name: model name (the .obj file stem) of an annotated object; ``distractor_<k>`` otherwise.
        category: the class (NOCS category or instance-level object name), or None for a distractor.
        mesh: normalised mesh, model frame (bounding box centred on the origin, diagonal 1).
        face_parts: (F,) int part index per face.
        part_names: name of each part index.
        part_colors: (P, 3) float64 RGB albedo in [0, 255] per part.
        scale: metres per model unit, i.e. the metric bounding-box diagonal.
        rotation: (3, 3) float64 model -> table rotation.
        translation: (3,) float64 metres, table frame, of the model origin (bounding-box centre).
        footprint: (K, 2) float64 convex polygon (x, z), counter-clockwise, metres: the object's outline
            projected onto the table.
        pose_kind: one of :data:`POSE_KINDS`.
    """

    instance_id: int
    name: str
    category: str | None
    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    part_names: tuple[str, ...]
    part_colors: np.ndarray
    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    footprint: np.ndarray
    pose_kind: str = "upright"

    @property
    def is_distractor(self) -> bool:
        return self.category is None

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) float64 model -> table similarity ``[scale R | t; 0 0 0 1]``."""
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T

    @property
    def extents(self) -> np.ndarray:
        """(3,) float64 model-space bounding-box extents (the label's ``size``)."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    def table_vertices(self) -> np.ndarray:
        """(V, 3) float64 mesh vertices in the table frame, metres."""
        v = np.asarray(self.mesh.vertices, dtype=np.float64)
        return (self.scale * v) @ self.rotation.T + self.translation

    @property
    def height(self) -> float:
        """Height of the object's top above the table, metres."""
        return float(self.table_vertices()[:, 1].max())


@dataclass(frozen=True, eq=False)
class Scene:
    """A table with objects (one arrangement, seen from several viewpoints).

    Attributes:
        objects: annotated objects, instance ids 1..N in order.
        distractors: clutter of no category (not annotated).
        table_half_extent: (2,) half sizes of the table along x and z, metres.
        table_texture: the table top's albedo.
        background_color: (3,) RGB of pixels beyond the table.
        centre: (3,) table-frame point the cameras look at (before jitter): the objects' centre, y = 0.
    """

    objects: tuple[PlacedObject, ...]
    distractors: tuple[PlacedObject, ...]
    table_half_extent: tuple[float, float]
    table_texture: PlaneTexture
    background_color: tuple[float, float, float]
    centre: np.ndarray

    @property
    def all_objects(self) -> tuple[PlacedObject, ...]:
        return self.objects + self.distractors

    def table_plane(self, table_to_camera: np.ndarray) -> TablePlane:
        """The table top as a bounded :class:`TablePlane` for a (4, 4) table -> camera transform."""
        return TablePlane.from_pose(table_to_camera, half_extent=self.table_half_extent,
                                    texture=self.table_texture, instance_id=0, label=0)


# --------------------------------------------------------------------------------------------- geometry


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (3,) (Rodrigues; the axis need not be unit)."""
    axis = np.asarray(axis, dtype=np.float64)
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        raise ValueError(f"axis: expected a non-zero vector, got {axis.tolist()}")
    x, y, z = axis / norm
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """(4, 4) table -> camera transform of an OpenCV camera at ``eye`` looking at ``target`` (table y up).

    At zero roll the image x axis is horizontal and the table's up direction points up in the image
    (camera y has a negative component along table y).

    Args:
        eye: (3,) camera centre, metres, table frame.
        target: (3,) point on the optical axis, metres, table frame.
        roll_rad: rotation of the image about the optical axis, radians.
    """
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, _UP)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is vertical; expected an elevation below 90 degrees")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])  # rows: camera axes in table coordinates
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def convex_footprint(points_xz: np.ndarray) -> np.ndarray:
    """(K, 2) counter-clockwise convex hull of (N, 2) points (x, z) on the table."""
    pts = np.asarray(points_xz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise ValueError(f"points_xz: expected (N >= 3, 2), got {pts.shape}")
    hull = ConvexHull(pts)
    poly = pts[hull.vertices]  # counter-clockwise for 2D input
    return poly


def polygons_separated(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Whether two convex polygons are at least ``gap`` apart along some edge normal of either.

    True implies the polygons are disjoint with distance >= gap (the separating axis theorem; projections
    bound the distance from below). With ``gap = 0`` it is exact: False means they touch or overlap.

    Args:
        a, b: (K, 2) and (M, 2) convex polygons, vertices in order (either orientation).
        gap: required clearance, >= 0 (same unit as the vertices).
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 2 or b.shape[1] != 2 or len(a) < 3 or len(b) < 3:
        raise ValueError(f"expected two (K >= 3, 2) polygons, got {a.shape} and {b.shape}")
    edges = np.concatenate([np.roll(a, -1, axis=0) - a, np.roll(b, -1, axis=0) - b])
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    length = np.linalg.norm(normals, axis=1)
    normals = normals[length > 1e-12] / length[length > 1e-12, None]
    pa, pb = a @ normals.T, b @ normals.T  # (K, E), (M, E)
    sep = np.maximum(pb.min(axis=0) - pa.max(axis=0), pa.min(axis=0) - pb.max(axis=0))
    return bool(np.any(sep >= gap) if gap > 0 else np.any(sep > 0))


def rest_on_table(vertices: np.ndarray, scale: float, rotation: np.ndarray) -> float:
    """Height (table y) of the model origin that puts the lowest transformed vertex on the table."""
    return float(-(scale * np.asarray(vertices, dtype=np.float64) @ rotation[1]).min())


def category_diagonal_m(category: str) -> float:
    """Diagonal of the category's mean size (``fsnet.constants.MEAN_SIZES_M``), metres."""
    return float(np.linalg.norm(MEAN_SIZES_M[category]))


# --------------------------------------------------------------------------------------------- sampling


def random_color(rng: np.random.Generator) -> np.ndarray:
    """(3,) RGB albedo: a random hue with random saturation and brightness, or sometimes a grey."""
    value = rng.uniform(60.0, 235.0)
    if rng.random() < 0.2:
        return np.full(3, value * rng.uniform(0.6, 1.0))
    sat = rng.uniform(0.2, 0.9)
    hue = rng.uniform(0.0, 6.0)
    # HSV -> RGB without colorsys (vectorised over the 3 channels).
    k = (np.array([5.0, 3.0, 1.0]) + hue) % 6.0
    return value * (1.0 - sat * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0))


def make_distractor(rng: np.random.Generator) -> trimesh.Trimesh:
    """A random simple shape (one of :data:`DISTRACTOR_KINDS`), normalised like the object models."""
    kind = DISTRACTOR_KINDS[int(rng.integers(len(DISTRACTOR_KINDS)))]
    c = trimesh.creation
    if kind == "box":
        mesh = c.box(extents=rng.uniform(0.2, 1.0, size=3))
    elif kind == "pyramid":
        mesh = c.cone(radius=rng.uniform(0.3, 0.6), height=rng.uniform(0.3, 1.0), sections=int(rng.integers(3, 7)))
    elif kind == "cone":
        mesh = c.cone(radius=rng.uniform(0.2, 0.5), height=rng.uniform(0.3, 1.0), sections=24)
    elif kind == "ellipsoid":
        mesh = c.icosphere(subdivisions=2)
        mesh.vertices = mesh.vertices * rng.uniform(0.4, 1.0, size=3)
    elif kind == "torus":
        mesh = c.torus(major_radius=0.4, minor_radius=rng.uniform(0.08, 0.2), major_sections=24,
                       minor_sections=12)
    else:
        mesh = trimesh.convex.convex_hull(rng.normal(size=(int(rng.integers(8, 25)), 3))
                                          * rng.uniform(0.4, 1.0, size=3))
    return normalise_mesh(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False))[0]


@dataclass
class _Candidate:
    """An object with its orientation and scale chosen, not yet placed."""

    name: str
    category: str | None
    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    part_names: tuple[str, ...]
    scale: float
    rotation: np.ndarray
    height: float  # table y of the model origin
    hull: np.ndarray  # (K, 2) footprint relative to the origin's (x, z)
    centre: np.ndarray  # (2,) bounding-circle centre of the hull
    radius: float
    pose_kind: str

    @property
    def area(self) -> float:
        x, z = self.hull[:, 0], self.hull[:, 1]
        return 0.5 * float(abs(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def _orientation(rng: np.random.Generator, category: str | None, config: SceneConfig,
                 distractor: bool) -> tuple[np.ndarray, str]:
    """Model -> table rotation: tip (upright, tilted or lying), spin about the model's own y, yaw."""
    yaw = axis_angle_matrix(_UP, rng.uniform(0.0, 2.0 * np.pi))
    spin = axis_angle_matrix(_UP, rng.uniform(0.0, 2.0 * np.pi))
    if distractor:
        # A primitive resting on one of its three axes.
        axis = int(rng.integers(3))
        tip = np.eye(3) if axis == 1 else axis_angle_matrix(np.eye(3)[2 - axis], np.pi / 2)
        return yaw @ tip @ spin, "upright"
    u = rng.random()
    if category in config.lying_categories and u < config.lying_prob:
        tip = axis_angle_matrix([1.0, 0.0, 0.0], np.pi / 2 * (1.0 if rng.random() < 0.5 else -1.0))
        return yaw @ tip @ spin, "lying"
    if u >= 1.0 - config.tilt_prob:
        angle = np.deg2rad(rng.uniform(*config.tilt_deg))
        heading = rng.uniform(0.0, 2.0 * np.pi)
        tip = axis_angle_matrix([np.cos(heading), 0.0, np.sin(heading)], angle)
        return yaw @ tip @ spin, "tilted"
    return yaw, "upright"


def _candidate(rng: np.random.Generator, name: str, category: str | None, mesh: trimesh.Trimesh,
               face_parts: np.ndarray, part_names: tuple[str, ...], scale: float,
               config: SceneConfig) -> _Candidate:
    rotation, kind = _orientation(rng, category, config, distractor=category is None)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    rotated = (scale * verts) @ rotation.T
    hull = convex_footprint(rotated[:, [0, 2]])
    centre = 0.5 * (hull.min(axis=0) + hull.max(axis=0))
    radius = float(np.linalg.norm(hull - centre, axis=1).max())
    return _Candidate(name, category, mesh, np.asarray(face_parts), tuple(part_names), float(scale), rotation,
                      float(-rotated[:, 1].min()), hull, centre, radius, kind)


def _disc_point(rng: np.random.Generator, radius: float) -> np.ndarray:
    r, a = radius * np.sqrt(rng.random()), rng.uniform(0.0, 2.0 * np.pi)
    return np.array([r * np.cos(a), r * np.sin(a)])


def _fits(hull: np.ndarray, centre: np.ndarray, radius: float,
          placed: list[tuple[np.ndarray, np.ndarray, float]], gap: float) -> bool:
    for other_hull, other_centre, other_radius in placed:
        if np.linalg.norm(centre - other_centre) >= radius + other_radius + gap:
            continue  # bounding circles already apart
        if not polygons_separated(hull, other_hull, gap):
            return False
    return True


def _place(cands: list[_Candidate], rng: np.random.Generator, config: SceneConfig, radius: float,
           placed: list[tuple[np.ndarray, np.ndarray, float]], grow: bool) -> list[np.ndarray | None]:
    """Footprint-centre positions (2,) for each candidate (None: left out), appending to ``placed``."""
    out: list[np.ndarray | None] = []
    for cand in cands:
        pos = None
        r = radius
        for attempt in range(config.placement_tries * (40 if grow else 1)):
            if grow and attempt and attempt % config.placement_tries == 0:
                r *= 1.15
            p = _disc_point(rng, max(r - cand.radius, 0.0))
            hull = cand.hull - cand.centre + p
            if _fits(hull, p, cand.radius, placed, config.gap_m):
                pos = p
                placed.append((hull, p, cand.radius))
                break
        if pos is None and grow:  # pragma: no cover - the disc grows far beyond any footprint first
            raise RuntimeError(f"could not place {cand.name} after {config.placement_tries * 40} tries")
        out.append(pos)
    return out


def sample_scene(models: Sequence[ShapeModel], rng: np.random.Generator,
                 config: SceneConfig | None = None) -> Scene:
    """Draw an arrangement of annotated objects (from ``models``) and distractors on a table.

    Args:
        models: the model instances to choose from (one split of a library).
        rng: the only source of randomness.
        config: scene settings (default ``SceneConfig()``).

    Returns:
        The scene; annotated objects get instance ids 1..N in drawing order.
    """
    config = SceneConfig() if config is None else config
    if not isinstance(config, SceneConfig):
        raise ValueError(f"config: expected a SceneConfig, got {type(config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
    models = list(models)
    if not models or not all(isinstance(m, ShapeModel) for m in models):
        raise ValueError("models: expected a non-empty sequence of ShapeModel")
    by_cat: dict[str, list[ShapeModel]] = {}
    for m in models:
        by_cat.setdefault(m.category, []).append(m)
    # NOCS categories in NOCS order, other classes (instance-level objects) in the order of `models`.
    cats = sorted(by_cat, key=lambda c: CATEGORIES.index(c) if c in CATEGORIES else len(CATEGORIES))

    n = int(rng.integers(config.objects[0], config.objects[1] + 1))
    if config.distinct_categories:
        chosen: list[str] = []
        while len(chosen) < n:  # without replacement, refilled when every category is used
            chosen += [cats[i] for i in rng.permutation(len(cats))[: n - len(chosen)]]
    else:
        chosen = [cats[i] for i in rng.integers(len(cats), size=n)]
    cands, used = [], set()
    for cat in chosen:
        pool = [m for m in by_cat[cat] if m.name not in used] or by_cat[cat]
        model = pool[int(rng.integers(len(pool)))]
        used.add(model.name)
        if model.size_m is not None:  # an object of one true size
            scale = float(model.size_m)
        else:
            scale = category_diagonal_m(cat) * rng.uniform(1.0 - config.scale_jitter, 1.0 + config.scale_jitter)
        cands.append(_candidate(rng, model.name, cat, model.mesh, model.face_parts, model.part_names, scale,
                                config))
    n_dis = int(rng.integers(config.distractors[0], config.distractors[1] + 1))
    dis = []
    for k in range(n_dis):
        mesh = make_distractor(rng)
        dis.append(_candidate(rng, f"distractor_{k}", None, mesh, np.zeros(len(mesh.faces), np.int64),
                              ("body",), rng.uniform(*config.distractor_size_m), config))

    # Largest footprints first: they are the hardest to fit.
    area = sum(c.area for c in cands)
    radius = max(config.place_radius_m, float(np.sqrt(area / (np.pi * config.packing))))
    order = sorted(range(len(cands)), key=lambda i: -cands[i].area)
    placed: list[tuple[np.ndarray, np.ndarray, float]] = []
    pos_sorted = _place([cands[i] for i in order], rng, config, radius, placed, grow=True)
    positions: list[np.ndarray | None] = [None] * len(cands)
    for i, p in zip(order, pos_sorted, strict=True):
        positions[i] = p
    spread = [float(np.linalg.norm(p)) + c.radius for c, p in zip(cands, positions, strict=True)]
    outer = max([radius, *spread])
    dis_pos = _place(dis, rng, config, outer + 0.05, placed, grow=False)

    objects, distractors = [], []
    next_id = 1
    for group, pos_list, out in ((cands, positions, objects), (dis, dis_pos, distractors)):
        for cand, p in zip(group, pos_list, strict=True):
            if p is None:
                continue
            n_parts = len(cand.part_names)
            base = random_color(rng)
            colors = np.stack([base if k == 0 or rng.random() < 0.4 else random_color(rng)
                               for k in range(n_parts)])
            xz = p - cand.centre
            out.append(PlacedObject(
                instance_id=next_id, name=cand.name, category=cand.category, mesh=cand.mesh,
                face_parts=cand.face_parts, part_names=cand.part_names, part_colors=colors,
                scale=cand.scale, rotation=cand.rotation, translation=np.array([xz[0], cand.height, xz[1]]),
                footprint=cand.hull + xz, pose_kind=cand.pose_kind))
            next_id += 1
    all_hulls = np.concatenate([o.footprint for o in objects + distractors])
    reach = np.abs(all_hulls).max(axis=0)
    half = tuple(float(reach[i] + rng.uniform(*config.table_margin_m)) for i in range(2))
    centre2 = np.mean([o.translation[[0, 2]] for o in objects], axis=0)
    return Scene(objects=tuple(objects), distractors=tuple(distractors), table_half_extent=half,
                 table_texture=PlaneTexture.random(rng),
                 background_color=tuple(float(v) for v in rng.uniform(10.0, 120.0, size=3)),
                 centre=np.array([centre2[0], 0.0, centre2[1]]))


def _eye_clear(eye: np.ndarray, scene: Scene, clearance: float) -> bool:
    """Whether the camera keeps ``clearance`` from the box (footprint bounds x height) of every object."""
    for o in scene.all_objects:
        lo, hi = o.footprint.min(axis=0), o.footprint.max(axis=0)
        dx = max(lo[0] - eye[0], 0.0, eye[0] - hi[0])
        dz = max(lo[1] - eye[2], 0.0, eye[2] - hi[1])
        dy = max(eye[1] - o.height, 0.0)
        if dx * dx + dy * dy + dz * dz < clearance * clearance:
            return False
    return True


def sample_view(scene: Scene, rng: np.random.Generator, config: SceneConfig | None = None,
                max_tries: int = 100) -> np.ndarray:
    """A random camera looking at a point near the objects.

    Distance, elevation and roll are drawn from the config ranges, azimuth uniformly; views that would put
    the camera within ``camera_clearance_m`` of an object are redrawn (after ``max_tries`` the last draw is
    lifted straight up until it is clear).

    Returns:
        (4, 4) float64 table -> camera transform.
    """
    config = SceneConfig() if config is None else config
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
    for _ in range(max_tries):
        dist = rng.uniform(*config.camera_distance_m)
        elev = np.deg2rad(rng.uniform(*config.camera_elevation_deg))
        azim = rng.uniform(0.0, 2.0 * np.pi)
        off = _disc_point(rng, config.target_jitter_m)
        target = scene.centre + np.array([off[0], rng.uniform(*config.target_height_m), off[1]])
        direction = np.array([np.cos(elev) * np.sin(azim), np.sin(elev), np.cos(elev) * np.cos(azim)])
        eye = target + dist * direction
        roll = np.deg2rad(rng.uniform(-config.camera_roll_deg, config.camera_roll_deg))
        if _eye_clear(eye, scene, config.camera_clearance_m):
            break
    else:  # pragma: no cover - only for extreme configs (huge objects, tiny distances)
        top = max(o.height for o in scene.all_objects)
        eye = np.array([eye[0], max(eye[1], top + config.camera_clearance_m), eye[2]])
    return look_at(eye, target, roll)
