"""The small synthetic configs the synth tests share (imported by name: pytest puts this folder on the path)."""

from __future__ import annotations

from pathlib import Path

from fsnet.synth.config import SynthConfig


def tiny(root: Path | str, **changes) -> SynthConfig:
    """A config of 8 frames at 160x120 (2 scenes of 2 frames per split)."""
    base = dict(train_frames=4, test_frames=4, frames_per_scene=2, camera={"width": 160, "height": 120},
                models={"train_per_category": 1, "test_per_category": 1}, min_visible_px=20, handle_min_px=3,
                workers=1, progress=False)
    base.update(changes)
    return SynthConfig(root=str(root), **base)


def tiny_bop(root: Path | str, **changes) -> SynthConfig:
    """The same size in the BOP layout, with 4 of the LINEMOD-like objects (two of them symmetric)."""
    base = dict(format="bop", bop={"objects": [1, 5, 10, 11]}, scene={"objects": (2, 4)})
    base.update(changes)
    return tiny(root, **base)
