"""What a dataset layout needs from the generator: the interface :mod:`fsnet.synth.generate` and the frame
workers of :mod:`fsnet.synth.frame` run, one implementation per ``format`` of the config.

- :class:`fsnet.synth.nocs_output.NocsOutput` (``format: nocs``): the NOCS-REAL layout;
- :class:`fsnet.synth.bop_output.BopOutput` (``format: bop``): the BOP layout (LINEMOD).

Workers call :meth:`SynthOutput.label`, :meth:`~SynthOutput.completed` and :meth:`~SynthOutput.write` per
frame (in any order, in any process); the parent calls :meth:`~SynthOutput.record` for every frame in
output order, then :meth:`~SynthOutput.finish`. The renderer, sensor model, scenes, seeding, workers and the
output folder's handling are shared: only labelling and files differ.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fsnet.synth.config import SynthConfig
from fsnet.synth.scene import Scene
from fsnet.synth.shape_library import ShapeLibrary
from fsnet.synth.view import RenderedView

Task = tuple[str, int, int]
"""A frame to generate: ``(split, scene, index)``; scenes numbered from 1, frames from 0."""


@dataclass(frozen=True)
class FrameSummary:
    """What the parent needs from one written frame.

    Attributes:
        split, scene, index: the task.
        name: the frame's name in the layout.
        class_ids: class (NOCS) or object (BOP) ids of its annotated, visible instances.
        skipped: kept from an interrupted run (resume) instead of being rendered.
        record: format-specific data for :meth:`SynthOutput.record` (BOP: the image's JSON entries).
    """

    split: str
    scene: int
    index: int
    name: str
    class_ids: tuple[int, ...]
    skipped: bool
    record: Any = None


class SynthOutput(ABC):
    """One dataset layout as the generator writes it (see the module docstring).

    Args:
        cfg: the dataset config.
        library: the models of both splits.
    """

    def __init__(self, cfg: SynthConfig, library: ShapeLibrary):
        self.cfg = cfg
        self.library = library

    @classmethod
    @abstractmethod
    def make_library(cls, cfg: SynthConfig) -> ShapeLibrary:
        """The models of a dataset of this format (both splits) as the config describes them."""

    # --------------------------------------------------------------------------- the output folder

    @abstractmethod
    def looks_like_dataset(self, root: Path) -> bool:
        """Whether ``root`` holds (part of) a dataset of this layout: overwrite refuses to delete such data
        that fsnet-synth did not write."""

    @abstractmethod
    def remove_generated(self, root: Path) -> None:
        """Delete what this layout writes under ``root`` (nothing else; the card is the caller's)."""

    @abstractmethod
    def temp_dirs(self, root: Path) -> list[Path]:
        """Folders that may hold an interrupted writer's temporary files."""

    # --------------------------------------------------------------------------- parent side

    @abstractmethod
    def write_models(self, root: Path) -> None:
        """Write the models (and whatever else does not depend on the frames) before the frames."""

    @abstractmethod
    def record(self, summary: FrameSummary) -> None:
        """Called for every frame in output order, once it is written (or kept)."""

    @abstractmethod
    def finish(self, root: Path, summaries: Sequence[FrameSummary]) -> None:
        """Write what needs every frame (split lists, targets) once all are written."""

    @abstractmethod
    def card(self, summaries: Sequence[FrameSummary] | None) -> dict[str, Any]:
        """The layout's entries of the dataset card: ``description``, ``counts`` per split (the caller adds
        ``frames`` and ``scenes``) and any others; ``summaries`` is None while the dataset is incomplete."""

    # --------------------------------------------------------------------------- worker side

    @abstractmethod
    def label(self, scene: Scene, view: RenderedView) -> Any:
        """Label a rendered view of ``scene``: the format's frame, ready to write."""

    @abstractmethod
    def shows_objects(self, frame: Any) -> bool:
        """Whether a labelled frame shows an annotated object (else the worker draws another view)."""

    @abstractmethod
    def completed(self, task: Task) -> FrameSummary | None:
        """The summary of a frame an earlier run wrote completely, else None (for resume)."""

    @abstractmethod
    def write(self, task: Task, frame: Any) -> FrameSummary:
        """Write a labelled frame (atomically; what marks it complete last)."""
