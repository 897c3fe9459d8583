"""Validation frames: whole training scenes, evenly spaced, the same in every run."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from fsnet.data.components.splits import held_out_scenes, scene_of


@dataclass(frozen=True)
class Frame:
    name: str


def frames(scene_sizes: list[int]) -> list[Frame]:
    return [Frame(f"train/scene_{s + 1}/{i:04d}") for s, n in enumerate(scene_sizes) for i in range(n)]


def test_held_out_frames_are_whole_scenes_spread_over_the_list():
    listed = frames([3] * 10)
    held = held_out_scenes(listed, 7)  # 7 frames need 3 scenes of 3
    scenes = {scene_of(listed[i]) for i in held}
    assert scenes == {"train/scene_1", "train/scene_4", "train/scene_7"}
    assert len(held) == 9 and list(held) == sorted(held)
    assert all(scene_of(f) not in scenes for i, f in enumerate(listed) if i not in set(held.tolist()))
    assert held.tolist() == held_out_scenes(listed, 7).tolist()  # deterministic


def test_held_out_scenes_never_take_every_training_scene():
    with pytest.raises(ValueError, match="leaves none to train on"):
        held_out_scenes(frames([4, 4]), 5)
    assert len(held_out_scenes(frames([4, 4]), 4)) == 4
