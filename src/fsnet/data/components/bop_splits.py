"""Which images of a BOP folder train, validate and test, which of their instances count, and the classes
(shared by the per-object and the frame DataModules of BOP data, which answer their folder, classes and
stage images from them through :class:`BopSplitsMixin`).

- classes: the objects ``objects`` (default every object of ``models_info.json``), in that order
  (:meth:`fsnet.data.components.object_classes.ObjectClasses.from_models_info`);
- train: the images of the ``train_split`` folder; their instances of the classes with a visible pixel and
  ``visib_fract >= min_visib_fract``;
- val: whole training scenes held out of training (``val_split: train``) or test images (``val_split: test``),
  by the rules of :mod:`fsnet.data.components.splits`;
- test: the images of the ``test_split`` folder that ``test_targets`` (``test_targets_bop19.json``) names, and per
  target the ``inst_count`` most visible instances of its object: the evaluation's targets. Without the file,
  every image with a visible instance of the classes, and all of those instances.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fsnet.data.components.object_classes import DEFAULT_CONTINUOUS_STEPS, ObjectClasses
from fsnet.data.components.splits import ALL_SETS, STAGE_SETS, split_lists
from fsnet.formats.bop import BOP_UNIT_M, BopImage, BopLayout
from fsnet.formats.bop.paths import TEST_TARGETS_FILE
from fsnet.formats.bop.ply import read_ply
from fsnet.geometry.surface import surface_points

LINEMOD_OBJECTS: tuple[int, ...] = (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15)
"""The 13 LINEMOD objects of the papers (3, the bowl, and 7, the cup, left out); 10 and 11 are symmetric."""


def target_instances(images: Sequence[BopImage], layout: BopLayout, targets_file: str | None,
                     obj_ids: Sequence[int]) -> tuple[list[BopImage], list[list[int]]]:
    """The test images and, per image, the ground-truth indices the evaluation scores (module docstring).

    Raises:
        ValueError: a target naming an image the split lacks, or more instances than the image annotates.
    """
    known = set(obj_ids)
    if targets_file is None:
        rows = [[g.index for g in im.gts if g.obj_id in known and g.box is not None] for im in images]
        keep = [k for k, r in enumerate(rows) if r]
        return [images[k] for k in keep], [rows[k] for k in keep]
    by_key = {(im.scene.scene_id, im.im_id): im for im in images}
    chosen: dict[tuple[int, int], list[int]] = defaultdict(list)
    for k, target in enumerate(layout.targets(targets_file)):
        if target.obj_id not in known:
            continue
        image = by_key.get((target.scene_id, target.im_id))
        if image is None:
            raise ValueError(f"{layout.root / targets_file}: target {k}: image {target.im_id} of scene "
                             f"{target.scene_id} is not in the test split")
        gts = sorted((g for g in image.gts if g.obj_id == target.obj_id), key=lambda g: -g.visib_fract)
        if len(gts) < target.inst_count:
            raise ValueError(f"{layout.root / targets_file}: target {k}: inst_count {target.inst_count} of obj_id "
                             f"{target.obj_id}, but {image.name} annotates {len(gts)}")
        chosen[(target.scene_id, target.im_id)].extend(sorted(g.index for g in gts[:target.inst_count]))
    keys = sorted(chosen)
    return [by_key[key] for key in keys], [chosen[key] for key in keys]


class BopSplits:
    """A BOP folder's classes, splits and instances (module docstring).

    Args:
        root: the BOP folder.
        objects: object ids in one-hot order (None: all of ``models_info.json``).
        train_split, test_split: split folder names.
        test_targets: targets file in the root (None, or a missing file: every visible test instance).
        min_visib_fract: training and validation instances visible less than this are left out.
        continuous_steps: see :meth:`ObjectClasses.from_models_info`.

    Raises:
        ValueError: ``min_visib_fract`` outside [0, 1].
    """

    def __init__(self, root: str | Path, objects: Sequence[int] | None = None, train_split: str = "train",
                 test_split: str = "test", test_targets: str | None = TEST_TARGETS_FILE,
                 min_visib_fract: float = 0.1, continuous_steps: int = DEFAULT_CONTINUOUS_STEPS) -> None:
        if not 0 <= min_visib_fract <= 1:
            raise ValueError(f"min_visib_fract: expected a fraction in [0, 1], got {min_visib_fract}")
        self.root = Path(root)
        self.objects = None if objects is None else [int(o) for o in objects]
        self.train_split, self.test_split = train_split, test_split
        self.test_targets = test_targets
        self.min_visib_fract = float(min_visib_fract)
        self.continuous_steps = int(continuous_steps)
        self._layout: BopLayout | None = None
        self._classes: ObjectClasses | None = None
        self._test: dict[str, list[int]] | None = None

    @property
    def layout(self) -> BopLayout:
        """The BOP folder (opened on first use)."""
        if self._layout is None:
            self._layout = BopLayout(self.root)
        return self._layout

    @property
    def classes(self) -> ObjectClasses:
        """The objects used, in one-hot order (read on first use)."""
        if self._classes is None:
            self._classes = ObjectClasses.from_models_info(self.layout.models_info, self.objects, BOP_UNIT_M,
                                                           self.continuous_steps)
        return self._classes

    def test_instances(self) -> dict[str, list[int]]:
        """Test image name -> the ground-truth indices the evaluation scores, in image order."""
        if self._test is None:
            targets = self.test_targets
            if targets is not None and not (self.layout.root / targets).is_file():
                targets = None
            images, rows = target_instances(self.layout.images(self.test_split), self.layout, targets,
                                            self.classes.ids)
            self._test = {im.name: r for im, r in zip(images, rows, strict=True)}
        return self._test

    def split_frames(self, val_split: str, val_frames: int | None, train_fraction: float, subset_seed: int,
                     sets: Sequence[str] = ALL_SETS) -> dict[str, list[BopImage]]:
        """The images of the ``sets`` among train, val and test
        (:func:`fsnet.data.components.splits.split_lists`)."""
        def read_split(name: str) -> list[BopImage]:
            if name == "train":
                return self.layout.images(self.train_split)
            chosen = self.test_instances()
            return [im for im in self.layout.images(self.test_split) if im.name in chosen]

        return split_lists(read_split, val_split, val_frames, train_fraction, subset_seed, sets)

    def instances(self, images: Sequence[BopImage]) -> list[list[int]]:
        """Per image the ground-truth indices to use: the targets for test images, else the visible enough
        instances of the classes."""
        known = set(self.classes.ids)
        test = self.test_instances()
        return [test.get(im.name, []) if im.scene.split == self.test_split else
                [g.index for g in im.gts if g.obj_id in known and g.box is not None
                 and g.visib_fract >= self.min_visib_fract] for im in images]

    def evaluation_models(self) -> dict:
        """Per class its evaluation model's vertices (metres), diameter (metres), symmetric flag and name
        (:class:`fsnet.models.add_evaluation.AddEvaluation`'s arguments)."""
        return {"model_points": [self.layout.model_points(c.class_id) * BOP_UNIT_M for c in self.classes],
                "diameters": [c.diameter for c in self.classes], "symmetric": [c.symmetric for c in self.classes],
                "names": list(self.classes.names)}

    def model_surfaces(self, count: int, seed: int = 0) -> list[np.ndarray]:
        """Per class ``count`` points on its model's surface (:func:`model_surfaces`)."""
        return model_surfaces(self.layout, [c.class_id for c in self.classes], count, seed)


def model_surfaces(layout: BopLayout, obj_ids: Sequence[int], count: int, seed: int = 0) -> list[np.ndarray]:
    """Per object ``count`` points even by area on its model's surface (``models/``; metres, float32): what pose
    refinement fits (:func:`fsnet.geometry.surface.surface_points`).

    Raises:
        FileNotFoundError: an object without a model file. ValueError: a model without faces.
    """
    surfaces = []
    for obj_id in obj_ids:
        path = layout.model_path(obj_id)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no model of object {obj_id} to refine its poses against")
        mesh = read_ply(path)
        if len(mesh.faces) == 0:
            raise ValueError(f"{path}: the model has no faces; refining poses against it needs a surface")
        surfaces.append(surface_points(mesh.vertices * BOP_UNIT_M, mesh.faces, count, seed).astype(np.float32))
    return surfaces


class BopSplitsMixin:
    """The folder, the classes and the images of a stage of a DataModule over a BOP folder, from its
    :class:`BopSplits` (``self.splits``). Listed before the NOCS DataModule a BOP one extends, whose NOCS folder
    and categories these replace; the validation and subset settings are that DataModule's."""

    splits: BopSplits
    val_split: str
    val_frames: int | None
    train_fraction: float
    subset_seed: int

    @property
    def layout(self) -> BopLayout:
        """The BOP folder (opened on first use)."""
        return self.splits.layout

    @property
    def classes(self) -> ObjectClasses:
        """The objects used, in one-hot (label) order (from ``models_info.json``, read on first use)."""
        return self.splits.classes

    def split_frames(self, stage: str | None = None) -> dict[str, list[BopImage]]:
        """The images of the sets a stage needs (:data:`STAGE_SETS`; None: train, val and test)."""
        return self.splits.split_frames(self.val_split, self.val_frames, self.train_fraction, self.subset_seed,
                                        STAGE_SETS.get(stage, STAGE_SETS[None]))
