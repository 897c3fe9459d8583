"""``fsnet-data check ROOT`` on a BOP folder: the checks of :mod:`fsnet.formats.bop.check` over the root's files,
every scene and every image, one ``<file>: <what is wrong>`` line per problem and a summary."""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path
from typing import TextIO

from tqdm import tqdm

from fsnet.formats.bop import (
    DEFAULT_BBOX_TOL_PX,
    BopLayout,
    check_image,
    check_models,
    check_scene,
    check_targets,
    model_name,
)
from fsnet.formats.bop.models_info import ROTATION_TOL


def run_bop_check(root: str | Path, split: str = "all", bbox_tol: int | None = None, rot_tol: float | None = None,
                  progress: bool | None = None, out: TextIO | None = None) -> int:
    """Check a BOP folder (``split``: one split folder, or ``all``); returns 1 when any problem was found.

    Args:
        root: the BOP folder.
        split: a split folder name or ``all``.
        bbox_tol: pixels ``bbox_visib`` may lie from its mask's extent (None: the BOP default).
        rot_tol: tolerance of the rotation checks (None: the BOP default).
        progress: show a tqdm bar on stderr (None: only on a terminal).
        out: where to print (default stdout).
    """
    out = out if out is not None else sys.stdout
    bbox_tol = DEFAULT_BBOX_TOL_PX if bbox_tol is None else bbox_tol
    rot_tol = ROTATION_TOL if rot_tol is None else rot_tol
    problems = 0

    def emit(line: str) -> None:
        nonlocal problems
        problems += 1
        tqdm.write(line, file=out)

    layout = BopLayout(root)
    summaries = []
    camera_hw = None
    try:
        camera = layout.camera()
        camera_hw = None if camera is None else (int(camera["height"]), int(camera["width"]))
    except ValueError as err:
        emit(str(err))
    for line in check_models(layout):
        emit(line)
    try:
        infos = layout.models_info
    except (FileNotFoundError, ValueError):
        infos = None  # reported by check_models
    splits = layout.splits() if split == "all" else [split]
    if not splits:
        emit(f"{layout.root}: no split folder (expected e.g. test/000001/scene_camera.json)")
    for name in splits:
        try:
            scenes = layout.scenes(name)
        except (FileNotFoundError, ValueError) as err:
            emit(str(err))
            continue
        counts: Counter = Counter()
        images = 0
        for scene in scenes:
            scene_problems = check_scene(scene)
            for line in scene_problems:
                emit(line)
            if scene_problems:
                continue
            for image in tqdm(scene.images, desc=f"check {scene.name}", unit="image", file=sys.stderr,
                              disable=None if progress is None else not progress, leave=False):
                result = check_image(image, infos, camera_hw, bbox_tol, rot_tol)
                for line in result.problems:
                    emit(line)
                counts += result.instances
                images += 1
        per_object = ", ".join(f"{model_name(o)} {n}" for o, n in sorted(counts.items()))
        summaries.append(f"  {name}: {len(scenes)} scenes, {images} images, {sum(counts.values())} instances: "
                         f"{per_object or 'none'}")
    if split in ("all", "test") and "test" in layout.splits():
        for line in check_targets(layout):
            emit(line)
    print(f"checked {root} (BOP layout; {', '.join(splits) or 'no splits'})", file=out)
    for line in summaries:
        print(line, file=out)
    print(f"{problems} problem{'s' if problems != 1 else ''}" if problems else "no problems", file=out)
    return 1 if problems else 0
