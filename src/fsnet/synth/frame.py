"""Frames: seeding, the scene of a frame, and the worker that renders, labels and writes frames.

A scene is a function of ``(seed, split, scene)`` and a frame of ``(seed, split, scene, frame)`` only (their
own ``numpy`` generators), so frames can be rendered in any order by any number of workers. A frame is a
view (:func:`fsnet.synth.view.render_view`) labelled and written by the config's output format
(:func:`output_for`: :mod:`fsnet.synth.nocs_output` or :mod:`fsnet.synth.bop_output`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsnet.synth.bop_output import BopOutput
from fsnet.synth.config import SynthConfig
from fsnet.synth.nocs_output import NocsOutput
from fsnet.synth.output import FrameSummary, SynthOutput, Task
from fsnet.synth.render_parts import RenderPart
from fsnet.synth.scene import Scene, sample_scene, sample_view
from fsnet.synth.shape_library import ShapeLibrary
from fsnet.synth.splits import SPLITS, check_split
from fsnet.synth.view import render_view

_SCENE_STREAM, _VIEW_STREAM, _RENDER_STREAM = 1, 2, 3
OUTPUTS: dict[str, type[SynthOutput]] = {"nocs": NocsOutput, "bop": BopOutput}
"""The output format of each ``format`` value of the config."""


def library_for(cfg: SynthConfig) -> ShapeLibrary:
    """The models of the dataset the config describes (both splits), as its format draws them."""
    return OUTPUTS[cfg.format].make_library(cfg)


def output_for(cfg: SynthConfig, library: ShapeLibrary) -> SynthOutput:
    """The output format the config names (``cfg.format``)."""
    return OUTPUTS[cfg.format](cfg, library)


def _split_index(split: str) -> int:
    return SPLITS.index(check_split(split))


def scene_rng(seed: int, split: str, scene: int) -> np.random.Generator:
    """Generator of one arrangement, from ``(seed, split, scene)`` only."""
    return np.random.default_rng([int(seed), _SCENE_STREAM, _split_index(split), int(scene)])


def frame_rngs(seed: int, split: str, scene: int,
               frame: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(viewpoint, rendering) generators of one frame, from ``(seed, split, scene, frame)`` only."""
    key = [int(seed), _split_index(split), int(scene), int(frame)]
    return (np.random.default_rng([key[0], _VIEW_STREAM, *key[1:]]),
            np.random.default_rng([key[0], _RENDER_STREAM, *key[1:]]))


def build_scene(cfg: SynthConfig, library: ShapeLibrary, split: str, scene: int) -> Scene:
    """The arrangement of scene ``scene`` of ``split`` (drawn from that split's models)."""
    models = library.split(split)
    if not models:
        raise ValueError(f"the model library has no {split} models, but {split} frames were requested")
    return sample_scene(models, scene_rng(cfg.seed, split, scene), cfg.scene)


class FrameWorker:
    """Renders, labels and writes frames; keeps the last scenes and the models' render parts cached.

    Args:
        cfg: the dataset config.
        library: the model library (both splits).
    """

    def __init__(self, cfg: SynthConfig, library: ShapeLibrary):
        self.cfg = cfg
        self.library = library
        self.output = output_for(cfg, library)
        self._scenes: dict[tuple[str, int], Scene] = {}
        self._parts: dict[str, list[RenderPart]] = {}

    def scene(self, split: str, scene: int) -> Scene:
        key = (split, scene)
        if key not in self._scenes:
            if len(self._scenes) >= 2:
                self._scenes.pop(next(iter(self._scenes)))
            self._scenes[key] = build_scene(self.cfg, self.library, split, scene)
        return self._scenes[key]

    def frame(self, split: str, scene: int, index: int) -> Any:
        """Frame ``index`` of scene ``scene`` of ``split``, labelled by the output format (not written)."""
        arrangement = self.scene(split, scene)
        view_rng, render_rng = frame_rngs(self.cfg.seed, split, scene, index)
        for _ in range(self.cfg.view_tries):
            view = sample_view(arrangement, view_rng, self.cfg.scene)
            frame = self.output.label(arrangement, render_view(self.cfg, arrangement, view, render_rng,
                                                               self._parts))
            if self.output.shows_objects(frame):  # at least one annotated object in view
                break
        return frame

    def __call__(self, task: Task) -> FrameSummary:
        if self.cfg.resume:
            done = self.output.completed(task)
            if done is not None:
                return done
        return self.output.write(task, self.frame(*task))
