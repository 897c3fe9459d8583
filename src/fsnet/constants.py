"""Dataset conventions shared by every part of fsnet (one place, never literals elsewhere).

Categories follow the NOCS order with ids 1..6 (0 is background). Mean sizes are the values every
public FS-Net-family code base uses, in metres (x, y, z of the canonical frame, y up).
"""

from __future__ import annotations

CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
"""Category names; the category id of ``CATEGORIES[i]`` is ``i + 1``."""

NUM_CATEGORIES: int = len(CATEGORIES)
BACKGROUND_ID: int = 0
MASK_BACKGROUND: int = 255
"""Value of background pixels in NOCS instance masks."""

CATEGORY_ID: dict[str, int] = {name: i + 1 for i, name in enumerate(CATEGORIES)}

SYMMETRIC_ABOUT_Y: frozenset[str] = frozenset({"bottle", "bowl", "can"})
"""Categories that are circularly symmetric about their y axis."""

HANDLE_CATEGORY: str = "mug"
"""Symmetric about y only when its handle is not visible (``handle_visibility == 0``)."""

MEAN_SIZES_M: dict[str, tuple[float, float, float]] = {
    "bottle": (0.087, 0.220, 0.089),
    "bowl": (0.165, 0.080, 0.165),
    "camera": (0.088, 0.128, 0.156),
    "can": (0.068, 0.146, 0.072),
    "laptop": (0.346, 0.200, 0.335),
    "mug": (0.146, 0.083, 0.114),
}

NOCS_REAL_INTRINSICS: dict[str, float] = {
    "fx": 591.0125,
    "fy": 590.16775,
    "cx": 322.525,
    "cy": 244.11084,
    "width": 640,
    "height": 480,
}
"""Pinhole camera of NOCS-REAL (pixels)."""
INTRINSICS_KEYS: tuple[str, ...] = ("fx", "fy", "cx", "cy")
"""The pinhole parameters (pixels) of an intrinsics mapping such as :data:`NOCS_REAL_INTRINSICS`."""

DEPTH_UNIT_M: float = 0.001
"""NOCS depth PNGs are uint16 millimetres."""


def category_id(name: str) -> int:
    """Category id (1..6) of a category name; raises ``ValueError`` for unknown names."""
    try:
        return CATEGORY_ID[name]
    except KeyError:
        raise ValueError(f"unknown category {name!r}; expected one of {CATEGORIES}") from None


def category_name(class_id: int) -> str:
    """Category name of a class id (1..6); raises ``ValueError`` outside that range."""
    if not 1 <= int(class_id) <= NUM_CATEGORIES:
        raise ValueError(f"class id {class_id} outside 1..{NUM_CATEGORIES}")
    return CATEGORIES[int(class_id) - 1]


def is_symmetric(name: str, handle_visible: bool = True) -> bool:
    """Whether an instance is circularly symmetric about its y axis, by the NOCS rule (the only place the
    rule is written): bottle, bowl and can always; a mug only when its handle is not visible.

    >>> is_symmetric("can"), is_symmetric("mug"), is_symmetric("mug", handle_visible=False)
    (True, False, True)
    """
    return name in SYMMETRIC_ABOUT_Y or (name == HANDLE_CATEGORY and not handle_visible)


def symmetric_by_category(handle_visible: bool = True) -> tuple[bool, ...]:
    """:func:`is_symmetric` of every category, in ``CATEGORIES`` order (index = class id - 1): the lookup
    table that vectorised code indexes with a tensor of category indices.

    >>> symmetric_by_category(), symmetric_by_category(handle_visible=False)
    ((True, True, False, True, False, False), (True, True, False, True, False, True))
    """
    return tuple(is_symmetric(name, handle_visible) for name in CATEGORIES)
