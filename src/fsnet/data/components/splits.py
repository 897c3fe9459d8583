"""Which frames of a NOCS-layout dataset train, validate and test (shared by every NOCS DataModule).

- train: the frames of ``Real/train_list.txt`` minus the validation frames; ``train_fraction`` then keeps a
  deterministic subset of the training IMAGES (a fixed permutation drawn from ``subset_seed``; a smaller
  fraction's subset lies inside a larger one's), as in the paper's data-efficiency study.
- val (``val_split: train``, the default): whole training SCENES held out of training, evenly spaced along the
  training list, until at least ``val_frames`` frames are held out. Whole scenes, because the frames of one
  scene are views of one arrangement: a frame whose neighbours are trained on says little about new data.
  These frames choose the tested checkpoint (``test_ckpt=best``), so the test split never does.
  ``val_split: test`` takes ``val_frames`` evenly spaced frames of the test split instead (for watching
  training only; :func:`split_frame_lists` warns); there ``val_frames: null`` takes the whole test split.
- test: every frame of ``Real/test_list.txt``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from fsnet.formats.nocs import NocsFrame, NocsLayout

VAL_SPLITS: tuple[str, ...] = ("train", "test")


def check_train_fraction(fraction: object) -> float:
    """``fraction`` as a float in (0, 1].

    Raises:
        ValueError: anything else.
    """
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise ValueError(f"train_fraction: expected 0 < f <= 1, got {fraction!r}")
    return float(fraction)


def check_val_settings(val_split: object, val_frames: object) -> None:
    """Raise ValueError unless ``val_split`` is one of :data:`VAL_SPLITS` and ``val_frames`` an int >= 1 or None."""
    if val_split not in VAL_SPLITS:
        raise ValueError(f"val_split: expected one of {VAL_SPLITS}, got {val_split!r}")
    if val_frames is not None and (isinstance(val_frames, bool) or not isinstance(val_frames, int)
                                   or val_frames < 1):
        raise ValueError(f"val_frames: expected an int >= 1 or null, got {val_frames!r}")


def train_frame_subset(frames: Sequence[NocsFrame], fraction: float, seed: int = 0) -> list[NocsFrame]:
    """A deterministic subset of ``ceil(fraction * n)`` training frames, kept in list order.

    The subset is the first frames of a fixed permutation (``numpy.random.default_rng(seed)``), so a
    smaller fraction's subset lies inside a larger one's.

    Raises:
        ValueError: ``fraction`` outside (0, 1].
    """
    fraction = check_train_fraction(fraction)
    n = len(frames)
    if fraction == 1 or n == 0:
        return list(frames)
    k = max(1, math.ceil(fraction * n - 1e-9))
    keep = np.sort(np.random.default_rng(seed).permutation(n)[:k])
    return [frames[i] for i in keep]


def evenly_spaced(n: int, k: int | None) -> np.ndarray:
    """Indices of ``min(k, n)`` items evenly spaced over ``0..n-1`` (all of them for ``k`` None)."""
    if k is None or k >= n:
        return np.arange(n)
    if k < 1:
        raise ValueError(f"val_frames: expected >= 1 or null, got {k}")
    return np.unique(np.floor(np.arange(k) * (n / k)).astype(np.int64))


def scene_of(frame: NocsFrame) -> str:
    """The scene a frame belongs to: its name without the frame number (``train/scene_1``; a BOP image's
    ``train/000001``)."""
    return frame.name.rsplit("/", 1)[0]


def held_out_scenes(frames: Sequence[NocsFrame], min_frames: int) -> np.ndarray:
    """Indices (list order) of the frames of whole scenes, evenly spaced over the scenes in list order: the
    fewest scenes that hold at least ``min_frames`` frames. The same scenes in every run.

    Raises:
        ValueError: that would leave no scene to train on.
    """
    scenes = list(dict.fromkeys(scene_of(f) for f in frames))  # unique, in list order
    members: dict[str, list[int]] = {s: [] for s in scenes}
    for i, f in enumerate(frames):
        members[scene_of(f)].append(i)
    for k in range(1, len(scenes)):  # at least one scene stays for training
        held = sorted(i for j in evenly_spaced(len(scenes), k) for i in members[scenes[j]])
        if len(held) >= min_frames:
            return np.asarray(held, dtype=np.int64)
    raise ValueError(f"val_frames={min_frames}: the training list has {len(frames)} frames in {len(scenes)} "
                     "scenes; holding out whole scenes for that many validation frames leaves none to train on "
                     "(lower data.val_frames)")


ALL_SETS: tuple[str, ...] = ("train", "val", "test")

STAGE_SETS: dict[str | None, tuple[str, ...]] = {
    None: ALL_SETS, "fit": ("train", "val"), "validate": ("val",), "test": ("test",),
    "predict": ("test",),
}
"""The frame sets each Lightning stage needs (``setup(stage)``); a stage reads only the splits of its sets."""


def split_frame_lists(layout: NocsLayout, val_split: str, val_frames: int | None, train_fraction: float,
                      subset_seed: int, sets: Sequence[str] = ALL_SETS) -> dict[str, list[NocsFrame]]:
    """The train, val and test frames of a NOCS dataset, by the rules of this module's docstring
    (:func:`split_lists`)."""
    return split_lists(layout.split_frames, val_split, val_frames, train_fraction, subset_seed, sets)


def split_lists(read_split: Callable[[str], Sequence], val_split: str, val_frames: int | None,
                train_fraction: float, subset_seed: int, sets: Sequence[str] = ALL_SETS) -> dict[str, list]:
    """The train, val and test sets of a dataset whose ``read_split("train" | "test")`` lists the frames of a
    split (anything with a ``name`` whose last part is the frame and the rest its scene: NOCS frames, BOP
    images).

    Only the sets named in ``sets`` are returned and only the splits they need are read, so a folder that
    holds nothing but its test split serves the test set.
    """
    check_val_settings(val_split, val_frames)
    lists: dict[str, list] = {}

    def split(name: str) -> list:
        if name not in lists:
            lists[name] = list(read_split(name))
        return lists[name]

    out: dict[str, list] = {}
    if "val" in sets and val_split == "test":
        warnings.warn("val_split=test: validation frames come from the TEST split, so the validation score (and "
                      "test_ckpt=best) sees the test data; use it to watch training, not to choose anything",
                      stacklevel=3)
        test = split("test")
        out["val"] = [test[i] for i in evenly_spaced(len(test), val_frames)]
    if val_split == "train" and ("val" in sets or "train" in sets):
        if val_frames is None:
            raise ValueError("val_frames=null with val_split=train would hold out every training frame")
        train = split("train")
        held = held_out_scenes(train, val_frames)
        if "val" in sets:
            out["val"] = [train[i] for i in held]
        held_set = set(held.tolist())
        lists["train"] = [f for i, f in enumerate(train) if i not in held_set]
    if "train" in sets:
        out["train"] = train_frame_subset(split("train"), train_fraction, subset_seed)
    if "test" in sets:
        out["test"] = split("test")
    return {name: out[name] for name in ALL_SETS if name in out}
