"""The NOCS folder layout (NOCS-REAL and the project's synthetic data) and its reader.

Both the real NOCS-REAL download and the synthetic data the project generates use this layout, so the
rest of fsnet sees one format::

    ROOT/Real/{train,test}/scene_K/NNNN_color.png   8-bit BGR (as cv2 writes it)
    ROOT/Real/{train,test}/scene_K/NNNN_depth.png   uint16 millimetres (or the 3-channel CAMERA encoding)
    ROOT/Real/{train,test}/scene_K/NNNN_mask.png    uint8 instance ids, 255 = background
    ROOT/Real/{train,test}/scene_K/NNNN_coord.png   NOCS map (optional, see :mod:`.coord`)
    ROOT/Real/{train,test}/scene_K/NNNN_meta.txt    lines ``instance_id class_id model_name`` (:mod:`.meta`)
    ROOT/Real/{train,test}/scene_K/NNNN_label.pkl   preprocessed labels (restricted unpickler, :mod:`.labels`)
    ROOT/Real/{train,test}_list.txt                 frames relative to ROOT/Real (``train/scene_1/0000``)
    ROOT/obj_models/real_{train,test}/<model_name>.obj   normalised models (bounding-box diagonal 1)
    ROOT/dataset_card.json                          optional description (:mod:`fsnet.formats.dataset_card`)

:mod:`.writer` writes it, :mod:`.check` checks it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from fsnet.constants import INTRINSICS_KEYS, NOCS_REAL_INTRINSICS
from fsnet.formats.dataset_card import DATASET_CARD, read_dataset_card
from fsnet.formats.images import decode_color, decode_depth, decode_mask, load_png
from fsnet.formats.nocs.coord import decode_coord
from fsnet.formats.nocs.labels import complete_label, label_problems
from fsnet.formats.nocs.meta import MetaEntry, parse_meta
from fsnet.formats.nocs.obj import obj_extents
from fsnet.utils.safe_pickle import safe_load

SPLITS: tuple[str, ...] = ("train", "test")
SUBSET_DIR = "Real"
"""Folder under the dataset root holding the frames and split lists."""
MODELS_DIR = "obj_models"
"""Folder under the dataset root holding the models."""

SUFFIXES: dict[str, str] = {
    "color": "_color.png",
    "depth": "_depth.png",
    "mask": "_mask.png",
    "coord": "_coord.png",
    "meta": "_meta.txt",
    "label": "_label.pkl",
}
REQUIRED_FILES: tuple[str, ...] = ("color", "depth", "mask", "meta", "label")
"""Files every frame must have; the NOCS map (``coord``) is optional."""


@dataclass(frozen=True)
class NocsFrame:
    """One frame of the NOCS layout.

    Attributes:
        prefix: path without suffix, e.g. ``ROOT/Real/train/scene_1/0000``.
        split: ``'train'`` or ``'test'`` ('' when unknown).
        name: the frame relative to ``ROOT/Real`` as the split lists write it, e.g. ``train/scene_1/0000``.
        layout: the dataset the frame belongs to (needed to fill ``size`` from the models).
    """

    prefix: Path
    split: str = ""
    name: str = ""
    layout: NocsLayout | None = field(default=None, repr=False, compare=False)

    def path(self, kind: str) -> Path:
        """Path of one of the frame's files; ``kind`` is a key of :data:`SUFFIXES`."""
        if kind not in SUFFIXES:
            raise ValueError(f"unknown frame file kind {kind!r}; expected one of {tuple(SUFFIXES)}")
        return self.prefix.with_name(self.prefix.name + SUFFIXES[kind])

    color_path = property(lambda self: self.path("color"))
    depth_path = property(lambda self: self.path("depth"))
    mask_path = property(lambda self: self.path("mask"))
    coord_path = property(lambda self: self.path("coord"))
    meta_path = property(lambda self: self.path("meta"))
    label_path = property(lambda self: self.path("label"))

    def is_complete(self) -> bool:
        """Whether the frame was fully written (the writer writes the label last)."""
        return self.label_path.is_file()

    def has_coord(self) -> bool:
        """Whether the frame has a NOCS map."""
        return self.coord_path.is_file()

    def load_color(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return load_png(self.color_path, decode_color)

    def load_depth(self) -> np.ndarray:
        """(H, W) uint16 millimetres (0 = no measurement)."""
        return load_png(self.depth_path, decode_depth)

    def load_mask(self) -> np.ndarray:
        """(H, W) uint8 instance ids, 255 = background."""
        return load_png(self.mask_path, decode_mask)

    def load_coord(self) -> np.ndarray:
        """(H, W, 3) float32 model coordinates ``p = c - 0.5`` (normalised model frame)."""
        return load_png(self.coord_path, decode_coord)

    def load_meta(self) -> list[MetaEntry]:
        """The meta entries ``(instance_id, class_id, model_name)`` in file order."""
        path = self.meta_path
        if not path.is_file():
            raise FileNotFoundError(f"{path}: file missing")
        try:
            return parse_meta(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: {err}") from None

    def load_label(self, complete: bool = True) -> dict[str, Any]:
        """The label pickle, read with the restricted unpickler, validated and (by default) completed.

        Returns:
            dict with ``class_ids`` (N,) int64 1..6, ``instance_ids`` (N,) int64, ``bboxes`` (N, 4) int64
            [y1, x1, y2, x2] pixels (y2, x2 exclusive), ``scales`` (N,) float32 model -> metres,
            ``rotations`` (N, 3, 3) float32, ``translations`` (N, 3) float32 metres (camera frame),
            ``model_list`` list[str], ``size`` (N, 3) float32 model-space extents (metric size is
            ``scales[:, None] * size``), ``poses`` (N, 4, 4) float32 ``[sR | T]`` and
            ``handle_visibility`` (N,) int64. Missing filled keys are computed: size from the models'
            .obj extents (needs ``layout``), poses from scale, rotation and translation, handle
            visibility 1. With ``complete=False`` the raw validated dict is returned.

        Raises:
            UnsafePickleError: the pickle asks for anything but numpy arrays and builtin containers.
            ValueError: the label is malformed (the message names the file and every problem).
        """
        path = self.label_path
        if not path.is_file():
            raise FileNotFoundError(f"{path}: file missing")
        label = safe_load(path)
        problems = label_problems(label)
        if problems:
            raise ValueError(f"{path}: " + "; ".join(problems))
        if not complete:
            return dict(label)
        extents_fn = None
        if self.layout is not None:
            layout, split = self.layout, self.split
            extents_fn = lambda name: layout.model_extents(split, name)  # noqa: E731
        try:
            return complete_label(label, extents_fn)
        except (ValueError, FileNotFoundError) as err:
            raise type(err)(f"{path}: cannot fill the label: {err}") from None


def _natural_key(text: str) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def check_split(split: str) -> str:
    """``split`` itself when it is one of :data:`SPLITS`, else a ValueError."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return split


def relative_frame_parts(name: str, where: str) -> tuple[str, ...]:
    """The path parts of a frame name relative to ``ROOT/Real`` (``train/scene_1/0000``), refusing absolute
    paths and ``..``; ``where`` starts the error message (the list file and line, say)."""
    pure = PurePosixPath(name.replace("\\", "/"))
    if pure.is_absolute() or not pure.parts or any(p in ("..", ".") for p in pure.parts):
        raise ValueError(f"{where}: frame {name!r} must be a relative path like 'train/scene_1/0000'")
    return pure.parts


class IncompleteDatasetError(ValueError):
    """The dataset card says the generation of the folder did not finish (``"complete": false``)."""


class NocsLayout:
    """A dataset folder in the NOCS layout (NOCS-REAL or the project's synthetic data).

    Args:
        root: the folder holding ``Real/`` and ``obj_models/``.
        allow_incomplete: accept a folder whose generation did not finish (see :meth:`require_complete`);
            only for the generator resuming it and for tools that inspect partial folders.

    Raises:
        FileNotFoundError: ``root`` or ``root/Real`` does not exist.
        IncompleteDatasetError: the generation of the folder did not finish (unless ``allow_incomplete``).
        ValueError: ``dataset_card.json`` is not valid JSON.
    """

    def __init__(self, root: str | Path, allow_incomplete: bool = False):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: dataset root not found (expected a folder holding "
                                    f"{SUBSET_DIR}/ and {MODELS_DIR}/)")
        self.real_dir = self.root / SUBSET_DIR
        if not self.real_dir.is_dir():
            raise FileNotFoundError(f"{self.real_dir}: missing; expected the NOCS layout "
                                    f"ROOT/{SUBSET_DIR}/{{train,test}}/scene_K/NNNN_*.png")
        self._extents: dict[tuple[str, str], np.ndarray] = {}
        if not allow_incomplete:
            self.require_complete()

    def __repr__(self) -> str:
        return f"NocsLayout({str(self.root)!r})"

    def list_candidates(self, split: str) -> list[Path]:
        """Split list files looked for, in order of preference."""
        check_split(split)
        return [self.real_dir / f"{split}_list.txt", self.real_dir / f"{split}_list_all.txt"]

    def list_path(self, split: str) -> Path | None:
        """The split list in use, or None when the frames are found by globbing."""
        return next((p for p in self.list_candidates(split) if p.is_file()), None)

    def frame(self, name: str, split: str | None = None) -> NocsFrame:
        """The frame ``name`` (relative to ``ROOT/Real``, e.g. ``test/scene_1/0000``)."""
        parts = relative_frame_parts(name, str(self.real_dir))
        split = check_split(split if split is not None else parts[0])
        return NocsFrame(self.real_dir.joinpath(*parts), split, "/".join(parts), self)

    def split_frames(self, split: str) -> list[NocsFrame]:
        """Frames of a split: from ``{split}_list.txt`` (or ``{split}_list_all.txt``), else by globbing.

        Listed frames are returned in list order and not checked for existence (``fsnet-data check`` does
        that); globbed frames (every ``*_color.png`` under ``Real/{split}/*/``) in natural order.

        Raises:
            ValueError: unknown split or a list entry that is not a relative frame path.
            FileNotFoundError: neither a list nor the split folder exists.
        """
        list_path = self.list_path(split)
        if list_path is not None:
            frames = []
            for lineno, line in enumerate(list_path.read_text(encoding="utf-8").splitlines(), start=1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                parts = relative_frame_parts(line, f"{list_path}: line {lineno}")
                frames.append(NocsFrame(self.real_dir.joinpath(*parts), split, "/".join(parts), self))
            return frames
        split_dir = self.real_dir / split
        if not split_dir.is_dir():
            tried = " or ".join(str(p) for p in self.list_candidates(split))
            raise FileNotFoundError(f"{split_dir}: split folder missing (and no list {tried})")
        suffix = SUFFIXES["color"]
        names = sorted((f"{split}/{p.parent.name}/{p.name[: -len(suffix)]}"
                        for p in split_dir.glob(f"*/*{suffix}")), key=_natural_key)
        return [self.frame(name, split) for name in names]

    def model_dirs(self, split: str) -> list[Path]:
        """Folders searched for the models of a split, in order."""
        return [models_dir(self.root, split), self.root / MODELS_DIR / split]

    def model_path(self, split: str, name: str) -> Path:
        """Path of the .obj of model ``name`` (``obj_models/real_{split}/`` or ``obj_models/{split}/``)."""
        if not name or "/" in name or "\\" in name or name in (".", ".."):
            raise ValueError(f"model name must be a plain file stem, got {name!r}")
        candidates = [d / f"{name}.obj" for d in self.model_dirs(split)]
        for path in candidates:
            if path.is_file():
                return path
        raise FileNotFoundError(f"model {name!r} not found: looked for " + " and ".join(map(str, candidates)))

    def model_extents(self, split: str, name: str) -> np.ndarray:
        """(3,) float64 bounding-box extents of a normalised model (read once, then cached)."""
        key = (split, name)
        if key not in self._extents:
            self._extents[key] = obj_extents(self.model_path(split, name))
        return self._extents[key].copy()

    def dataset_card(self) -> dict[str, Any] | None:
        """The parsed ``dataset_card.json``, or None when there is none (:func:`read_dataset_card`)."""
        return read_dataset_card(self.root)

    def require_complete(self) -> None:
        """Refuse a folder whose generation was interrupted: its card says ``"complete": false``.

        Such a folder has frames without split lists (or lists of another run), so reading it would train or
        evaluate on part of a dataset without saying so. NOCS-REAL has no card and is complete.

        Raises:
            IncompleteDatasetError: the card says ``"complete": false``; the message says how to finish it.
            ValueError: the card is not valid JSON.
        """
        card = self.dataset_card()
        if isinstance(card, dict) and card.get("complete") is False:
            raise IncompleteDatasetError(
                f"{self.root / DATASET_CARD}: \"complete\": false, the generation of this dataset was "
                f"interrupted (or is still running); finish it with `fsnet-synth root={self.root} resume=true` "
                f"and the settings of the first run, or start over with `fsnet-synth root={self.root} "
                f"overwrite=true`")

    def intrinsics(self) -> dict[str, float]:
        """The camera's ``{fx, fy, cx, cy}`` (pixels): the card's ``intrinsics``, else its ``camera`` (what
        fsnet-synth writes), else NOCS-REAL's.

        Raises:
            ValueError: the card's entry lacks one of fx, fy, cx, cy or holds a non-number.
        """
        card = self.dataset_card()
        for key in ("intrinsics", "camera"):
            entry = card.get(key) if isinstance(card, dict) else None
            if isinstance(entry, dict):
                try:
                    return {k: float(entry[k]) for k in INTRINSICS_KEYS}
                except (KeyError, TypeError, ValueError):
                    raise ValueError(f"{self.root / DATASET_CARD}: {key!r} must hold numbers "
                                     f"{', '.join(INTRINSICS_KEYS)}, got {entry!r}") from None
        return {k: float(NOCS_REAL_INTRINSICS[k]) for k in INTRINSICS_KEYS}


def frame_name(split: str, scene: int, index: int) -> str:
    """Frame name relative to ``ROOT/Real`` as the split lists write it (``train/scene_1/0000``)."""
    return f"{check_split(split)}/scene_{int(scene)}/{int(index):04d}"


def frame_prefix(root: str | Path, split: str, scene: int, index: int) -> Path:
    """``ROOT/Real/{split}/scene_{scene}/{index:04d}``, the prefix the writer takes."""
    return Path(root) / SUBSET_DIR / frame_name(split, scene, index)


def models_dir(root: str | Path, split: str) -> Path:
    """``ROOT/obj_models/real_{split}``, where the models of a split are written (and looked for first)."""
    return Path(root) / MODELS_DIR / f"real_{check_split(split)}"
