"""Vectorised numpy z-buffer rasteriser for synthetic RGB-D frames (depth, instances, NOCS, colour).

Conventions:
    * Camera frame is OpenCV's: x right, y down, z forward; depth is z in metres.
    * Pixel (row v, col u) samples the ray through the image point (u, v) itself, i.e. pixel centres sit
      at integer coordinates, the convention of ``fsnet.geometry.camera`` and of the NOCS code: back-
      projecting a rendered depth with X = z K^-1 [u, v, 1]^T gives points exactly on the surface.
    * Both sides of every triangle are rendered by default (``cull_backfaces=False``), so open surfaces
      (a bowl seen from above, thin walls) have no holes and the nearest surface wins, which is what a ray
      caster returns for any mesh. With ``cull_backfaces=True`` triangles whose normal (right-hand winding)
      points away from the camera are skipped: the same image for closed, outward-wound meshes, for about
      half the work. Output normals always face the camera.
    * Near plane: triangles with any vertex closer than ``near`` are dropped, not clipped (so a triangle
      crossing the near plane vanishes whole). Scene objects sit 0.4-1.2 m from the camera, so this never
      bites there; the table plane is analytic and is clipped exactly per pixel.

Algorithm: vertices are projected once; per triangle, the rows of its pixel bounding box are expanded
and on each row its lower and upper edges give the exact span of pixel centres inside. An edge's bound
x_ref + slope (y - y_ref) is computed from its end points in a canonical order (lower-y end first), so the
two triangles of a shared edge get bit-identical bounds and meshes are watertight: a pixel centre on a
shared edge goes to both, never to neither. All (pixel, triangle) candidates of the spans are expanded
with ``np.repeat`` in chunks, and one ``np.maximum.at`` over a packed int64 key (float32 bits of 1/z,
face index; ties go to the larger face index) keeps the nearest triangle per pixel. Depth, perspective-
correct weights, attributes and normals are then recomputed in float64 at the winning pixels only. The
table plane is a per-pixel ray-plane intersection (float32) composited by depth. Timings (640x480, plane
+ 5 meshes of 2-3k triangles, one core): ``experiments/bench_render.py``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from fsnet.constants import NOCS_REAL_INTRINSICS

BACKGROUND_FACE = -1
"""``face_index`` of pixels with no surface."""
PLANE_FACE = -2
"""``face_index`` of pixels showing the analytic table plane."""
BACKGROUND_LABEL = -1
"""``face_label`` of pixels with no surface."""

TEXTURE_KINDS = ("solid", "checker", "stripes", "noise")


def _as_float_array(x: object, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    """Float64 array with the given trailing shape (``-1`` = any) and finite values, else ValueError."""
    arr = np.asarray(x, dtype=np.float64)
    ok = arr.ndim == len(shape_tail) and all(t in (-1, s) for s, t in zip(arr.shape, shape_tail, strict=True))
    if not ok:
        want = "(" + ", ".join("N" if t == -1 else str(t) for t in shape_tail) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError(f"{name}: expected a non-zero vector, got {v.tolist()}")
    return v / n


def _rgb(x: object, name: str) -> np.ndarray:
    arr = _as_float_array(x, (3,), name)
    if np.any(arr < 0) or np.any(arr > 255):
        raise ValueError(f"{name}: expected RGB values in [0, 255], got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with an image size (pixels; pixel centres at integer coordinates)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"Camera: focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"Camera: image size must be >= 1, got {self.width}x{self.height}")
        if int(self.width) * int(self.height) >= 2**31:
            raise ValueError(f"Camera: image of {self.width}x{self.height} pixels is too large")

    @classmethod
    def from_intrinsics(cls, params: Mapping[str, float]) -> Camera:
        """From a mapping with keys fx, fy, cx, cy, width, height (e.g. ``NOCS_REAL_INTRINSICS``)."""
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in params]
        if missing:
            raise ValueError(f"Camera.from_intrinsics: missing keys {missing}; got {sorted(params)}")
        return cls(float(params["fx"]), float(params["fy"]), float(params["cx"]), float(params["cy"]),
                   int(params["width"]), int(params["height"]))

    @classmethod
    def nocs_real(cls) -> Camera:
        """The NOCS-REAL camera, 640x480 (``fsnet.constants.NOCS_REAL_INTRINSICS``)."""
        return cls.from_intrinsics(NOCS_REAL_INTRINSICS)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsics matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self) -> np.ndarray:
        """(H, W, 3) float64 ray directions with z = 1 through every pixel centre (u, v)."""
        u = (np.arange(self.width, dtype=np.float64) - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float64) - self.cy) / self.fy
        out = np.ones((self.height, self.width, 3))
        out[..., 0] = u[None, :]
        out[..., 1] = v[:, None]
        return out


@dataclass(frozen=True)
class Light:
    """Directional light for Lambert + ambient + Blinn-Phong shading (camera frame).

    Attributes:
        direction: (3,) unit vector from the surface towards the light, camera frame.
        intensity: diffuse (and specular) intensity, >= 0.
        ambient: ambient term, >= 0 (colour = albedo * (ambient + intensity * max(0, n.l)) + specular).
        specular: specular strength in [0, 1], as a fraction of white.
        shininess: Blinn-Phong exponent, > 0.
    """

    direction: tuple[float, float, float] = (0.3, -0.6, -0.75)
    intensity: float = 0.75
    ambient: float = 0.3
    specular: float = 0.1
    shininess: float = 30.0

    def __post_init__(self) -> None:
        d = _unit(_as_float_array(self.direction, (3,), "Light.direction"), "Light.direction")
        object.__setattr__(self, "direction", tuple(float(x) for x in d))
        if self.intensity < 0 or self.ambient < 0:
            raise ValueError(f"Light: intensity and ambient must be >= 0, got {self.intensity}, "
                             f"{self.ambient}")
        if not 0 <= self.specular <= 1 or self.shininess <= 0:
            raise ValueError(f"Light: expected specular in [0, 1] and shininess > 0, got "
                             f"{self.specular}, {self.shininess}")

    @classmethod
    def random(cls, rng: np.random.Generator) -> Light:
        """A light from above and in front of the scene, with random direction and strengths."""
        # Within ~60 degrees of "up and towards the camera" (camera y is down, z forward).
        axis = np.array([0.0, -0.6, -0.8])
        while True:
            d = axis + rng.normal(scale=0.6, size=3)
            if np.linalg.norm(d) > 1e-3 and np.dot(d, axis) / np.linalg.norm(d) > 0.5:
                break
        return cls(direction=tuple(d / np.linalg.norm(d)), intensity=float(rng.uniform(0.5, 1.0)),
                   ambient=float(rng.uniform(0.15, 0.4)), specular=float(rng.uniform(0.0, 0.3)),
                   shininess=float(rng.uniform(8.0, 64.0)))


@dataclass(frozen=True, eq=False)
class PlaneTexture:
    """Procedural albedo on the table plane, evaluated at in-plane coordinates (a, b) in metres.

    Attributes:
        kind: one of "solid", "checker", "stripes", "noise".
        color_a, color_b: (3,) RGB in [0, 255]; "solid" uses ``color_a`` only.
        period_m: checker cell / stripe width in metres (> 0).
        angle_rad: rotation of the stripes in the plane.
        noise_grid: (G, G) values in [0, 1] for "noise" (value noise, bilinear, periodic; three octaves).
        noise_cell_m: size of one noise grid cell at the coarsest octave, metres (> 0).
    """

    kind: str = "solid"
    color_a: tuple[float, float, float] = (150.0, 120.0, 90.0)
    color_b: tuple[float, float, float] = (90.0, 70.0, 50.0)
    period_m: float = 0.05
    angle_rad: float = 0.0
    noise_grid: np.ndarray | None = None
    noise_cell_m: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise ValueError(f"PlaneTexture.kind: expected one of {TEXTURE_KINDS}, got {self.kind!r}")
        _rgb(self.color_a, "PlaneTexture.color_a")
        _rgb(self.color_b, "PlaneTexture.color_b")
        if not (self.period_m > 0 and self.noise_cell_m > 0):
            raise ValueError(f"PlaneTexture: period_m and noise_cell_m must be > 0, got "
                             f"{self.period_m}, {self.noise_cell_m}")
        if self.kind == "noise":
            if self.noise_grid is None:
                raise ValueError("PlaneTexture: kind 'noise' needs a noise_grid (G, G); "
                                 "use PlaneTexture.random")
            g = np.asarray(self.noise_grid, dtype=np.float64)
            if g.ndim != 2 or g.shape[0] != g.shape[1] or g.shape[0] < 2:
                raise ValueError(f"PlaneTexture.noise_grid: expected shape (G, G), G >= 2, got {g.shape}")

    @classmethod
    def random(cls, rng: np.random.Generator) -> PlaneTexture:
        """A random texture kind, colour pair and scale."""
        kind = str(rng.choice(TEXTURE_KINDS))
        base = rng.uniform(40.0, 230.0, size=3)
        other = np.clip(base * rng.uniform(0.4, 0.9) + rng.normal(scale=15.0, size=3), 0.0, 255.0)
        return cls(kind=kind, color_a=tuple(base), color_b=tuple(other),
                   period_m=float(rng.uniform(0.02, 0.15)), angle_rad=float(rng.uniform(0.0, np.pi)),
                   noise_grid=rng.random((32, 32)), noise_cell_m=float(rng.uniform(0.02, 0.2)))

    def mix(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Blend weight t (...) float32 in [0, 1] at plane coordinates a, b: (...) metres.

        The albedo is ``color_a + t * (color_b - color_a)``.
        """
        a = np.asarray(a, dtype=np.float32)
        b = np.asarray(b, dtype=np.float32)
        if self.kind == "solid":
            return np.zeros(a.shape, dtype=np.float32)
        inv_period = np.float32(1.0 / self.period_m)
        if self.kind == "checker":
            cells = np.floor(a * inv_period) + np.floor(b * inv_period)
        elif self.kind == "stripes":
            cells = np.floor((np.float32(np.cos(self.angle_rad)) * a + np.float32(np.sin(self.angle_rad)) * b)
                             * inv_period)
        else:
            grid = np.asarray(self.noise_grid, dtype=np.float32)
            t = np.zeros(a.shape, dtype=np.float32)
            for octave, weight in enumerate((0.57, 0.29, 0.14)):
                scale = np.float32(2**octave / self.noise_cell_m)
                t += np.float32(weight) * _value_noise(grid, a * scale, b * scale)
            return t
        return cells - np.float32(2.0) * np.floor(cells * np.float32(0.5))  # parity, 0 or 1

    def albedo(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """RGB albedo (..., 3) float32 in [0, 255] at plane coordinates a, b: (...) metres."""
        t = self.mix(a, b)
        ca, cb = np.asarray(self.color_a, dtype=np.float32), np.asarray(self.color_b, dtype=np.float32)
        return np.stack([ca[i] + t * (cb[i] - ca[i]) for i in range(3)], axis=-1)


def _value_noise(grid: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a periodic (G, G) float32 grid at grid coordinates s (rows), t (cols).

    Uses ``cv2.remap`` with wrap-around borders (fixed-point weights, 1/32 steps: fine for a texture).
    """
    g = grid.shape[0]
    shape = s.shape
    # remap wants 2D maps with moderate sides and coordinates: wrap first, lay out as rows of 1024.
    g32 = np.float32(g)
    s, t = s.ravel(), t.ravel()
    s = s - np.floor(s / g32) * g32
    t = t - np.floor(t / g32) * g32
    n = s.size
    pad = (-n) % 1024
    if pad:
        s, t = np.pad(s, (0, pad)), np.pad(t, (0, pad))
    out = cv2.remap(grid, t.reshape(-1, 1024), s.reshape(-1, 1024), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP)
    return out.ravel()[:n].reshape(shape)


@dataclass(frozen=True, eq=False)
class TablePlane:
    """Analytic table plane (rendered by per-pixel ray-plane intersection, exact near-plane clipping).

    Attributes:
        point: (3,) a point on the plane, metres, camera frame (the texture origin).
        normal: (3,) plane normal, camera frame (either sign; output normals face the camera).
        axis_u: (3,) in-plane direction of the texture coordinate a (made orthogonal to ``normal``);
            b runs along normal x axis_u.
        half_extent: None for an infinite plane, or (2,) half sizes (metres) along axis_u and b for a
            rectangular table centred at ``point``.
        texture: the plane's albedo.
        instance_id: ``instance`` value of plane pixels.
        label: ``face_label`` value of plane pixels.
    """

    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    axis_u: tuple[float, float, float] = (1.0, 0.0, 0.0)
    half_extent: tuple[float, float] | None = None
    texture: PlaneTexture = field(default_factory=PlaneTexture)
    instance_id: int = 0
    label: int = 0

    def __post_init__(self) -> None:
        _as_float_array(self.point, (3,), "TablePlane.point")
        n = _unit(_as_float_array(self.normal, (3,), "TablePlane.normal"), "TablePlane.normal")
        u = _as_float_array(self.axis_u, (3,), "TablePlane.axis_u")
        u = u - np.dot(u, n) * n
        if np.linalg.norm(u) < 1e-9:
            raise ValueError("TablePlane.axis_u: must not be parallel to the normal")
        object.__setattr__(self, "normal", tuple(float(x) for x in n))
        object.__setattr__(self, "axis_u", tuple(float(x) for x in u / np.linalg.norm(u)))
        if self.half_extent is not None:
            he = _as_float_array(self.half_extent, (2,), "TablePlane.half_extent")
            if np.any(he <= 0):
                raise ValueError(f"TablePlane.half_extent: expected > 0, got {he.tolist()}")
        for name in ("instance_id", "label"):
            val = getattr(self, name)
            if not isinstance(val, int | np.integer) or abs(int(val)) >= 2**31:
                raise ValueError(f"TablePlane.{name}: expected an int32, got {val!r}")
        if not isinstance(self.texture, PlaneTexture):
            raise ValueError(f"TablePlane.texture: expected a PlaneTexture, got "
                             f"{type(self.texture).__name__}")

    @classmethod
    def from_pose(cls, table_to_camera: np.ndarray, **kwargs: object) -> TablePlane:
        """Plane y = 0 of a table frame (y up) given as a (4, 4) table->camera transform.

        The table's x axis becomes ``axis_u``, its origin the texture origin; other fields via kwargs.
        """
        T = _as_float_array(table_to_camera, (4, 4), "table_to_camera")
        return cls(point=tuple(T[:3, 3]), normal=tuple(T[:3, 1]), axis_u=tuple(T[:3, 0]), **kwargs)


@dataclass(frozen=True, eq=False)
class SceneObject:
    """A triangle mesh to render.

    Attributes:
        vertices: (V, 3) metres, camera frame; or model frame when ``pose`` is given.
        faces: (F, 3) vertex indices.
        instance_id: value of this object's pixels in ``RenderOutput.instance``.
        pose: optional (4, 4) model->camera transform (rotation times scale, plus translation, metres).
        attributes: optional (V, C) per-vertex values interpolated perspective-correctly (e.g. model
            coordinates for the NOCS map). All objects with attributes must share C.
        color: (3,) RGB base colour in [0, 255].
        face_labels: optional (F,) int per-face labels (e.g. 1 = handle); 0 when absent.
        vertex_normals: optional (V, 3) normals in the frame of ``vertices``: interpolated for shading
            and ``normals``; without them the flat face normal is used.
    """

    vertices: np.ndarray
    faces: np.ndarray
    instance_id: int
    pose: np.ndarray | None = None
    attributes: np.ndarray | None = None
    color: tuple[float, float, float] = (180.0, 180.0, 180.0)
    face_labels: np.ndarray | None = None
    vertex_normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = _as_float_array(self.vertices, (-1, 3), "SceneObject.vertices")
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"SceneObject.faces: expected int (F, 3), got {f.dtype} {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise ValueError(f"SceneObject.faces: indices must lie in [0, {v.shape[0]}), got "
                             f"[{f.min()}, {f.max()}]")
        if not isinstance(self.instance_id, int | np.integer) or abs(int(self.instance_id)) >= 2**31:
            raise ValueError(f"SceneObject.instance_id: expected an int32, got {self.instance_id!r}")
        if self.pose is not None:
            p = _as_float_array(self.pose, (4, 4), "SceneObject.pose")
            if not np.allclose(p[3], [0.0, 0.0, 0.0, 1.0]):
                raise ValueError(f"SceneObject.pose: last row must be [0, 0, 0, 1], got {p[3].tolist()}")
        if self.attributes is not None:
            a = _as_float_array(self.attributes, (-1, -1), "SceneObject.attributes")
            if a.shape[0] != v.shape[0]:
                raise ValueError(f"SceneObject.attributes: expected ({v.shape[0]}, C), got {a.shape}")
        _rgb(self.color, "SceneObject.color")
        if self.face_labels is not None:
            lab = np.asarray(self.face_labels)
            if lab.shape != (f.shape[0],) or not np.issubdtype(lab.dtype, np.integer):
                raise ValueError(f"SceneObject.face_labels: expected int ({f.shape[0]},), got "
                                 f"{lab.dtype} {lab.shape}")
        if self.vertex_normals is not None:
            _as_float_array(self.vertex_normals, (v.shape[0], 3), "SceneObject.vertex_normals")

    @classmethod
    def from_trimesh(cls, mesh: object, instance_id: int, pose: np.ndarray | None = None,
                     model_coords_as_attributes: bool = True, smooth: bool = False,
                     **kwargs: object) -> SceneObject:
        """From a ``trimesh.Trimesh`` in model frame.

        Args:
            mesh: the mesh (``vertices``, ``faces``, and ``vertex_normals`` when ``smooth``).
            instance_id: instance id of its pixels.
            pose: (4, 4) model->camera transform, or None when the mesh is already in camera frame.
            model_coords_as_attributes: use the model vertices (V, 3) as attributes (the NOCS map).
            smooth: interpolate the mesh's vertex normals instead of flat face normals.
            **kwargs: color, face_labels.
        """
        verts = np.asarray(mesh.vertices, dtype=np.float64)
        return cls(vertices=verts, faces=np.asarray(mesh.faces, dtype=np.int64), instance_id=instance_id,
                   pose=pose, attributes=verts if model_coords_as_attributes else None,
                   vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float64) if smooth else None,
                   **kwargs)


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """Rendered buffers (H, W = camera height, width).

    Attributes:
        depth: (H, W) float32 metres (z), 0 = no surface.
        instance: (H, W) int32 instance ids, ``background_id`` where there is no surface.
        face_index: (H, W) int32 global face index (faces of all objects concatenated in input order,
            see ``face_offsets``); ``BACKGROUND_FACE`` (-1) for none, ``PLANE_FACE`` (-2) for the plane.
        attributes: (H, W, C) float32 perspective-correct interpolated attributes, 0 elsewhere.
        normals: (H, W, 3) float32 unit normals, camera frame, facing the camera; 0 where no surface.
        face_label: (H, W) int32 per-face label, ``BACKGROUND_LABEL`` (-1) where there is no surface.
        color: (H, W, 3) uint8 shaded RGB.
        face_offsets: (n_objects + 1,) int64; object k owns global faces [offsets[k], offsets[k+1]).
    """

    depth: np.ndarray
    instance: np.ndarray
    face_index: np.ndarray
    attributes: np.ndarray
    normals: np.ndarray
    face_label: np.ndarray
    color: np.ndarray
    face_offsets: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels with a surface."""
        return self.depth > 0


@dataclass
class _Scene:
    """All objects concatenated, camera frame (float64)."""

    verts: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3) global vertex indices
    face_instance: np.ndarray  # (F,) int32
    face_label: np.ndarray  # (F,) int32
    face_color: np.ndarray  # (F, 3) float64
    attributes_t: np.ndarray  # (C, V) float64, channel-major
    vertex_normals: np.ndarray | None  # (V, 3) or None when no object has them
    face_smooth: np.ndarray  # (F,) bool: use vertex normals
    offsets: np.ndarray  # (n + 1,)


def _gather_scene(objects: Sequence[SceneObject]) -> _Scene:
    if not all(isinstance(o, SceneObject) for o in objects):
        got = [type(o).__name__ for o in objects]
        raise ValueError(f"objects: expected a sequence of SceneObject, got {got}")
    chans = {np.asarray(o.attributes).shape[1] for o in objects if o.attributes is not None}
    if len(chans) > 1:
        raise ValueError(f"objects: all attributes must have the same number of channels, got "
                         f"{sorted(chans)}")
    n_chan = chans.pop() if chans else 0
    any_smooth = any(o.vertex_normals is not None for o in objects)
    verts, faces, inst, labels, colors, attrs, normals, smooth = [], [], [], [], [], [], [], []
    offsets, v_off = [0], 0
    for o in objects:
        v = np.asarray(o.vertices, dtype=np.float64)
        f = np.asarray(o.faces, dtype=np.int64)
        vn = None if o.vertex_normals is None else np.asarray(o.vertex_normals, dtype=np.float64)
        if o.pose is not None:
            pose = np.asarray(o.pose, dtype=np.float64)
            v = v @ pose[:3, :3].T + pose[:3, 3]
            if vn is not None:
                # Normals transform with the inverse transpose (the pose may scale anisotropically).
                vn = vn @ np.linalg.inv(pose[:3, :3])
        verts.append(v)
        faces.append(f + v_off)
        inst.append(np.full(len(f), int(o.instance_id), dtype=np.int32))
        labels.append(np.zeros(len(f), np.int32) if o.face_labels is None
                      else np.asarray(o.face_labels).astype(np.int32))
        colors.append(np.broadcast_to(np.asarray(o.color, dtype=np.float64), (len(f), 3)))
        attrs.append(np.zeros((len(v), n_chan)) if o.attributes is None
                     else np.asarray(o.attributes, dtype=np.float64))
        if any_smooth:
            normals.append(np.zeros((len(v), 3)) if vn is None else vn)
        smooth.append(np.full(len(f), vn is not None))
        v_off += len(v)
        offsets.append(offsets[-1] + len(f))

    def cat(xs: list[np.ndarray], shape: tuple[int, ...], dtype: type) -> np.ndarray:
        return np.concatenate(xs).astype(dtype, copy=False) if xs else np.zeros(shape, dtype)

    return _Scene(verts=cat(verts, (0, 3), np.float64), faces=cat(faces, (0, 3), np.int64),
                  face_instance=cat(inst, (0,), np.int32), face_label=cat(labels, (0,), np.int32),
                  face_color=cat(colors, (0, 3), np.float64),
                  attributes_t=np.ascontiguousarray(cat(attrs, (0, n_chan), np.float64).T),
                  vertex_normals=np.concatenate(normals) if any_smooth else None,
                  face_smooth=cat(smooth, (0,), bool), offsets=np.asarray(offsets, dtype=np.int64))


@dataclass
class _Raster:
    """Screen-space triangles kept for rasterisation (float64)."""

    face: np.ndarray  # (T,) global face index
    # (9, T): perspective weights w_i = (E_i / |area2|) / z_i = W[i] x + W[3 + i] y + W[6 + i];
    # their sum is 1 / z.
    weights: np.ndarray
    normal: np.ndarray  # (3, T) unit geometric normal (right-hand winding), camera frame
    # (15, T): (slope, x_ref, y_ref) of 2 lower and 2 upper span edges, then p, q, s of 1/z = p x + q y + s.
    spans: np.ndarray
    y_lo: np.ndarray  # (T,) int64 first and last pixel rows, clipped to the image
    y_hi: np.ndarray


def _setup_triangles(scene: _Scene, cam: Camera, near: float, cull_backfaces: bool) -> _Raster:
    # Structure of arrays: numpy reductions over a trailing axis of 3 are slow, 1D columns are not.
    v, f = scene.verts, scene.faces
    # Per vertex, so shared vertices project identically. Vertices before the near plane get a dummy
    # depth of 1 (no inf / NaN): their triangles are dropped below.
    z_safe = np.where(v[:, 2] >= near, v[:, 2], 1.0)
    xs = cam.fx * v[:, 0] / z_safe + cam.cx
    ys = cam.fy * v[:, 1] / z_safe + cam.cy
    i0, i1, i2 = f[:, 0], f[:, 1], f[:, 2]
    z0, z1, z2 = v[i0, 2], v[i1, 2], v[i2, 2]
    x0, x1, x2, y0, y1, y2 = xs[i0], xs[i1], xs[i2], ys[i0], ys[i1], ys[i2]
    area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)  # twice the signed screen area
    y_lo = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2)), 0.0)
    y_hi = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2)), cam.height - 1.0)
    keep = (z0 >= near) & (z1 >= near) & (z2 >= near) & (area2 != 0) & (y_lo <= y_hi)
    keep &= (np.maximum(np.maximum(x0, x1), x2) >= 0) & (np.minimum(np.minimum(x0, x1), x2) <= cam.width - 1)
    p0 = v[i0]
    e1, e2 = v[i1] - p0, v[i2] - p0
    n = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1], e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                  e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
    if cull_backfaces:
        keep &= n[:, 0] * p0[:, 0] + n[:, 1] * p0[:, 1] + n[:, 2] * p0[:, 2] < 0
    idx = np.flatnonzero(keep)
    x0, x1, x2, y0, y1, y2 = x0[idx], x1[idx], x2[idx], y0[idx], y1[idx], y2[idx]
    sign = np.sign(area2[idx])
    # Edge i joins vertices j = i + 1 and k = i + 2: E_i = a x + b y + c, oriented to be >= 0 inside, and
    # E_i(vertex i) = |area2|, so E_i / |area2| is the screen-space barycentric of vertex i.
    verts2d = ((x0, y0), (x1, y1), (x2, y2))
    a, b, c, edges = [], [], [], []
    for i in range(3):
        (xj, yj), (xk, yk) = verts2d[(i + 1) % 3], verts2d[(i + 2) % 3]
        a.append((yj - yk) * sign)
        b.append((xk - xj) * sign)
        c.append((xj * yk - xk * yj) * sign)
        # Span bound on row y: x >= bound if a_i > 0 ("lower"), x <= bound if a_i < 0 ("upper");
        # horizontal edges (a_i == 0) only bound the rows, which the row range already does. The bound
        # is x_ref + slope (y - y_ref) with the edge's lower-y end as reference. Computed from the end
        # points in this canonical order it is bit-identical for both triangles sharing the edge, which
        # take ceil(bound).. and ..floor(bound): the spans are watertight.
        first_j = yj < yk
        x_ref, y_ref = np.where(first_j, xj, xk), np.where(first_j, yj, yk)
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = (np.where(first_j, xk, xj) - x_ref) / (np.where(first_j, yk, yj) - y_ref)
        edges.append((slope, x_ref, y_ref))
    # Each non-degenerate triangle has one or two lower and one or two upper edges (the a_i sum to 0):
    # keep the first and the last of each kind (the same edge when there is one).
    span_cols = []
    for is_kind in (lambda ai: ai > 0, lambda ai: ai < 0):
        k0, k1, k2 = (is_kind(ai) for ai in a)
        first = np.where(k0, 0, np.where(k1, 1, 2))
        last = np.where(k2, 2, np.where(k1, 1, 0))
        for pick in (first, last):
            for q in range(3):
                span_cols.append(np.where(pick == 0, edges[0][q],
                                          np.where(pick == 1, edges[1][q], edges[2][q])))
    area_abs = np.abs(area2[idx])
    # Perspective weights: barycentric / z, affine in screen space; their sum p x + q y + s is 1 / z.
    wgt = [1.0 / (zi[idx] * area_abs) for zi in (z0, z1, z2)]
    weights = np.stack([coef[i] * wgt[i] for coef in (a, b, c) for i in range(3)])
    span_cols.extend(weights[3 * r] + weights[3 * r + 1] + weights[3 * r + 2] for r in range(3))
    nk = n[idx].T
    normal = nk / np.sqrt(nk[0] ** 2 + nk[1] ** 2 + nk[2] ** 2)
    return _Raster(face=idx, weights=weights, normal=normal, spans=np.stack(span_cols),
                   y_lo=y_lo[idx].astype(np.int64), y_hi=y_hi[idx].astype(np.int64))


def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For counts (N,): owner (sum,) index into counts, and local (sum,) position 0..count-1."""
    owner = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(len(owner), dtype=np.int64) - starts[owner]
    return owner, local


def _rasterise(r: _Raster, cam: Camera, max_candidates: int) -> np.ndarray:
    """Z-buffer: (H * W,) int64 packed keys (float32 bits of 1/z << 32 | global face), -1 = empty."""
    width = cam.width
    keys = np.full(cam.width * cam.height, -1, dtype=np.int64)
    if len(r.face) == 0:
        return keys
    row_tri, dy = _expand(r.y_hi - r.y_lo + 1)
    y = (r.y_lo[row_tri] + dy).astype(np.float64)
    sp = np.take(r.spans, row_tri, axis=1)  # (15, R)
    lo = np.maximum(sp[1] + sp[0] * (y - sp[2]), sp[4] + sp[3] * (y - sp[5]))
    hi = np.minimum(sp[7] + sp[6] * (y - sp[8]), sp[10] + sp[9] * (y - sp[11]))
    x0 = np.maximum(np.ceil(lo), 0.0)
    x1 = np.minimum(np.floor(hi), width - 1.0)
    count = np.maximum(x1 - x0 + 1.0, 0.0).astype(np.int64)
    keep = np.flatnonzero(count)
    if len(keep) == 0:
        return keys
    row_tri, y, x0, count, sp = row_tri[keep], y[keep], x0[keep], count[keep], sp[12:, keep]
    row_base = (sp[0] * x0 + sp[1] * y + sp[2]).astype(np.float32)
    row_step = sp[0].astype(np.float32)
    row_pix = (y * width + x0).astype(np.int64)
    row_face = r.face[row_tri].astype(np.int64)
    # Chunks of whole rows with at most max_candidates pixels each (one row has at most W).
    ends = np.cumsum(count)
    cuts = np.searchsorted(ends, np.arange(max_candidates, int(ends[-1]), max_candidates), side="right")
    for lo_row, hi_row in zip(np.r_[0, cuts], np.r_[cuts, len(count)], strict=True):
        if hi_row <= lo_row:
            continue
        sl = slice(lo_row, hi_row)
        owner, dx = _expand(count[sl])
        inv_z = row_base[sl][owner] + row_step[sl][owner] * dx.astype(np.float32)
        # Positive float32 bits order like the floats, so the max key is the nearest surface; ties go to
        # the larger face index, deterministically.
        bits = np.maximum(inv_z, np.float32(1e-30)).view(np.int32).astype(np.int64)
        np.maximum.at(keys, row_pix[sl][owner] + dx, (bits << 32) | row_face[sl][owner])
    return keys


def _plane_dense(plane: TablePlane, cam: Camera,
                 near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ray-plane intersection for every pixel, by broadcasting a column and a row vector (float32).

    Returns:
        hit: (H, W) bool; depth: (H, W) float32 metres (0 where not hit); a, b: (H, W) float32 in-plane
        coordinates, metres.
    """
    n, p0, eu = np.asarray(plane.normal), np.asarray(plane.point), np.asarray(plane.axis_u)
    ev = np.cross(n, eu)
    u = ((np.arange(cam.width) - cam.cx) / cam.fx).astype(np.float32)[None, :]
    v = ((np.arange(cam.height) - cam.cy) / cam.fy).astype(np.float32)[:, None]
    f32 = np.float32
    with np.errstate(divide="ignore", invalid="ignore"):
        t = f32(np.dot(n, p0)) / ((f32(n[0]) * u + f32(n[2])) + f32(n[1]) * v)  # rays have z = 1: t = depth
    hit = t >= near  # false for NaN and inf too
    t[~hit] = 0.0
    # (t r - p0) . e for both in-plane axes, with r . e separable in (row, col).
    a = t * ((f32(eu[0]) * u + f32(eu[2])) + f32(eu[1]) * v) - f32(np.dot(eu, p0))
    b = t * ((f32(ev[0]) * u + f32(ev[2])) + f32(ev[1]) * v) - f32(np.dot(ev, p0))
    if plane.half_extent is not None:
        hit &= (np.abs(a) <= plane.half_extent[0]) & (np.abs(b) <= plane.half_extent[1])
        t[~hit] = 0.0
    return hit, t, a, b


def _shade_plane(plane: TablePlane, cam: Camera, a: np.ndarray, b: np.ndarray, light: Light,
                 normal: np.ndarray) -> list[np.ndarray]:
    """Shaded plane colour as 3 (H, W) float32 channels; ``normal`` (3,) faces the camera (constant)."""
    l_dir = np.asarray(light.direction)
    lambert = max(float(normal @ l_dir), 0.0)
    gain = np.float32(light.ambient + light.intensity * lambert)
    t = plane.texture.mix(a, b)
    ca, cb = np.asarray(plane.texture.color_a), np.asarray(plane.texture.color_b)
    f32 = np.float32
    spec = None
    if light.specular > 0 and lambert > 0:
        u = ((np.arange(cam.width) - cam.cx) / cam.fx).astype(np.float32)[None, :]
        v = ((np.arange(cam.height) - cam.cy) / cam.fy).astype(np.float32)[:, None]
        inv_len = f32(1.0) / np.sqrt((u * u + f32(1.0)) + v * v)
        n_ray = (f32(normal[0]) * u + f32(normal[2])) + f32(normal[1]) * v
        l_ray = (f32(l_dir[0]) * u + f32(l_dir[2])) + f32(l_dir[1]) * v
        # n . h with view = -r / |r| and h = (view + l) / |view + l|, |view + l|^2 = 2 + 2 view . l.
        half_len = np.sqrt(np.maximum(f32(2.0) - f32(2.0) * l_ray * inv_len, f32(1e-12)))
        n_half = (f32(normal @ l_dir) - n_ray * inv_len) / half_len
        # x ** shininess as exp(shininess log x): several times faster than np.power.
        with np.errstate(divide="ignore"):
            spec = np.exp(f32(light.shininess) * np.log(np.maximum(n_half, f32(0.0))))
        spec *= f32(255.0 * light.specular * light.intensity)
    out = []
    for i in range(3):
        ch = t * f32(gain * (cb[i] - ca[i]))
        ch += f32(gain * ca[i])
        if spec is not None:
            ch += spec
        out.append(ch)
    return out


def render(objects: Sequence[SceneObject], camera: Camera, plane: TablePlane | None = None,
           light: Light | None = None, *, near: float = 0.05, cull_backfaces: bool = False,
           background_id: int = -1, background_color: tuple[float, float, float] = (0.0, 0.0, 0.0),
           max_candidates: int = 1 << 21) -> RenderOutput:
    """Render depth, instance ids, face indices, attributes, normals, labels and colour.

    Args:
        objects: meshes to render (any number, possibly none).
        camera: pinhole camera and image size.
        plane: optional analytic table plane.
        light: shading light (default ``Light()``; use ``Light.random(rng)`` for variety).
        near: near plane distance, metres (> 0); triangles with a vertex closer are dropped.
        cull_backfaces: skip triangles facing away from the camera (exact for closed, outward-wound meshes).
        background_id: ``instance`` value where there is no surface.
        background_color: RGB of pixels with no surface.
        max_candidates: cap on (pixel, triangle) candidates processed at once (memory bound, >= W).

    Returns:
        A ``RenderOutput`` with (H, W) buffers.
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera, got {type(camera).__name__}")
    if plane is not None and not isinstance(plane, TablePlane):
        raise ValueError(f"plane: expected a TablePlane or None, got {type(plane).__name__}")
    light = Light() if light is None else light
    if not isinstance(light, Light):
        raise ValueError(f"light: expected a Light or None, got {type(light).__name__}")
    if not near > 0:
        raise ValueError(f"near: expected > 0 metres, got {near}")
    if max_candidates < camera.width:
        raise ValueError(f"max_candidates: expected >= image width {camera.width}, got {max_candidates}")
    if not isinstance(background_id, int | np.integer):
        raise ValueError(f"background_id: expected an int, got {background_id!r}")
    bg_rgb = _rgb(background_color, "background_color").astype(np.float32)
    h, w = camera.height, camera.width
    scene = _gather_scene(list(objects))
    raster = _setup_triangles(scene, camera, near, cull_backfaces)
    keys = _rasterise(raster, camera, max_candidates)

    # Winning triangles: exact float64 perspective-correct weights and depth (the z-buffer ordered with
    # float32 1/z). All per-pixel arrays are 1D columns: numpy is slow on trailing axes of length 3.
    pix = np.flatnonzero(keys >= 0)
    face = keys[pix] & 0xFFFFFFFF
    px, py = (pix % w).astype(np.float64), (pix // w).astype(np.float64)
    tri_of_face = np.empty(len(scene.faces), dtype=np.int64)
    tri_of_face[raster.face] = np.arange(len(raster.face))
    t = tri_of_face[face]
    wt = np.take(raster.weights, t, axis=1)  # (9, M)
    wz = wt[0:3] * px + wt[3:6] * py + wt[6:9]  # (3, M)
    mesh_depth = 1.0 / (wz[0] + wz[1] + wz[2])
    wz *= mesh_depth

    n_chan = scene.attributes_t.shape[0]
    if plane is not None:
        hit, depth, pa, pb = _plane_dense(plane, camera, near)
        # A mesh pixel shows unless the plane is strictly nearer there.
        front = ~hit.reshape(-1)[pix] | (mesh_depth <= depth.reshape(-1)[pix])
        pix, face, t, mesh_depth, px, py = (x[front] for x in (pix, face, t, mesh_depth, px, py))
        wz = wz[:, front]
        n_plane = np.asarray(plane.normal)
        if np.dot(n_plane, plane.point) > 0:  # every visible plane point X has n . X = n . point
            n_plane = -n_plane
        instance = np.where(hit, np.int32(plane.instance_id), np.int32(background_id))
        face_index = np.where(hit, np.int32(PLANE_FACE), np.int32(BACKGROUND_FACE))
        face_label = np.where(hit, np.int32(plane.label), np.int32(BACKGROUND_LABEL))
        normal_ch = [np.where(hit, np.float32(n_plane[i]), np.float32(0.0)) for i in range(3)]
        color_ch = _shade_plane(plane, camera, pa, pb, light, n_plane)
        for i in range(3):
            color_ch[i][~hit] = bg_rgb[i]
    else:
        depth = np.zeros((h, w), dtype=np.float32)
        instance = np.full((h, w), background_id, dtype=np.int32)
        face_index = np.full((h, w), BACKGROUND_FACE, dtype=np.int32)
        face_label = np.full((h, w), BACKGROUND_LABEL, dtype=np.int32)
        normal_ch = [np.zeros((h, w), dtype=np.float32) for _ in range(3)]
        color_ch = [np.full((h, w), bg_rgb[i], dtype=np.float32) for i in range(3)]
    attributes = np.zeros((h, w, n_chan), dtype=np.float32)

    # Sparse mesh pixels overwrite the dense plane / background buffers.
    depth.reshape(-1)[pix] = mesh_depth
    instance.reshape(-1)[pix] = scene.face_instance[face]
    face_index.reshape(-1)[pix] = face
    face_label.reshape(-1)[pix] = scene.face_label[face]
    v0, v1, v2 = (scene.faces[face, i] for i in range(3))
    if n_chan:
        attr_t = scene.attributes_t
        attributes.reshape(-1, n_chan)[pix] = np.stack(
            [wz[0] * ch[v0] + wz[1] * ch[v1] + wz[2] * ch[v2] for ch in attr_t], axis=1)
    rx, ry = (px - camera.cx) / camera.fx, (py - camera.cy) / camera.fy  # ray (rx, ry, 1)
    n_mesh = np.take(raster.normal, t, axis=1)  # (3, M)
    if scene.vertex_normals is not None:
        smooth = np.flatnonzero(scene.face_smooth[face])
        vn, ws = scene.vertex_normals, wz[:, smooth]
        n_s = (ws[0, :, None] * vn[v0[smooth]] + ws[1, :, None] * vn[v1[smooth]]
               + ws[2, :, None] * vn[v2[smooth]]).T
        n_mesh[:, smooth] = n_s / np.maximum(np.sqrt(n_s[0] ** 2 + n_s[1] ** 2 + n_s[2] ** 2), 1e-30)
    # Face the camera: flip where the normal points along the viewing ray.
    n_mesh *= np.where(n_mesh[0] * rx + n_mesh[1] * ry + n_mesh[2] > 0, -1.0, 1.0)
    base = scene.face_color[face]
    rgb = _shade([base[:, i] for i in range(3)], n_mesh, rx, ry, light)
    for i in range(3):
        normal_ch[i].reshape(-1)[pix] = n_mesh[i]
        color_ch[i].reshape(-1)[pix] = rgb[i]
    # cv2.merge interleaves channels far faster than numpy ops on a trailing axis of 3.
    color = cv2.merge([cv2.convertScaleAbs(ch) for ch in color_ch])  # rounds and saturates to uint8
    return RenderOutput(depth=depth, instance=instance, face_index=face_index, attributes=attributes,
                        normals=cv2.merge(normal_ch), face_label=face_label, color=color,
                        face_offsets=scene.offsets)


def _shade(albedo: list[np.ndarray], normal: np.ndarray, rx: np.ndarray, ry: np.ndarray,
           light: Light) -> list[np.ndarray]:
    """Lambert + ambient + Blinn-Phong per pixel.

    Args:
        albedo: 3 (M,) channels in [0, 255].
        normal: (3, M) unit normals facing the camera.
        rx, ry: (M,) viewing rays (rx, ry, 1).
        light: the light.

    Returns:
        3 (M,) float channels (unclipped).
    """
    lx, ly, lz = light.direction
    n_l = normal[0] * lx + normal[1] * ly + normal[2] * lz
    lambert = np.maximum(n_l, 0.0)
    gain = light.ambient + light.intensity * lambert
    out = [ch * gain for ch in albedo]
    if light.specular > 0:
        inv_len = 1.0 / np.sqrt(rx * rx + ry * ry + 1.0)
        n_view = -(normal[0] * rx + normal[1] * ry + normal[2]) * inv_len
        l_view = -(lx * rx + ly * ry + lz) * inv_len
        n_half = (n_view + n_l) / np.sqrt(np.maximum(2.0 + 2.0 * l_view, 1e-12))
        with np.errstate(divide="ignore"):
            spec = np.exp(light.shininess * np.log(np.maximum(n_half, 0.0))) * (lambert > 0)
        spec *= 255.0 * light.specular * light.intensity
        out = [ch + spec for ch in out]
    return out
