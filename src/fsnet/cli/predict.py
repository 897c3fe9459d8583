"""``fsnet-predict``: 6D poses and sizes of the objects of new RGB-D frames, from a detector and an FS-Net
checkpoint.

Examples::

    fsnet-predict --pose pose.ckpt --detector detector.ckpt frame_color.png frame_depth.png --camera nocs_real \\
        --out predictions/
    fsnet-predict --pose pose.ckpt --detector detector.ckpt frames/ --intrinsics 591.0 590.2 322.5 244.1 --out p/

The inputs are a colour image and its registered depth image, or a folder of ``*_color.png`` /
``*_depth.png`` pairs. Depth: 16-bit PNG in millimetres (``--depth-scale`` for other units), or a float32
``.npy`` / TIFF in metres. Writes ``poses.json`` (per frame, per object: class, score, 2D box, R, t, size,
4x4 pose, and the stage timings) and ``<frame>_poses.png`` overlays. Problems with the inputs stop the command
with ``fsnet-predict: error: <file>: <problem>`` (exit status 2); a frame without detections gets an entry
with no objects.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from fsnet.constants import NOCS_REAL_INTRINSICS  # noqa: E402

CAMERAS: dict[str, dict[str, float]] = {"nocs_real": NOCS_REAL_INTRINSICS}
"""Named cameras of ``--camera``."""
COLOR_SUFFIX, DEPTH_SUFFIX = "_color.png", "_depth.png"
POSES_FORMAT, POSES_VERSION = "fsnet-poses", 1


class InputError(ValueError):
    """A problem with an input file (the message starts with the file)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fsnet-predict", description="Object poses of RGB-D frames.")
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="COLOR DEPTH (two images) or one folder of *_color.png / *_depth.png pairs")
    parser.add_argument("--pose", required=True, type=Path, help="the FS-Net checkpoint")
    parser.add_argument("--detector", type=Path, help="the detector checkpoint (finds the objects)")
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--camera", choices=sorted(CAMERAS), help="a known camera's intrinsics")
    camera.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"),
                        help="pinhole intrinsics in pixels")
    parser.add_argument("--depth-scale", type=float, default=None,
                        help="metres per depth unit (default: 0.001 for 16-bit depth, 1 for float depth)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (poses.json, overlays)")
    parser.add_argument("--device", default="cpu", help="where the networks run (cpu, cuda)")
    parser.add_argument("--precision", default="float32",
                        help="the networks' number format: float32 or bfloat16 (faster on CPUs with "
                             "AVX512-BF16; fsnet.inference.precision)")
    parser.add_argument("--object-models", type=Path, metavar="BOP_ROOT",
                        help="a BOP folder whose models/ holds the objects: what --test-time icp_iterations=N "
                             "refines the poses against (instance-level checkpoints)")
    parser.add_argument("--test-time", nargs="+", default=[], metavar="NAME=VALUE",
                        help="replace the pose checkpoint's test-time choices (the names of "
                             "fsnet.inference.checkpoint.TEST_TIME_CHOICES, as fsnet-eval test_time.*), "
                             "e.g. rotation_green_weight=0.75, or a set of them from conf/test_time "
                             "(linemod_icp; later items win)")
    return parser


def parse_test_time(items: Sequence[str]) -> dict[str, Any]:
    """``NAME=VALUE`` items of ``--test-time`` as a mapping (names checked by the checkpoint's reader)."""
    from fsnet.inference.checkpoint import parse_test_time_choices

    try:
        return parse_test_time_choices(items, "--test-time")
    except ValueError as err:
        raise InputError(str(err)) from None


def frame_pairs(inputs: Sequence[str]) -> list[tuple[str, Path, Path]]:
    """``(name, colour path, depth path)`` of every frame of the inputs (two files, or one folder)."""
    paths = [Path(p) for p in inputs]
    if len(paths) == 1 and paths[0].is_dir():
        folder = paths[0]
        colors = sorted(folder.glob(f"*{COLOR_SUFFIX}"))
        if not colors:
            raise InputError(f"{folder}: no *{COLOR_SUFFIX} / *{DEPTH_SUFFIX} pairs in this folder")
        pairs = []
        for color in colors:
            name = color.name[: -len(COLOR_SUFFIX)]
            depth = color.with_name(name + DEPTH_SUFFIX)
            if not depth.is_file():
                raise InputError(f"{color}: no matching depth image {depth.name}")
            pairs.append((name, color, depth))
        return pairs
    if len(paths) != 2:
        raise InputError(f"{' '.join(inputs)}: expected COLOR DEPTH (two images) or one folder")
    for path in paths:
        if not path.is_file():
            raise InputError(f"{path}: no such file")
    name = paths[0].stem[: -len("_color")] if paths[0].stem.endswith("_color") else paths[0].stem
    return [(name, paths[0], paths[1])]


def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file."""
    from fsnet.formats.images import decode_color, load_png

    try:
        return load_png(path, decode_color)
    except (ValueError, FileNotFoundError) as err:
        raise InputError(str(err) if str(path) in str(err) else f"{path}: {err}") from None


def read_depth(path: Path) -> np.ndarray:
    """(H, W) depth of a 16-bit image (units of ``--depth-scale``) or a float32 ``.npy`` / TIFF (metres)."""
    from fsnet.formats.images import read_png

    try:
        depth = np.load(path, allow_pickle=False) if path.suffix.lower() == ".npy" else read_png(path)
    except (ValueError, OSError) as err:
        raise InputError(str(err) if str(path) in str(err) else f"{path}: not a readable depth image ({err})") from None
    if depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32, np.float64):
        raise InputError(f"{path}: depth image of the wrong type: {depth.dtype} with shape {depth.shape}; expected "
                         f"one channel of uint16 (millimetres) or float32 (metres)")
    return depth


def resolve_camera(args: argparse.Namespace, recorded: Any) -> Any:
    """The camera of ``--camera`` / ``--intrinsics``, else the one the pose checkpoint records."""
    from fsnet.geometry.camera import Camera

    if args.camera:
        return Camera.from_mapping(CAMERAS[args.camera])
    if args.intrinsics:
        try:
            return Camera(*args.intrinsics)
        except ValueError as err:
            raise InputError(f"--intrinsics: {err}") from None
    if recorded is None:
        raise InputError("--intrinsics: missing; give --camera nocs_real or --intrinsics FX FY CX CY (the pose "
                         "checkpoint records no camera)")
    return recorded


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return predict(args)
    except (ValueError, FileNotFoundError) as err:  # bad input, checkpoint or estimator settings; a missing model
        print(f"fsnet-predict: error: {err}", file=sys.stderr)
        return 2


def predict(args: argparse.Namespace) -> int:
    from fsnet.formats.images import encode_png
    from fsnet.inference.pose_estimator import PoseEstimator, check_frame
    from fsnet.utils.allocator import retain_freed_memory
    from fsnet.utils.atomic import atomic_write_bytes, atomic_write_json
    from fsnet.visualization.pose_drawing import draw_frame_poses

    pairs = frame_pairs(args.inputs)
    if args.detector is None:
        raise InputError("--detector: missing; fsnet-predict finds the objects with the detector checkpoint")
    if args.depth_scale is not None and not args.depth_scale > 0:
        raise InputError(f"--depth-scale: expected metres per depth unit > 0, got {args.depth_scale}")
    test_time = parse_test_time(args.test_time)
    retain_freed_memory()  # as fsnet-train: large tensors stop page-faulting (fsnet.utils.allocator)
    estimator = PoseEstimator.from_checkpoints(args.pose, args.detector, device=args.device, test_time=test_time,
                                               object_models=args.object_models, precision=args.precision)
    camera = resolve_camera(args, estimator.camera)
    K = camera.matrix().numpy()
    frames = []
    for index, (name, color_path, depth_path) in enumerate(pairs):
        color, depth = read_color(color_path), read_depth(depth_path)
        try:
            check_frame(color, depth)
        except ValueError as err:
            raise InputError(f"{depth_path}: {err}") from None
        poses = estimator.estimate(color, depth, camera, depth_scale=args.depth_scale, frame_index=index)
        overlay = draw_frame_poses(color, K, [(o.R, o.t, o.size, f"{o.category} {o.score:.2f}")
                                              for o in poses.objects])
        overlay_path = atomic_write_bytes(args.out / f"{name}_poses.png",
                                          encode_png(np.ascontiguousarray(overlay[..., ::-1])))
        frames.append({"name": name, "color": str(color_path), "depth": str(depth_path),
                       "overlay": overlay_path.name, **poses.to_json()})
        print(f"{name}: {len(poses.objects)} object(s), {poses.timings['total']:.0f} ms", file=sys.stderr)
    document = {"format": POSES_FORMAT, "version": POSES_VERSION, "pose_checkpoint": str(args.pose),
                "detector_checkpoint": str(args.detector), "camera": camera.to_dict(), "frames": frames}
    path = atomic_write_json(args.out / "poses.json", document)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
