"""The synthetic dataset's configuration: camera, model library, and everything else a run needs.

:class:`SynthConfig` mirrors ``conf/synth.yaml`` (a test keeps the two in sync); with the seed it determines
every byte of a dataset, except the run keys (:data:`RUN_KEYS`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from fsnet.constants import CATEGORIES, NOCS_REAL_INTRINSICS, category_id
from fsnet.synth.linemod_objects import LINEMOD_OBJECT_IDS, make_linemod_object
from fsnet.synth.render import Camera
from fsnet.synth.scene import SceneConfig
from fsnet.synth.sensor import DepthSensorConfig
from fsnet.synth.shape_library import ShapeLibrary
from fsnet.synth.splits import SPLITS

RUN_KEYS: tuple[str, ...] = ("root", "workers", "overwrite", "resume", "progress")
"""Config keys that control a run but not its content (left out of the dataset card)."""
FORMATS: tuple[str, ...] = ("nocs", "bop")
"""Layouts fsnet-synth writes: NOCS-REAL (category level) or BOP (instance level, e.g. LINEMOD)."""
FORMAT_KEYS: dict[str, tuple[str, ...]] = {
    "nocs": ("categories", "models", "write_coord", "handle_min_px"),
    "bop": ("bop",),
}
"""Config keys that only one format reads (the dataset card of the other format leaves them out)."""
_HYDRA_KEYS = frozenset({"paths", "hydra", "task_name"})


def _check_keys(values: Mapping[str, Any], cls: type, where: str) -> None:
    allowed = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclass(frozen=True)
class CameraConfig:
    """Image size and intrinsics (pixels). Intrinsics left None are NOCS-REAL's, scaled to the image size.

    Attributes:
        width, height: image size, pixels.
        fx, fy, cx, cy: pinhole intrinsics (pixel centres at integer coordinates); all four or none.
    """

    width: int = int(NOCS_REAL_INTRINSICS["width"])
    height: int = int(NOCS_REAL_INTRINSICS["height"])
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self) -> None:
        if not (_is_int(self.width) and _is_int(self.height) and self.width >= 8 and self.height >= 8):
            raise ValueError(f"camera: width and height must be integers >= 8, got "
                             f"{self.width}x{self.height}")
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise ValueError(f"camera: give all of fx, fy, cx, cy or none (NOCS-REAL scaled), got "
                             f"fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}")

    def camera(self) -> Camera:
        """The :class:`fsnet.synth.render.Camera`."""
        if self.fx is not None:
            return Camera(float(self.fx), float(self.fy), float(self.cx), float(self.cy), self.width,
                          self.height)
        sx = self.width / NOCS_REAL_INTRINSICS["width"]
        sy = self.height / NOCS_REAL_INTRINSICS["height"]
        # Pixel centres at integer coordinates: scaling maps centre (i + 0.5) s - 0.5.
        k = NOCS_REAL_INTRINSICS
        return Camera(k["fx"] * sx, k["fy"] * sy, (k["cx"] + 0.5) * sx - 0.5, (k["cy"] + 0.5) * sy - 0.5,
                      self.width, self.height)


@dataclass(frozen=True)
class ModelsConfig:
    """Where the object models come from.

    Attributes:
        train_per_category, test_per_category: procedural instances per category and split (used for a
            split whose ``*_dir`` is None).
        train_dir, test_dir: folders of the user's meshes (``<dir>/<category>/*.obj|*.ply``, see
            :meth:`fsnet.synth.shape_library.ShapeLibrary.from_folder`), or None.
    """

    train_per_category: int = 8
    test_per_category: int = 3
    train_dir: str | None = None
    test_dir: str | None = None

    def __post_init__(self) -> None:
        for name in ("train_per_category", "test_per_category"):
            if not _is_int(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"models.{name}: expected an integer >= 0, got {getattr(self, name)!r}")
        for name in ("train_dir", "test_dir"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, str(getattr(self, name)))

    def library(self, categories: Sequence[str], seed: int) -> ShapeLibrary:
        """The models of both splits, restricted to ``categories``."""
        counts = {s: 0 if getattr(self, f"{s}_dir") else getattr(self, f"{s}_per_category") for s in SPLITS}
        models = []
        if sum(counts.values()):
            models += list(ShapeLibrary.generate(categories, counts["train"], counts["test"], seed))
        for split in SPLITS:
            folder = getattr(self, f"{split}_dir")
            if folder:
                models += [m for m in ShapeLibrary.from_folder(folder, split) if m.category in categories]
        return ShapeLibrary(sorted(models, key=lambda m: (SPLITS.index(m.split), category_id(m.category),
                                                          m.name)))


@dataclass(frozen=True)
class BopConfig:
    """The instance-level objects and BOP specifics of ``format: bop``.

    Attributes:
        objects: ids of the procedural LINEMOD-like objects (:mod:`fsnet.synth.linemod_objects`) to use,
            when ``models_dir`` is None.
        models_dir: or a folder of the user's meshes ``obj_OOOOOO.ply|.obj`` (the BOP model names; see
            :meth:`fsnet.synth.shape_library.ShapeLibrary.from_object_folder`).
        models_unit_m: metres per unit of those meshes (BOP models: millimetres, 0.001).
        depth_scale: millimetres per depth PNG unit (1.0 as LINEMOD; 0.1 as most other BOP data sets).
        min_visib_fract: ``test_targets_bop19.json`` lists the test instances at least this visible.
        symmetry_tolerance: a rotation is a symmetry of a model when it moves no vertex farther from the
            surface than this fraction of the diameter (``models_info.json``).
    """

    objects: tuple[int, ...] = LINEMOD_OBJECT_IDS
    models_dir: str | None = None
    models_unit_m: float = 0.001
    depth_scale: float = 1.0
    min_visib_fract: float = 0.1
    symmetry_tolerance: float = 0.01

    def __post_init__(self) -> None:
        objects = (self.objects,) if _is_int(self.objects) else tuple(self.objects)
        if not objects or len(set(objects)) != len(objects) or not all(_is_int(o) for o in objects) \
                or not all(o in LINEMOD_OBJECT_IDS for o in objects):
            raise ValueError(f"bop.objects: expected distinct ids from {LINEMOD_OBJECT_IDS}, got {self.objects!r}")
        object.__setattr__(self, "objects", tuple(int(o) for o in objects))
        if self.models_dir is not None:
            object.__setattr__(self, "models_dir", str(self.models_dir))
        checks = {"models_unit_m": self.models_unit_m > 0, "depth_scale": self.depth_scale > 0,
                  "min_visib_fract": 0 <= self.min_visib_fract <= 1,
                  "symmetry_tolerance": 0 < self.symmetry_tolerance < 0.5}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError("bop: invalid " + ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
                             + " (models_unit_m and depth_scale > 0, min_visib_fract in [0, 1], "
                               "symmetry_tolerance in (0, 0.5))")

    def library(self) -> ShapeLibrary:
        """The objects, in object id order (each in both splits)."""
        if self.models_dir is not None:
            return ShapeLibrary.from_object_folder(self.models_dir, self.models_unit_m)
        return ShapeLibrary([make_linemod_object(o) for o in sorted(self.objects)])


def _sensor_from(values: Mapping[str, Any]) -> DepthSensorConfig:
    _check_keys(values, DepthSensorConfig, "sensor")
    values = dict(values)
    if "blob_radius_px" in values:
        values["blob_radius_px"] = tuple(float(v) for v in values["blob_radius_px"])
    return DepthSensorConfig(**values)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic dataset, plus how to run the generator.

    Attributes:
        root: output folder (the dataset root, holding ``Real/`` and ``obj_models/``, or the BOP layout).
        format: the layout written, one of :data:`FORMATS`: ``nocs`` (category-level models drawn per
            category) or ``bop`` (the instance-level objects of ``bop``).
        train_frames, test_frames: frames per split (>= 0, not both 0).
        frames_per_scene: viewpoints per arrangement (the last scene of a split may have fewer).
        seed: non-negative integer; with the config it determines every byte of the output.
        categories: categories to draw (subset of ``fsnet.constants.CATEGORIES``; NOCS only).
        models: model library settings (NOCS only).
        bop: objects and BOP settings (BOP only).
        camera: image size and intrinsics.
        scene: scene and viewpoint sampling.
        effects: apply the depth sensor model (False: clean depth, only quantised to mm).
        sensor: the depth sensor model (each effect has its own switch).
        min_visible_px: objects with fewer visible pixels are not annotated (background in the mask).
        view_tries: viewpoints drawn per frame until one shows an annotated object (else the last is kept).
        handle_min_px: visible handle pixels needed for ``handle_visibility = 1`` of a mug (NOCS only).
        color_noise_std: Gaussian noise added to the colour image, 8-bit levels (0: none).
        smooth_shading: interpolate vertex normals (split at creases) instead of flat facets.
        crease_angle_deg: faces meeting at a larger angle keep separate normals (smooth shading).
        write_coord: write the NOCS maps (``NNNN_coord.png``; NOCS only).
        workers: processes (None: every available core; 1: in this process).
        overwrite: replace an existing dataset written by fsnet-synth.
        resume: complete an interrupted run (same config), skipping complete frames.
        progress: show a tqdm bar (None: only on a terminal).
    """

    root: str
    format: str = "nocs"
    train_frames: int = 1000
    test_frames: int = 250
    frames_per_scene: int = 20
    seed: int = 0
    categories: tuple[str, ...] = CATEGORIES
    models: ModelsConfig = field(default_factory=ModelsConfig)
    bop: BopConfig = field(default_factory=BopConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    effects: bool = True
    sensor: DepthSensorConfig = field(default_factory=DepthSensorConfig)
    min_visible_px: int = 150
    view_tries: int = 10
    handle_min_px: int = 20
    color_noise_std: float = 0.0
    smooth_shading: bool = True
    crease_angle_deg: float = 40.0
    write_coord: bool = True
    workers: int | None = None
    overwrite: bool = False
    resume: bool = False
    progress: bool | None = None

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        put("root", str(self.root))
        cats = (self.categories,) if isinstance(self.categories, str) else tuple(self.categories)
        put("categories", tuple(str(c) for c in cats))
        for name, cls in (("models", ModelsConfig), ("bop", BopConfig), ("camera", CameraConfig),
                          ("scene", SceneConfig)):
            value = getattr(self, name)
            if isinstance(value, Mapping):
                _check_keys(value, cls, name)
                put(name, cls(**value))
            elif not isinstance(value, cls):
                raise ValueError(f"{name}: expected a {cls.__name__} or a mapping, got "
                                 f"{type(value).__name__}")
        if isinstance(self.sensor, Mapping):
            put("sensor", _sensor_from(self.sensor))
        elif not isinstance(self.sensor, DepthSensorConfig):
            raise ValueError(f"sensor: expected a DepthSensorConfig or a mapping, got "
                             f"{type(self.sensor).__name__}")
        checks = {
            "root": bool(self.root),
            "format": self.format in FORMATS,
            "train_frames": _is_int(self.train_frames) and self.train_frames >= 0,
            "test_frames": _is_int(self.test_frames) and self.test_frames >= 0
            and self.train_frames + self.test_frames > 0,
            "frames_per_scene": _is_int(self.frames_per_scene) and 1 <= self.frames_per_scene <= 10000,
            "seed": _is_int(self.seed) and self.seed >= 0,
            "categories": bool(self.categories) and len(set(self.categories)) == len(self.categories)
            and all(c in CATEGORIES for c in self.categories),
            "min_visible_px": _is_int(self.min_visible_px) and self.min_visible_px >= 1,
            "view_tries": _is_int(self.view_tries) and self.view_tries >= 1,
            "handle_min_px": _is_int(self.handle_min_px) and self.handle_min_px >= 1,
            "color_noise_std": self.color_noise_std >= 0,
            "crease_angle_deg": 0 <= self.crease_angle_deg <= 180,
            "workers": self.workers is None or (_is_int(self.workers) and self.workers >= 1),
            "resume": not (self.overwrite and self.resume),
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
            raise ValueError(f"SynthConfig: invalid {values} (frame counts and pixel counts are integers "
                             f">= 0 resp. >= 1, not both splits empty; format one of {FORMATS}; "
                             f"categories a subset of {CATEGORIES}; "
                             f"overwrite and resume exclude each other)")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | SynthConfig) -> SynthConfig:
        """From a (Hydra) mapping such as the composed ``conf/synth.yaml``; Hydra's own keys are ignored."""
        if isinstance(cfg, SynthConfig):
            return cfg
        try:
            from omegaconf import DictConfig, OmegaConf
        except ImportError:  # pragma: no cover - omegaconf is a dependency
            DictConfig = ()  # noqa: N806
        if not isinstance(cfg, Mapping | DictConfig):
            raise ValueError(f"expected a SynthConfig, a mapping or a DictConfig, got {type(cfg).__name__}")
        values: dict[str, Any] = {}
        for key in cfg:
            if key in _HYDRA_KEYS:
                continue
            value = cfg[key]
            if isinstance(cfg, DictConfig) and OmegaConf.is_config(value):
                value = OmegaConf.to_container(value, resolve=True)
            values[str(key)] = value
        _check_keys(values, cls, "synth config")
        if "root" not in values:
            raise ValueError("synth config: 'root' (the output folder) is required")
        return cls(**values)

    def identity(self) -> dict[str, Any]:
        """The content-defining config as plain JSON data (no run keys, nothing only the other format
        reads): stored in the dataset card."""
        data = asdict(self)
        other = [k for fmt, keys in FORMAT_KEYS.items() if fmt != self.format for k in keys]
        for key in (*RUN_KEYS, *other):
            data.pop(key)
        return json.loads(json.dumps(data))

    def sensor_config(self) -> DepthSensorConfig:
        """The sensor model in effect (all off when ``effects`` is False)."""
        return self.sensor if self.effects else DepthSensorConfig.none()
