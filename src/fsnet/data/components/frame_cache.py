"""The decoded images of the last few frames a data-loading process read.

An object dataset serves several objects per frame, and :class:`fsnet.data.components.nocs_objects.
FrameGroupedSampler` visits them one after the other, so keeping the last frames' decoded depth and mask saves
one PNG decode per object. Each DataLoader worker holds its own cache.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

Images = TypeVar("Images")


class FrameCache(Generic[Images]):
    """Least-recently-used cache of ``load(frame_index)``.

    Args:
        size: frames kept (0: none, every call loads).
        load: decodes a frame's images; a picklable callable (e.g. a bound method), since DataLoader workers
            receive the dataset by pickling under the spawn and forkserver start methods.
    """

    def __init__(self, size: int, load: Callable[[int], Images]) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise ValueError(f"cache_frames: expected an int >= 0, got {size!r}")
        self.size = size
        self.load = load
        self._entries: OrderedDict[int, Images] = OrderedDict()

    def __call__(self, frame_index: int) -> Images:
        cached = self._entries.get(frame_index)
        if cached is not None:
            self._entries.move_to_end(frame_index)
            return cached
        images = self.load(frame_index)
        if self.size:
            self._entries[frame_index] = images
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return images
