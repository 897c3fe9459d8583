"""End-to-end throughput of the synthetic dataset generator (``fsnet.synth.generate``).

Generates the same dataset (640x480 NOCS-REAL camera, 5 objects per scene, sensor effects on, NOCS maps) with
1 worker and with N workers (default 2) in the same run, timing everything a user waits for: model library,
scene sampling, rendering, labels, PNG/pickle writing and (for N > 1) starting the process pool. Checks that
both runs wrote byte-identical files. The CPU time per frame of the 1-worker run tells what idle cores
would give when the machine is shared (wall-clock figures then depend on the other load). ``--format bop``
times the BOP layout instead (the 13 LINEMOD-like objects; models, symmetries and silhouettes included).

    python experiments/bench_synth.py [--frames 48] [--workers 2] [--width 640 --height 480] [--format bop]

The last line printed is the figure: frames per second with N workers.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

from fsnet.synth.config import FORMATS, SynthConfig
from fsnet.synth.generate import available_cores, generate_dataset


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def run(cfg: SynthConfig) -> tuple[float, float]:
    """Wall seconds of one ``generate_dataset`` call, and the CPU seconds of this process during it."""
    start, cpu = time.perf_counter(), time.process_time()
    generate_dataset(cfg)
    return time.perf_counter() - start, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=48, help="train frames per run (default %(default)s)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--objects", type=int, default=5, help="annotated objects per scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--format", choices=FORMATS, default="nocs", help="layout written (default %(default)s)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_synth_") as tmp:
        base = SynthConfig(root=str(Path(tmp) / "w1"), format=args.format, train_frames=args.frames, test_frames=0,
                           frames_per_scene=8, seed=args.seed,
                           camera={"width": args.width, "height": args.height},
                           scene={"objects": (args.objects, args.objects)}, workers=1, progress=False)
        print(f"{args.format}: {args.frames} frames at {args.width}x{args.height}, {args.objects} objects + 0-3 "
              f"distractors per scene, sensor effects on; {available_cores()} cores available, load average "
              f"{os.getloadavg()[0]:.2f}")
        t1, cpu1 = run(base)
        tn, _ = run(dataclasses.replace(base, root=str(Path(tmp) / "wn"), workers=args.workers))
        same = _files(Path(tmp) / "w1") == _files(Path(tmp) / "wn")
        size_mb = sum(len(v) for v in _files(Path(tmp) / "w1").values()) / 1e6
    fps1, fpsn = args.frames / t1, args.frames / tn
    print(f"1 worker:  {t1:6.1f} s  {fps1:5.2f} frames/s  ({1000 * cpu1 / args.frames:.0f} ms CPU per frame: "
          f"{args.workers * args.frames / cpu1:.1f} frames/s on {args.workers} idle cores)")
    print(f"{args.workers} workers: {tn:6.1f} s  {fpsn:5.2f} frames/s  (speed-up {fpsn / fps1:.2f}x, "
          f"pool start included)")
    print(f"byte-identical outputs: {same}; {size_mb / args.frames:.2f} MB per frame")
    print(f"frames_per_s_{args.workers}_workers={fpsn:.2f}")


if __name__ == "__main__":
    main()
