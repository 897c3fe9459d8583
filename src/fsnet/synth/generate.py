"""Synthetic RGB-D datasets: the run over the output folder.

A dataset holds several viewpoints of one table-top arrangement per scene, train and test scenes apart, in
the layout the config's ``format`` names: ``nocs`` mirrors NOCS-REAL (:mod:`fsnet.synth.nocs_output`;
train scenes use the library's train models, test scenes its test models), ``bop`` the BOP layout of
LINEMOD (:mod:`fsnet.synth.bop_output`; the same instance-level objects in both splits). Both get a
``dataset_card.json`` holding the generator config, the seed and the counts.

This module plans the frames, checks the output folder (refuse, overwrite, resume), runs the frame workers
of :mod:`fsnet.synth.frame` in this process or a pool, and has the output format write what needs every
frame and the card. The config is :class:`fsnet.synth.config.SynthConfig`.

Determinism: frames depend on ``(seed, split, scene, frame)`` only, so the files are byte-identical for any
number of workers and a run can be resumed frame by frame. Each format writes a frame atomically with its
completion marker last (NOCS: the label; BOP: the image's entry in ``scene_gt_info.json``), so an
interrupted run never leaves a frame that looks complete but is not.

Ctrl-C and SIGTERM stop a run alike (:class:`fsnet.synth.stop.GenerationStopped`): the pool is terminated and
joined, the temporary files of the frames being written are removed, and the card stays incomplete.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
from tqdm import tqdm

from fsnet.formats.dataset_card import DATASET_CARD, generator_card, write_dataset_card
from fsnet.synth.config import SynthConfig
from fsnet.synth.frame import FrameWorker, library_for, output_for
from fsnet.synth.output import FrameSummary, SynthOutput, Task
from fsnet.synth.refusal import DatasetExistsError, Fix
from fsnet.synth.shape_library import ShapeLibrary
from fsnet.synth.stop import GenerationStopped
from fsnet.utils.atomic import TEMP_GLOB
from fsnet.utils.signals import interrupt_on

log = logging.getLogger(__name__)

GENERATOR = "fsnet-synth"
FORMAT_VERSION = 1
"""Bumped whenever the same config would give different files."""


# --------------------------------------------------------------------------------------------- planning


def scene_plan(n_frames: int, frames_per_scene: int) -> list[tuple[int, int]]:
    """``(scene number, frames in it)`` for a split: scenes numbered from 1, the last one possibly shorter."""
    n_scenes = -(-int(n_frames) // int(frames_per_scene))
    return [(s + 1, min(frames_per_scene, n_frames - s * frames_per_scene)) for s in range(n_scenes)]


def frame_tasks(cfg: SynthConfig) -> list[tuple[str, int, int]]:
    """Every frame as ``(split, scene, index)`` in output order (train first)."""
    tasks = []
    for split, n in (("train", cfg.train_frames), ("test", cfg.test_frames)):
        for scene, count in scene_plan(n, cfg.frames_per_scene):
            tasks += [(split, scene, i) for i in range(count)]
    return tasks


# --------------------------------------------------------------------------------------------- workers


_PROCESS_WORKER: FrameWorker | None = None
"""The worker of a pool process (set by its initializer; unused in the parent process)."""


def _init_process(cfg: SynthConfig, library: ShapeLibrary) -> None:
    global _PROCESS_WORKER
    cv2.setNumThreads(1)  # one frame per process: no nested thread pools competing for the cores
    # Ctrl-C (sent to the whole process group) is the parent's: it terminates the pool. SIGTERM keeps its
    # default, ending the process at once: it is how Pool.terminate stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _PROCESS_WORKER = FrameWorker(cfg, library)


def _process_task(task: tuple[str, int, int]) -> FrameSummary:
    assert _PROCESS_WORKER is not None, "pool process without initializer"
    return _PROCESS_WORKER(task)


def _write_frames(cfg: SynthConfig, library: ShapeLibrary, tasks: Sequence[Task], workers: int,
                  on_frame: Callable[[FrameSummary], None]) -> None:
    """Write the frames of ``tasks`` in this process (``workers <= 1``) or a pool of ``workers`` processes,
    calling ``on_frame`` with each summary in output order; an exception, Ctrl-C included, terminates and
    joins the pool before it propagates."""
    if workers <= 1:
        worker = FrameWorker(cfg, library)
        for task in tasks:
            on_frame(worker(task))
        return
    # Not fork: the caller may hold threads (tqdm's monitor, torch) that a forked child inherits mid-lock.
    # Like spawn, forkserver needs the caller's script to guard its entry point.
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload([__name__])  # workers fork with numpy, cv2, trimesh loaded
    else:  # pragma: no cover - not on POSIX
        ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_process, initargs=(cfg, library)) as pool:
        # In order, one frame per message: frames are independent, so results match workers=1.
        for summary in pool.imap(_process_task, tasks, chunksize=1):
            on_frame(summary)


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


# --------------------------------------------------------------------------------------------- dataset


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: data}


def _config_differences(old: Any, new: dict[str, Any]) -> list[str]:
    a, b = _flat(old if isinstance(old, dict) else {}), _flat(new)
    return [f"{k}: {a.get(k, '<missing>')!r} -> {b.get(k, '<missing>')!r}" for k in sorted(set(a) | set(b))
            if a.get(k, "<missing>") != b.get(k, "<missing>")]


def _fsnet_version() -> str:
    try:
        from importlib.metadata import version

        return version("fsnet")
    except Exception:  # pragma: no cover - not installed as a distribution
        return "unknown"


def _remove_generated(root: Path, output: SynthOutput) -> None:
    """Remove what fsnet-synth writes (nothing else) from ``root``."""
    output.remove_generated(root)
    (root / DATASET_CARD).unlink(missing_ok=True)


def _remove_temp_files(root: Path, output: SynthOutput) -> int:
    """Delete temporary files an interrupted writer left behind; returns how many."""
    n = 0
    for base in output.temp_dirs(root):
        if base.is_dir():
            for path in base.rglob(TEMP_GLOB):  # the atomic writer's hidden temporary names
                path.unlink(missing_ok=True)
                n += 1
    return n


def _prepare_root(root: Path, cfg: SynthConfig, output: SynthOutput) -> None:
    """Refuse, clear (overwrite) or accept (fresh, resume) the output folder; see :func:`generate_dataset`."""
    if root.exists() and not root.is_dir():
        raise DatasetExistsError(root, f"{root}: exists and is not a folder", [Fix.OTHER_ROOT])
    entries = sorted(p.name for p in root.iterdir()) if root.is_dir() else []
    if not entries:
        return
    card = generator_card(root)
    ours = card is not None and card.get("generator") == GENERATOR
    ours_layout = output.looks_like_dataset(root)
    listing = ", ".join(entries[:6]) + (", ..." if len(entries) > 6 else "")
    if cfg.overwrite:
        if ours_layout and not ours:
            raise DatasetExistsError(
                root, f"{root} holds data that fsnet-synth did not write (no {DATASET_CARD} from it: {listing}); "
                f"refusing to delete it even with overwrite=true", [Fix.REMOVE, Fix.OTHER_ROOT])
        log.info("overwrite=true: removing the previous dataset in %s", root)
        _remove_generated(root, output)
        return
    if cfg.resume:
        if not ours:
            raise DatasetExistsError(root, f"{root} is not empty ({listing}) but holds no {DATASET_CARD} "
                                     f"written by fsnet-synth: nothing to resume", [Fix.OTHER_ROOT, Fix.REMOVE])
        diffs = _config_differences(card.get("config"), cfg.identity())
        for key, now in (("format_version", FORMAT_VERSION), ("fsnet_version", _fsnet_version())):
            if card.get(key) != now:
                diffs.append(f"{key}: {card.get(key)!r} -> {now!r}")
        if diffs:
            raise DatasetExistsError(
                root, f"{root} was generated with a different config, so resume=true would mix two datasets: "
                + "; ".join(diffs[:10]) + ("; ..." if len(diffs) > 10 else ""), [Fix.SAME_CONFIG, Fix.OVERWRITE])
        removed = _remove_temp_files(root, output)
        if removed:
            log.info("resume: removed %d temporary file(s) of the interrupted run", removed)
        return
    # Resuming needs a folder fsnet-synth wrote; only then is it worth suggesting.
    raise DatasetExistsError(root, f"{root} already exists and is not empty ({listing})",
                             [Fix.OVERWRITE, Fix.RESUME, Fix.OTHER_ROOT] if ours else [Fix.OVERWRITE, Fix.OTHER_ROOT])


def _card(cfg: SynthConfig, output: SynthOutput,
          summaries: Sequence[FrameSummary] | None) -> dict[str, Any]:
    cam = cfg.camera.camera()
    card: dict[str, Any] = {
        "generator": GENERATOR,
        "format_version": FORMAT_VERSION,
        "fsnet_version": _fsnet_version(),
        "complete": summaries is not None,
        "seed": cfg.seed,
        "config": cfg.identity(),
        "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width,
                   "height": cam.height},
    }
    card.update(output.card(summaries))
    for split, n in (("train", cfg.train_frames), ("test", cfg.test_frames)):
        card["counts"][split].update(frames=n, scenes=len(scene_plan(n, cfg.frames_per_scene)))
    return card


def generate_dataset(cfg: SynthConfig | Mapping[str, Any]) -> Path:
    """Generate (or complete, or regenerate) a synthetic dataset in the layout ``cfg.format`` names.

    An existing non-empty ``root`` is refused unless ``overwrite`` (removes what fsnet-synth wrote there
    before; data it did not write is never deleted) or ``resume`` (same config required; complete frames
    are kept, the others are written) is set.

    With ``workers > 1`` the frames are rendered by a process pool (forkserver or spawn start method), so
    a script that calls this must guard its entry point with ``if __name__ == "__main__":``.

    Args:
        cfg: a :class:`SynthConfig`, or a mapping / DictConfig shaped like ``conf/synth.yaml``.

    Returns:
        The dataset root.

    Raises:
        DatasetExistsError: the output folder may not be used as configured (the message says why and what
            to pass).
        ValueError: an invalid config, or a split with frames but no models.
    """
    cfg = SynthConfig.from_mapping(cfg)
    root = Path(cfg.root)
    library = library_for(cfg)
    output = output_for(cfg, library)
    for split, n in (("train", cfg.train_frames), ("test", cfg.test_frames)):
        if n and not library.split(split):
            raise ValueError(f"{n} {split} frames requested but there are no {split} models "
                             f"(models.{split}_per_category = 0 and no models.{split}_dir)")
    cfg.camera.camera()  # validates the intrinsics before anything is touched
    _prepare_root(root, cfg, output)
    root.mkdir(parents=True, exist_ok=True)
    write_dataset_card(root, _card(cfg, output, None))  # marks the folder as ours, incomplete
    output.write_models(root)

    tasks = frame_tasks(cfg)
    workers = min(cfg.workers or available_cores(), len(tasks))
    summaries: list[FrameSummary] = []
    bar = tqdm(total=len(tasks), desc=GENERATOR, unit="frame", file=sys.stderr, dynamic_ncols=True,
               disable=None if cfg.progress is None else not cfg.progress)

    def on_frame(summary: FrameSummary) -> None:
        summaries.append(summary)
        output.record(summary)
        bar.update()

    try:
        with interrupt_on([signal.SIGTERM]):  # SIGTERM takes Ctrl-C's path: the pool's exit terminates it
            _write_frames(cfg, library, tasks, workers, on_frame)
            output.finish(root, summaries)
    except KeyboardInterrupt as interrupt:  # the workers are stopped (the pool terminated and joined) by now
        _remove_temp_files(root, output)  # of frames a worker was writing when it was stopped
        raise GenerationStopped(getattr(interrupt, "signum", signal.SIGINT), root, len(summaries),
                                len(tasks)) from None
    finally:
        bar.close()
    write_dataset_card(root, _card(cfg, output, summaries))
    skipped = sum(s.skipped for s in summaries)
    log.info("%s: %d frames (%d kept from before) in %s", GENERATOR, len(summaries), skipped, root)
    return root

