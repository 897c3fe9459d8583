"""Collections of normalised object models: generated, or read from a folder of the user's meshes.

A :class:`ShapeLibrary` holds :class:`fsnet.synth.shapes.ShapeModel` objects split into train and
test instances (category level), or instance-level objects present in both splits. :func:`export_obj`
writes them in the NOCS layout (``ROOT/obj_models/real_{train,test}/<name>.obj``) and
:func:`save_shape_gallery` draws a PNG overview.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import trimesh

from fsnet.constants import CATEGORIES, HANDLE_CATEGORY, category_id
from fsnet.formats.bop.paths import model_name
from fsnet.formats.nocs import models_dir
from fsnet.synth.shapes import ShapeModel, estimate_handle_faces, make_model, normalise_mesh
from fsnet.synth.splits import SPLITS, check_split
from fsnet.utils.atomic import atomic_write_bytes

MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply")
_OBJECT_FILE = re.compile(r"obj_(\d{6})")


class ShapeLibrary:
    """Ordered, name-unique collection of normalised models.

    Args:
        models: the models; names must be unique (they become file names on export).
    """

    def __init__(self, models: Iterable[ShapeModel]):
        self._models: tuple[ShapeModel, ...] = tuple(models)
        seen: set[str] = set()
        for m in self._models:
            if not isinstance(m, ShapeModel):
                raise ValueError(f"ShapeLibrary holds ShapeModel objects, got {type(m).__name__}")
            if m.name in seen:
                raise ValueError(f"duplicate model name {m.name!r}")
            if m.split is not None and m.split not in SPLITS:
                raise ValueError(f"model {m.name!r} has split {m.split!r}; expected one of {SPLITS} or None "
                                 f"(both)")
            seen.add(m.name)
        self._by_name = {m.name: m for m in self._models}

    @classmethod
    def generate(
        cls,
        categories: Sequence[str] = CATEGORIES,
        n_train_per_category: int = 5,
        n_test_per_category: int = 2,
        seed: int = 0,
    ) -> ShapeLibrary:
        """Draw procedural instances, disjoint between train and test.

        Every instance has its own generator seeded by ``(seed, category id, split, index)``, so an
        instance does not change when the counts change, and train and test never share a draw.

        Args:
            categories: category names (subset of ``CATEGORIES``).
            n_train_per_category: train instances per category (>= 0).
            n_test_per_category: test instances per category (>= 0).
            seed: non-negative integer.

        Returns:
            Models named ``<category>_<split>_<index:03d>``, in category, split, index order.
        """
        cats = [categories] if isinstance(categories, str) else list(categories)
        unknown = [c for c in cats if c not in CATEGORIES]
        if unknown or not cats:
            raise ValueError(f"categories must be a non-empty subset of {CATEGORIES}, got {cats}")
        if len(set(cats)) != len(cats):
            raise ValueError(f"categories listed twice: {cats}")
        counts = {"train": n_train_per_category, "test": n_test_per_category}
        for split, n in counts.items():
            if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 0:
                raise ValueError(f"n_{split}_per_category must be an integer >= 0, got {n!r}")
        if sum(counts.values()) == 0:
            raise ValueError("n_train_per_category + n_test_per_category must be > 0")
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        models = []
        for cat in cats:
            for split_idx, split in enumerate(SPLITS):
                for i in range(int(counts[split])):
                    rng = np.random.default_rng([int(seed), category_id(cat), split_idx, i])
                    models.append(make_model(cat, rng, name=f"{cat}_{split}_{i:03d}", split=split))
        return cls(models)

    @classmethod
    def from_folder(cls, path: str | os.PathLike, split: str = "train") -> ShapeLibrary:
        """Read the user's meshes: one sub-folder per category, named after it, holding .obj/.ply files.

        Meshes must already be in the canonical orientation (y up; mug handle +x, camera lens +z,
        see :mod:`fsnet.synth.shapes`); they are normalised like the generated ones. Files are found
        recursively inside each category folder (``mug/a/model.obj`` is named ``mug_a_model``); files
        with other suffixes (.mtl, textures) are ignored. Mug handle faces are estimated with
        :func:`fsnet.synth.shapes.estimate_handle_faces`.

        Args:
            path: the folder.
            split: split given to every model (``"train"`` or ``"test"``); load a second folder for
                the other split and combine with ``ShapeLibrary([*a, *b])``.

        Raises:
            ValueError: missing folder, unknown sub-folder, mesh file outside a category folder, no
                meshes, an unreadable or empty mesh (the message names the file), name clashes.
        """
        root = Path(path)
        if not root.is_dir():
            raise ValueError(f"mesh folder {root} does not exist or is not a folder")
        check_split(split)
        stray = sorted(p.name for p in root.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
        if stray:
            raise ValueError(
                f"mesh files {stray} in {root} are outside a category sub-folder; expected "
                f"{root}/<category>/<mesh> with <category> one of {CATEGORIES}"
            )
        sub = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        for d in sub:
            if d.name not in CATEGORIES:
                raise ValueError(f"unknown category sub-folder {d} ; expected names from {CATEGORIES}")
        models = []
        for d in sub:
            files = sorted(f for f in d.rglob("*") if f.is_file() and f.suffix.lower() in MESH_SUFFIXES)
            if not files:
                raise ValueError(f"category sub-folder {d} holds no {'/'.join(MESH_SUFFIXES)} meshes")
            for f in files:
                models.append(_load_user_model(f, d.name, split, root=d))
        if not models:
            raise ValueError(f"no meshes found in {root}; expected {root}/<category>/*.obj|*.ply")
        names = [m.name for m in models]
        clash = sorted({n for n in names if names.count(n) > 1})
        if clash:
            raise ValueError(f"several files map to the model names {clash}; rename them")
        return cls(models)

    @classmethod
    def from_object_folder(cls, path: str | os.PathLike, unit_m: float = 0.001) -> ShapeLibrary:
        """Read the user's instance-level objects: ``obj_OOOOOO.ply|.obj`` files named as BOP names models.

        Each mesh is one object (its own class, in both splits) with id ``OOOOOO`` and its true size: the
        bounding-box diagonal times ``unit_m``. Meshes are normalised like every model (bounding box
        centred), so the models the generator writes are the user's meshes re-centred on their box.

        Args:
            path: the folder (e.g. a BOP data set's ``models/``); other files are ignored.
            unit_m: metres per mesh unit (BOP: millimetres, 0.001).

        Raises:
            ValueError: missing folder, no matching meshes, an id given twice, an unreadable mesh.
        """
        root = Path(path)
        if not root.is_dir():
            raise ValueError(f"object mesh folder {root} does not exist or is not a folder")
        if not unit_m > 0:
            raise ValueError(f"unit_m: expected metres per mesh unit > 0, got {unit_m}")
        files = sorted(f for f in root.iterdir() if f.is_file() and f.suffix.lower() in MESH_SUFFIXES
                       and _OBJECT_FILE.fullmatch(f.stem))
        if not files:
            raise ValueError(f"no object meshes in {root}; expected files obj_OOOOOO.ply or .obj (BOP names)")
        ids = [int(_OBJECT_FILE.fullmatch(f.stem).group(1)) for f in files]
        twice = sorted({i for i in ids if ids.count(i) > 1})
        if twice:
            raise ValueError(f"{root}: object ids {twice} have more than one mesh file")
        models = []
        for obj_id, f in sorted(zip(ids, files, strict=True)):
            m = _load_user_model(f, "object", None, root)
            name = model_name(obj_id)
            diag = 1.0 / m.normalisation.scale  # the mesh's own bounding-box diagonal, mesh units
            models.append(ShapeModel(name=name, category=name, split=None, mesh=m.mesh, face_parts=m.face_parts,
                                     part_names=m.part_names, normalisation=m.normalisation, source=m.source,
                                     size_m=float(diag * unit_m), object_id=obj_id))
        return cls(models)

    @property
    def models(self) -> tuple[ShapeModel, ...]:
        """All models, in library order."""
        return self._models

    @property
    def categories(self) -> tuple[str, ...]:
        """Categories present, in NOCS order."""
        have = {m.category for m in self._models}
        return tuple(c for c in CATEGORIES if c in have)

    def split(self, split: str) -> tuple[ShapeModel, ...]:
        """Models of one split (``"train"`` or ``"test"``), including those of both splits (split None)."""
        check_split(split)
        return tuple(m for m in self._models if m.split in (split, None))

    def of_category(self, category: str, split: str | None = None) -> tuple[ShapeModel, ...]:
        """Models of one category, optionally of one split."""
        if category not in CATEGORIES:
            raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
        return tuple(
            m for m in self._models if m.category == category and (split is None or m.split == split)
        )

    def __getitem__(self, name: str) -> ShapeModel:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no model named {name!r}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self) -> Iterator[ShapeModel]:
        return iter(self._models)

    def __len__(self) -> int:
        return len(self._models)


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "model"


def _load_user_model(file: Path, category: str, split: str | None, root: Path) -> ShapeModel:
    """Read and normalise one user mesh; errors name the file."""
    try:
        mesh = trimesh.load(file, force="mesh")
    except Exception as err:  # trimesh raises many kinds for malformed files
        raise ValueError(f"cannot read mesh file {file}: {err}") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh file {file} holds no triangles")
    try:
        mesh, norm = normalise_mesh(mesh)
    except ValueError as err:
        raise ValueError(f"mesh file {file}: {err}") from err
    rel = file.relative_to(root).with_suffix("")
    name = _safe_name(f"{category}_{'_'.join(rel.parts)}")
    if category == HANDLE_CATEGORY:
        face_parts = estimate_handle_faces(mesh).astype(np.int64)
        part_names: tuple[str, ...] = ("body", "handle")
    else:
        face_parts = np.zeros(len(mesh.faces), dtype=np.int64)
        part_names = ("body",)
    return ShapeModel(
        name=name,
        category=category,
        split=split,
        mesh=mesh,
        face_parts=face_parts,
        part_names=part_names,
        normalisation=norm,
        source=str(file),
    )


def obj_text(model: ShapeModel) -> str:
    """Wavefront OBJ text of a model (fixed 6-decimal format, so identical models give identical bytes)."""
    v = np.asarray(model.mesh.vertices, dtype=np.float64)
    f = np.asarray(model.mesh.faces, dtype=np.int64) + 1
    v = np.where(np.abs(v) < 5e-7, 0.0, v)  # no "-0.000000"
    lines = [f"# fsnet model {model.name} ({model.category})", f"o {model.name}"]
    lines += [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += [f"f {a} {b} {c}" for a, b, c in f]
    return "\n".join(lines) + "\n"


def export_obj(library: ShapeLibrary, root: str | os.PathLike) -> list[Path]:
    """Write every model as ``ROOT/obj_models/real_<split>/<name>.obj`` (NOCS layout).

    Args:
        library: the models.
        root: dataset root (created if missing).

    Returns:
        The written paths, in library order.
    """
    if not isinstance(library, ShapeLibrary):
        raise ValueError(f"expected a ShapeLibrary, got {type(library).__name__}")
    out = []
    for m in library:
        path = models_dir(root, m.split) / f"{m.name}.obj"
        atomic_write_bytes(path, obj_text(m).encode("ascii"))
        out.append(path)
    return out


# --------------------------------------------------------------------------------------------------
# Gallery
# --------------------------------------------------------------------------------------------------
_PART_COLOURS = {
    "body": (0.62, 0.72, 0.86),
    "handle": (0.95, 0.55, 0.2),
    "lens": (0.35, 0.35, 0.4),
    "screen": (0.5, 0.8, 0.6),
    "hinge": (0.9, 0.3, 0.3),
}
_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _view_basis(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """(3, 3) rows: screen right, screen up, direction toward the viewer (world frame, y up)."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    eye = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    right = np.cross(-eye, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -eye)
    return np.stack([right, up, eye])


def _draw_view(ax, model: ShapeModel, basis: np.ndarray) -> None:
    from matplotlib.collections import PolyCollection

    v = np.asarray(model.mesh.vertices) @ basis.T
    tri = v[np.asarray(model.mesh.faces)]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    keep = (normals[:, 2] > 0) & (norm > 0)  # back-face culling (view direction is +z of the basis)
    order = np.argsort(tri[keep, :, 2].mean(1))  # painter's algorithm: far faces first
    idx = np.flatnonzero(keep)[order]
    light = np.array([0.4, 0.6, 1.0]) / np.linalg.norm([0.4, 0.6, 1.0])
    shade = 0.35 + 0.65 * np.clip(normals[idx] @ light / norm[idx], 0.0, 1.0)
    base = np.array([_PART_COLOURS.get(model.part_names[k], (0.7, 0.7, 0.7)) for k in model.face_parts[idx]])
    colours = np.clip(base * shade[:, None], 0.0, 1.0)
    # Edges in the face colour hide the hairline seams that anti-aliasing leaves between polygons.
    ax.add_collection(PolyCollection(tri[idx, :, :2], facecolors=colours, edgecolors=colours, linewidths=0.3))
    # Model axes triad (x red, y green, z blue) in the lower-left corner.
    for k in range(3):
        d = basis[:, k][:2] * 0.18
        ax.annotate(
            "",
            xy=(-0.52 + d[0], -0.52 + d[1]),
            xytext=(-0.52, -0.52),
            arrowprops={"arrowstyle": "->", "color": _AXIS_COLOURS[k], "lw": 1.2},
        )
    ax.set_xlim(-0.62, 0.62)
    ax.set_ylim(-0.62, 0.62)
    ax.set_aspect("equal")
    ax.axis("off")


def save_shape_gallery(
    library: ShapeLibrary | Sequence[ShapeModel],
    path: str | os.PathLike,
    views: Sequence[tuple[float, float]] = ((30.0, 20.0), (120.0, 15.0), (0.0, 80.0)),
    models_per_row: int = 3,
    max_models: int | None = 36,
    dpi: int = 80,
) -> Path:
    """Draw a PNG grid with a few shaded views of each model (for a person to look at).

    Args:
        library: models to draw (library order).
        path: output PNG file.
        views: (azimuth, elevation) pairs in degrees; azimuth 0 looks from +z, 90 from +x.
        models_per_row: models side by side (each takes ``len(views)`` cells).
        max_models: draw at most this many (None: all).
        dpi: output resolution.

    Returns:
        The written path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    models = list(library)
    if max_models is not None:
        models = models[:max_models]
    if not models:
        raise ValueError("no models to draw")
    if not views or models_per_row < 1:
        raise ValueError("need at least one view and models_per_row >= 1")
    n_views = len(views)
    n_rows = -(-len(models) // models_per_row)
    n_cols = models_per_row * n_views
    fig = Figure(figsize=(1.8 * n_cols, 1.9 * n_rows), dpi=dpi)
    FigureCanvasAgg(fig)
    bases = [_view_basis(az, el) for az, el in views]
    for i, m in enumerate(models):
        r, c0 = divmod(i, models_per_row)
        for j, basis in enumerate(bases):
            ax = fig.add_subplot(n_rows, n_cols, r * n_cols + c0 * n_views + j + 1)
            _draw_view(ax, m, basis)
            if j == 0:
                ax.set_title(m.name, fontsize=8, loc="left")
    fig.tight_layout(pad=0.3)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    return out


__all__ = ["MESH_SUFFIXES", "ShapeLibrary", "export_obj", "obj_text", "save_shape_gallery"]
