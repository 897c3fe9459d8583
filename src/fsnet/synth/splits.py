"""The generator's splits, whatever the output format: train scenes use the train models, test scenes the test
models (NOCS: the category-level split of instances; BOP: the same objects in both). Each format names its
split folders after them (NOCS ``Real/train``, BOP ``train/``)."""

from __future__ import annotations

SPLITS: tuple[str, ...] = ("train", "test")
"""In output order (train frames first)."""


def check_split(split: str) -> str:
    """``split`` itself when it is one of :data:`SPLITS`, else a ValueError."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return split
