"""The object classes a dataset holds: what the shape network's one-hot runs over, and everything per class that
the samples, the loss, the pose and the evaluation need.

One mechanism for category-level and instance-level data:

- NOCS (:meth:`ObjectClasses.nocs`): the six categories of :mod:`fsnet.constants`, their mean sizes, the
  NOCS symmetry rule (bottle, bowl, can circular about y; a mug only when its handle is hidden);
- BOP / LINEMOD (:meth:`ObjectClasses.from_models_info`): one class per object, its own size as the "mean"
  size (instance level: the size residual is zero unless the augmentation deforms the object), its diameter,
  and its symmetries from ``models_info.json``: a continuous symmetry about the model's y axis is the circular
  case (red vector unused, as for a NOCS bottle); discrete symmetries, and continuous ones about any other axis
  (discretised into ``continuous_steps`` turns), are a set of rotations whose equivalent poses the rotation
  loss does not punish (:mod:`fsnet.models.losses`).

Class *index* (0..C-1) is what the network and the batches carry; class *id* what files carry (NOCS class id
1..6, BOP ``obj_id``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from fsnet.constants import CATEGORIES, CATEGORY_ID, HANDLE_CATEGORY, MEAN_SIZES_M, is_symmetric
from fsnet.formats.bop.models_info import ModelInfo
from fsnet.formats.bop.paths import model_name

Y_AXIS_TOL = 1e-3
"""1 - |cos| below which a continuous symmetry axis counts as the model's y axis."""
DEFAULT_CONTINUOUS_STEPS = 36
"""Turns a continuous symmetry about an axis other than y is discretised into (10 degrees apart)."""


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to a 3x3 matrix (published symmetry rotations are rounded)."""
    u, _, vt = np.linalg.svd(R)
    out = u @ vt
    if np.linalg.det(out) < 0:
        u[:, -1] *= -1
        out = u @ vt
    return out


def _turns(axis: np.ndarray, steps: int) -> list[np.ndarray]:
    """Rotations by k * 360 / steps degrees about a unit axis, k = 1..steps-1 (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    out = []
    for k in range(1, steps):
        angle = 2 * math.pi * k / steps
        out.append(np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K)
    return out


@dataclass(frozen=True)
class ObjectClass:
    """One class.

    Attributes:
        name: ``bottle`` (NOCS), ``obj_000001`` (BOP).
        class_id: the id files use (NOCS 1..6, BOP obj_id).
        mean_size: (3,) metres: the category mean size (NOCS) or the object's own size (instance level); the
            size residual is relative to it.
        diameter: metres, what the cut radius scales with: the object's diameter (BOP), the diagonal of the
            mean-size box for a category (which bounds its instances' diameters about as well).
        circular: circularly symmetric about the model's y axis.
        circular_when_handle_hidden: circular only when the handle is hidden (the NOCS mug).
        rotations: further (3, 3) rotations g of the model frame that leave the object unchanged (R g is as good
            as R), identity left out.
        symmetric: evaluated with ADD-S (any symmetry at all).
    """

    name: str
    class_id: int
    mean_size: tuple[float, float, float]
    diameter: float
    circular: bool = False
    circular_when_handle_hidden: bool = False
    rotations: tuple[np.ndarray, ...] = ()
    symmetric: bool = False

    def is_circular(self, handle_visible: bool = True) -> bool:
        return self.circular or (self.circular_when_handle_hidden and not handle_visible)


class ObjectClasses:
    """The ordered classes of a dataset (index = position).

    Args:
        classes: at least one, with distinct names and ids.
    """

    def __init__(self, classes: Sequence[ObjectClass]) -> None:
        self.classes = tuple(classes)
        if not self.classes:
            raise ValueError("ObjectClasses: expected at least one class")
        for attr in ("name", "class_id"):
            values = [getattr(c, attr) for c in self.classes]
            if len(set(values)) != len(values):
                raise ValueError(f"ObjectClasses: {attr}s must be distinct, got {values}")
        self._index = {c.class_id: i for i, c in enumerate(self.classes)}
        self._mean_sizes = torch.tensor([c.mean_size for c in self.classes], dtype=torch.float32)
        self._diameters = torch.tensor([c.diameter for c in self.classes], dtype=torch.float32)
        size = 1 + max(len(c.rotations) for c in self.classes)
        self._groups = torch.as_tensor(np.stack([
            np.stack([np.eye(3), *c.rotations, *[np.eye(3)] * (size - 1 - len(c.rotations))])
            for c in self.classes]), dtype=torch.float32)  # (C, G, 3, 3)

    # ---------------------------------------------------------------------------------------- building
    def to_plain(self) -> list[dict]:
        """The classes as plain values (lists, floats, bools): what a checkpoint records
        (:mod:`fsnet.inference.checkpoint`); :meth:`from_plain` reads it back."""
        return [{"name": c.name, "class_id": int(c.class_id), "mean_size": [float(v) for v in c.mean_size],
                 "diameter": float(c.diameter), "circular": bool(c.circular),
                 "circular_when_handle_hidden": bool(c.circular_when_handle_hidden),
                 "rotations": [np.asarray(r, dtype=np.float64).tolist() for r in c.rotations],
                 "symmetric": bool(c.symmetric)} for c in self.classes]

    @classmethod
    def from_plain(cls, entries: Sequence[Mapping]) -> ObjectClasses:
        """The classes of :meth:`to_plain`'s output.

        Raises:
            ValueError: an entry lacks a field or holds a wrong value.
        """
        out = []
        for i, e in enumerate(entries):
            try:
                out.append(ObjectClass(str(e["name"]), int(e["class_id"]),
                                       tuple(float(v) for v in e["mean_size"]), float(e["diameter"]),
                                       bool(e["circular"]), bool(e["circular_when_handle_hidden"]),
                                       tuple(np.asarray(r, dtype=np.float64).reshape(3, 3) for r in e["rotations"]),
                                       bool(e["symmetric"])))
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f"classes[{i}]: expected the fields of ObjectClass, got {e!r} ({err})") from None
        return cls(out)

    @classmethod
    def nocs(cls) -> ObjectClasses:
        """The six NOCS categories (:mod:`fsnet.constants`)."""
        out = []
        for name in CATEGORIES:
            size = MEAN_SIZES_M[name]
            # the diagonal as float32, the unit the cut radius has always been computed in
            diameter = float(torch.linalg.vector_norm(torch.tensor(size, dtype=torch.float32)))
            out.append(ObjectClass(name, CATEGORY_ID[name], size, diameter, circular=is_symmetric(name),
                                   circular_when_handle_hidden=name == HANDLE_CATEGORY,
                                   symmetric=is_symmetric(name)))
        return cls(out)

    @classmethod
    def from_models_info(cls, infos: Mapping[int, ModelInfo], obj_ids: Sequence[int] | None = None,
                         unit_m: float = 0.001,
                         continuous_steps: int = DEFAULT_CONTINUOUS_STEPS) -> ObjectClasses:
        """One class per object of a BOP ``models_info.json``.

        Args:
            infos: object id -> :class:`fsnet.formats.bop.models_info.ModelInfo`.
            obj_ids: the objects to use, in this order (default: all, ascending).
            unit_m: metres per unit of ``infos`` (BOP: millimetres).
            continuous_steps: turns a continuous symmetry about an axis other than y becomes.

        Raises:
            ValueError: an object id not in ``infos``.
        """
        ids = sorted(infos) if obj_ids is None else [int(i) for i in obj_ids]
        missing = [i for i in ids if i not in infos]
        if missing:
            raise ValueError(f"objects {missing} not in models_info.json (it has {sorted(infos)})")
        out = []
        for obj_id in ids:
            info = infos[obj_id]
            circular = False
            rotations = [_orthonormal(T[:3, :3]) for T in info.symmetries_discrete]
            for axis, _offset in info.symmetries_continuous:
                if 1.0 - abs(float(axis[1])) < Y_AXIS_TOL:
                    circular = True
                else:
                    rotations.extend(_turns(axis, continuous_steps))
            out.append(ObjectClass(model_name(obj_id), obj_id, tuple(float(s) * unit_m for s in info.size),
                                   float(info.diameter) * unit_m, circular=circular, rotations=tuple(rotations),
                                   symmetric=info.symmetric))
        return cls(out)

    # ---------------------------------------------------------------------------------------- lookups
    def __len__(self) -> int:
        return len(self.classes)

    def __getitem__(self, index: int) -> ObjectClass:
        return self.classes[index]

    def __repr__(self) -> str:
        return f"ObjectClasses({list(self.names)})"

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.classes)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(c.class_id for c in self.classes)

    def index_of(self, class_id: int) -> int:
        """The index of the class with id ``class_id``; ValueError naming the known ids otherwise."""
        try:
            return self._index[int(class_id)]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"class_id: expected one of {list(self.ids)}, got {class_id!r}") from None

    def mean_sizes(self) -> torch.Tensor:
        """(C, 3) float32 metres."""
        return self._mean_sizes.clone()

    def mean_size(self, index: int) -> torch.Tensor:
        """(3,) float32 metres of one class."""
        return self._mean_sizes[index].clone()

    def diameter(self, index: int) -> torch.Tensor:
        """() float32 metres of one class."""
        return self._diameters[index]

    def circular_table(self, handle_visible: bool = True) -> tuple[bool, ...]:
        """Per class whether it is circular about y (test time: handles count as visible)."""
        return tuple(c.is_circular(handle_visible) for c in self.classes)

    @property
    def group_size(self) -> int:
        """Rotations per class in :meth:`symmetry_group` (the largest set plus the identity; 1 for NOCS)."""
        return int(self._groups.shape[1])

    def symmetry_group(self, index: int) -> torch.Tensor:
        """(group_size, 3, 3) float32: the identity, the class's rotations, then identities as padding."""
        return self._groups[index]
