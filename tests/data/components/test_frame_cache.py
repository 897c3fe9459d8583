"""FrameCache: least recently used frames kept, loads counted, picklable with a bound-method loader."""

from __future__ import annotations

import pickle

import pytest

from fsnet.data.components.frame_cache import FrameCache


class Loader:
    def __init__(self) -> None:
        self.calls: list[int] = []

    def load(self, index: int) -> tuple[int, int]:
        self.calls.append(index)
        return index, -index


def test_the_least_recently_used_frame_is_dropped_first():
    loader = Loader()
    cache = FrameCache(2, loader.load)
    for index in (0, 1, 0, 2, 0, 1):  # 1 is dropped when 2 arrives (0 was used after it)
        assert cache(index) == (index, -index)
    assert loader.calls == [0, 1, 2, 1]


def test_size_zero_loads_every_time_and_bad_sizes_are_refused():
    loader = Loader()
    cache = FrameCache(0, loader.load)
    cache(3), cache(3)
    assert loader.calls == [3, 3]
    for size in (-1, 1.5, True):
        with pytest.raises(ValueError, match="cache_frames: expected an int >= 0"):
            FrameCache(size, loader.load)


def test_it_travels_to_worker_processes_by_pickling():
    loader = Loader()
    copy = pickle.loads(pickle.dumps(FrameCache(1, loader.load)))
    assert copy(5) == (5, -5) and copy.size == 1
