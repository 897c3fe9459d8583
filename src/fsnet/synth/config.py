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
from fsnet.formats.nocs import SPLITS
from fsnet.synth.render import Camera
from fsnet.synth.scene import SceneConfig
from fsnet.synth.sensor import DepthSensorConfig
from fsnet.synth.shape_library import ShapeLibrary

RUN_KEYS: tuple[str, ...] = ("root", "workers", "overwrite", "resume", "progress")
"""Config keys that control a run but not its content (left out of the dataset card)."""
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
        root: output folder (the dataset root, holding ``Real/`` and ``obj_models/``).
        train_frames, test_frames: frames per split (>= 0, not both 0).
        frames_per_scene: viewpoints per arrangement (the last scene of a split may have fewer).
        seed: non-negative integer; with the config it determines every byte of the output.
        categories: categories to draw (subset of ``fsnet.constants.CATEGORIES``).
        models: model library settings.
        camera: image size and intrinsics.
        scene: scene and viewpoint sampling.
        effects: apply the depth sensor model (False: clean depth, only quantised to mm).
        sensor: the depth sensor model (each effect has its own switch).
        min_visible_px: objects with fewer visible pixels are not annotated (background in the mask).
        view_tries: viewpoints drawn per frame until one shows an annotated object (else the last is kept).
        handle_min_px: visible handle pixels needed for ``handle_visibility = 1`` of a mug.
        color_noise_std: Gaussian noise added to the colour image, 8-bit levels (0: none).
        smooth_shading: interpolate vertex normals (split at creases) instead of flat facets.
        crease_angle_deg: faces meeting at a larger angle keep separate normals (smooth shading).
        write_coord: write the NOCS maps (``NNNN_coord.png``).
        workers: processes (None: every available core; 1: in this process).
        overwrite: replace an existing dataset written by fsnet-synth.
        resume: complete an interrupted run (same config), skipping complete frames.
        progress: show a tqdm bar (None: only on a terminal).
    """

    root: str
    train_frames: int = 1000
    test_frames: int = 250
    frames_per_scene: int = 20
    seed: int = 0
    categories: tuple[str, ...] = CATEGORIES
    models: ModelsConfig = field(default_factory=ModelsConfig)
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
        for name, cls in (("models", ModelsConfig), ("camera", CameraConfig), ("scene", SceneConfig)):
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
                             f">= 0 resp. >= 1, not both splits empty; categories a subset of {CATEGORIES}; "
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
        """The content-defining config as plain JSON data (no run keys): stored in the dataset card."""
        data = asdict(self)
        for key in RUN_KEYS:
            data.pop(key)
        return json.loads(json.dumps(data))

    def sensor_config(self) -> DepthSensorConfig:
        """The sensor model in effect (all off when ``effects`` is False)."""
        return self.sensor if self.effects else DepthSensorConfig.none()
