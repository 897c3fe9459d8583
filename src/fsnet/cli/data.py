"""``fsnet-data``: check and preview datasets in the NOCS folder layout.

Examples::

    fsnet-data check data/NOCS                   # every frame of train and test
    fsnet-data check data/lm                     # a BOP folder (LINEMOD): every split, scene and image
    fsnet-data check data/NOCS --split test
    fsnet-data check data/NOCS --geometry-frames 0   # depth vs labels on every frame (default: a sample)
    fsnet-data preview data/NOCS --split test --frames 0 1 2 --out previews/
    fsnet-data samples data/NOCS --out previews/ --n 6   # training point samples before/after deformation
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np
from tqdm import tqdm

from fsnet.cli.data_bop import run_bop_check
from fsnet.constants import CATEGORIES, MASK_BACKGROUND, NUM_CATEGORIES, category_name
from fsnet.formats.bop import is_bop_root
from fsnet.formats.dataset_card import DATASET_CARD
from fsnet.formats.images import decode_color, decode_depth, decode_mask, read_png
from fsnet.formats.nocs import (
    DEFAULT_BBOX_TOL_PX,
    DEFAULT_ROT_TOL,
    SPLITS,
    GeometryTolerances,
    IncompleteDatasetError,
    NocsFrame,
    NocsLayout,
    check_frame,
    geometry_problems,
)
from fsnet.utils.atomic import atomic_write_bytes


def _splits(choice: str) -> tuple[str, ...]:
    return SPLITS if choice == "all" else (choice,)


# --------------------------------------------------------------------------------------------- check


DEFAULT_GEOMETRY_FRAMES = 20
"""Frames per split whose labels ``fsnet-data check`` compares with the depth by default (a sample: reading
every depth and NOCS map of NOCS-REAL takes minutes)."""


def geometry_sample(n_frames: int, k: int) -> list[int]:
    """Indices of ``k`` frames spread evenly over ``n_frames`` (first and last included; all when ``k`` is 0
    or at least ``n_frames``), so that every part of a split is sampled and runs repeat."""
    if k <= 0 or k >= n_frames:
        return list(range(n_frames))
    return sorted(set(np.linspace(0, n_frames - 1, k).round().astype(int).tolist()))


def run_check(root: str | Path, splits: tuple[str, ...] = SPLITS, bbox_tol: int = DEFAULT_BBOX_TOL_PX,
              rot_tol: float = DEFAULT_ROT_TOL, progress: bool | None = None,
              out: TextIO | None = None, geometry_frames: int | None = DEFAULT_GEOMETRY_FRAMES,
              geometry_tol: GeometryTolerances | None = None) -> int:
    """Check a NOCS-layout folder and print one ``<file>: <what is wrong>`` line per problem and a summary.

    Args:
        root: dataset root (holding ``Real/`` and ``obj_models/``).
        splits: which splits to check.
        bbox_tol: pixels a label box may lie from its mask's extent.
        rot_tol: tolerance of the rotation checks.
        progress: show a tqdm bar on stderr (None: only on a terminal).
        out: where to print (default stdout).
        geometry_frames: frames per split (spread evenly) whose label poses are compared with the depth,
            the NOCS map and the model extents (:mod:`fsnet.formats.nocs.geometry_check`); 0 = every
            frame, None = no geometric check.
        geometry_tol: its tolerances (default :class:`GeometryTolerances`).

    Returns:
        1 when any problem was found, 0 otherwise.
    """
    out = out if out is not None else sys.stdout
    geometry_tol = geometry_tol if geometry_tol is not None else GeometryTolerances()
    problems = 0

    def emit(line: str) -> None:
        nonlocal problems
        problems += 1
        tqdm.write(line, file=out)

    summaries = []
    try:
        layout = NocsLayout(root, allow_incomplete=True)  # reported below, with the frames checked anyway
    except FileNotFoundError as err:
        emit(str(err))
        layout = None
    if layout is not None:
        intrinsics = None  # unknown: no geometric check
        try:
            layout.dataset_card()
        except ValueError as err:
            emit(str(err))
        else:
            try:
                layout.require_complete()
            except IncompleteDatasetError as err:
                emit(str(err))
            try:
                intrinsics = layout.intrinsics()
            except ValueError as err:
                emit(str(err))
        for split in splits:
            try:
                frames = layout.split_frames(split)
            except (FileNotFoundError, ValueError) as err:
                emit(str(err))
                continue
            where = layout.list_path(split) or layout.real_dir / split
            if not frames:
                emit(f"{where}: no frames for split {split!r}")
                continue
            seen: set[str] = set()
            counts = np.zeros(NUM_CATEGORIES, dtype=np.int64)
            with_coord = 0
            to_measure = set() if geometry_frames is None or intrinsics is None else \
                set(geometry_sample(len(frames), geometry_frames))
            measured = 0
            for index, frame in enumerate(tqdm(frames, desc=f"check {split}", unit="frame", file=sys.stderr,
                                               disable=None if progress is None else not progress, leave=False)):
                if frame.name in seen:
                    emit(f"{where}: frame {frame.name} listed twice")
                    continue
                seen.add(frame.name)
                result = check_frame(frame, bbox_tol=bbox_tol, rot_tol=rot_tol)
                for line in result.problems:
                    emit(line)
                if index in to_measure and not result.problems:  # a broken frame has nothing to measure
                    for line in geometry_problems(frame, intrinsics, geometry_tol):
                        emit(line)
                    measured += 1
                counts += result.class_counts
                with_coord += result.has_coord
            per_class = ", ".join(f"{name} {n}" for name, n in zip(CATEGORIES, counts.tolist(), strict=True))
            summaries.append(f"  {split}: {len(seen)} frames ({with_coord} with a NOCS map), "
                             f"{int(counts.sum())} labelled instances: {per_class}")
            if to_measure:
                summaries.append(f"  {split}: label poses compared with the depth on {measured} frames")
    print(f"checked {root} ({', '.join(splits)})", file=out)
    for line in summaries:
        print(line, file=out)
    print(f"{problems} problem{'s' if problems != 1 else ''}" if problems else "no problems", file=out)
    return 1 if problems else 0


# --------------------------------------------------------------------------------------------- preview


def _panel_text(panel: np.ndarray, text: str) -> np.ndarray:
    h = panel.shape[0]
    scale = max(0.3, h / 480.0)
    cv2.putText(panel, text, (4, int(18 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, (255, 255, 255),
                1, cv2.LINE_AA)
    return panel


def _blank(hw: tuple[int, int], text: str) -> np.ndarray:
    return _panel_text(np.full((*hw, 3), 64, dtype=np.uint8), text)


def _instance_palette() -> np.ndarray:
    """(256, 3) uint8 BGR: well separated hues per instance id (golden-ratio steps), background black."""
    hue = (np.arange(256) * 0.618033988749895 % 1.0 * 180).astype(np.uint8)
    hsv = np.stack([hue, np.full(256, 220, np.uint8), np.full(256, 255, np.uint8)], axis=1)[:, None]
    palette = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[:, 0]
    palette[MASK_BACKGROUND] = 0
    return palette


def depth_colormap(depth_mm: np.ndarray) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W, 3) uint8 BGR (turbo between the 2nd and 98th percentile; 0 mm black)."""
    valid = depth_mm > 0
    out = np.zeros((*depth_mm.shape, 3), dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth_mm[valid], [2, 98])
        scaled = np.clip((depth_mm.astype(np.float32) - lo) / max(hi - lo, 1.0), 0, 1)
        colored = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        out[valid] = colored[valid]
    return out


def _coord_panel(raw: np.ndarray) -> np.ndarray:
    """The NOCS map as stored (already BGR colours); refuses anything but 8-bit colour."""
    if raw.ndim != 3 or raw.shape[2] not in (3, 4) or raw.dtype != np.uint8:
        raise ValueError("not an 8-bit colour NOCS map")
    return np.ascontiguousarray(raw[..., :3])


def render_preview(frame: NocsFrame) -> np.ndarray:
    """Colour (with label boxes), depth (colormapped), mask (a colour per instance) and NOCS map side by side.

    Returns:
        (H, 4 W, 3) uint8 BGR; missing or unreadable files show as a grey panel saying so.
    """
    raws: dict[str, np.ndarray | str] = {}
    for kind in ("color", "depth", "mask", "coord"):
        try:
            raws[kind] = read_png(frame.path(kind))
        except FileNotFoundError:
            raws[kind] = "missing"
        except ValueError:
            raws[kind] = "unreadable"
    shapes = [r.shape[:2] for r in raws.values() if isinstance(r, np.ndarray)]
    if not shapes:
        raise FileNotFoundError(f"{frame.prefix}: no image of the frame could be read")
    hw = shapes[0]

    def panel(kind: str, make) -> np.ndarray:
        raw = raws[kind]
        if isinstance(raw, str):
            return _blank(hw, f"{kind} {raw}")
        try:
            image = make(raw)
        except ValueError:
            return _blank(hw, f"{kind} bad format")
        if image.shape[:2] != hw:
            image = cv2.resize(image, (hw[1], hw[0]), interpolation=cv2.INTER_NEAREST)
            _panel_text(image, f"{kind} resized")
        return image

    color = panel("color", lambda raw: np.ascontiguousarray(decode_color(raw)[..., ::-1]))
    if not isinstance(raws["color"], str):
        try:
            label = frame.load_label(complete=False)
        except Exception:  # the preview still helps when the label is broken; `check` says why
            label = None
        if label is not None:
            for (y1, x1, y2, x2), cid in zip(np.asarray(label["bboxes"]).astype(int),
                                              np.asarray(label["class_ids"]).astype(int), strict=True):
                cv2.rectangle(color, (x1, y1), (x2 - 1, y2 - 1), (0, 255, 0), 1)
                cv2.putText(color, category_name(cid), (x1 + 2, max(y1 + 10, 10)), cv2.FONT_HERSHEY_SIMPLEX,
                            0.35, (0, 255, 0), 1, cv2.LINE_AA)
    depth = panel("depth", lambda raw: depth_colormap(decode_depth(raw)))
    palette = _instance_palette()
    mask = panel("mask", lambda raw: palette[decode_mask(raw)])
    coord = panel("coord", _coord_panel)
    return np.concatenate([color, depth, mask, coord], axis=1)


def run_preview(root: str | Path, split: str, frame_indices: list[int], out_dir: str | Path) -> list[Path]:
    """Write one preview PNG per frame index (into ``split_frames(split)``) to ``out_dir``.

    Returns:
        The written paths, named after the frames (``test_scene_1_0000.png``).
    """
    layout = NocsLayout(root)
    frames = layout.split_frames(split)
    bad = [i for i in frame_indices if not -len(frames) <= i < len(frames)]
    if bad:
        raise ValueError(f"frame index(es) {bad} out of range: split {split!r} has {len(frames)} frames")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for i in frame_indices:
        frame = frames[i]
        ok, buf = cv2.imencode(".png", render_preview(frame))
        if not ok:  # pragma: no cover - an 8-bit BGR image always encodes
            raise RuntimeError("cv2 could not encode the preview")
        path = out_dir / f"{frame.name.replace('/', '_')}.png"
        atomic_write_bytes(path, buf.tobytes())
        written.append(path)
    return written


# --------------------------------------------------------------------------------------------- samples


def render_samples(batch: dict, deformed: dict, path: Path) -> Path:
    """Draw each sample before and after the box-cage deformation and save a PNG (matplotlib, Agg).

    Points are shown object-centred (``P - T``, camera axes), orange for object and grey for background;
    the target box in green with the object's x (red), y (green) and z (blue) axes; in the deformed panel
    the deformed box in yellow over the original one.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fsnet.geometry.boxes import box_corners, box_edges

    n = batch["points"].shape[0]
    fig = plt.figure(figsize=(8, 3.6 * n))
    edges = box_edges().tolist()

    def box(ax, R, size, color, style="-"):
        corners = box_corners(size) @ R.T
        for a, b in edges:
            ax.plot(*corners[[a, b]].T.numpy(), color=color, linestyle=style, linewidth=1.2)

    for i in range(n):
        for j, (b, title) in enumerate(((batch, "sample"), (deformed, "deformed"))):
            ax = fig.add_subplot(n, 2, 2 * i + j + 1, projection="3d")
            pts = (b["points"][i] - b["T"][i]).numpy()
            obj = b["labels"][i].numpy() == 1
            ax.scatter(*pts[~obj].T, s=1, c="0.6", depthshade=False)
            ax.scatter(*pts[obj].T, s=2, c="tab:orange", depthshade=False)
            R, size = b["R"][i], b["size"][i]
            if j == 1:
                box(ax, batch["R"][i], batch["size"][i], "tab:green", "--")
            box(ax, R, size, "gold" if j == 1 else "tab:green")
            for axis, color in zip(range(3), ("red", "green", "blue"), strict=True):
                tip = (R[:, axis] * 0.6 * size.max()).numpy()
                ax.plot([0, tip[0]], [0, tip[1]], [0, tip[2]], color=color, linewidth=2)
            extent = float(max(size.max(), 1e-3))
            for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
                setter(-extent, extent)
            ax.view_init(elev=-70, azim=-90)  # camera frame: y down, look along +z
            ax.set_box_aspect((1, 1, 1))
            ax.set_proj_type("ortho")
            cat = CATEGORIES[int(b["category"][i])]
            sx, sy, sz = (1000 * b["size"][i]).tolist()
            ax.set_title(f"{b['frame'][i]} #{int(b['instance_id'][i])} {cat} {title}\n"
                         f"size {sx:.0f} x {sy:.0f} x {sz:.0f} mm, {int(b['num_object_points'][i])} obj pts",
                         fontsize=7)
            ax.tick_params(labelsize=5)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_samples(root: str | Path, out_dir: str | Path, n: int = 6, seed: int = 0) -> Path:
    """Save ``OUT/samples.png``: ``n`` training point samples before and after a box-cage deformation.

    The samples use the training settings of :class:`fsnet.data.nocs_datamodule.NocsDataModule` (jittered
    boxes, cut, sampling); the deformation is drawn with ``seed`` and every other augmentation is off so the
    picture shows the deformation alone.
    """
    import torch

    from fsnet.data.components.augment import AugmentConfig, augment_batch
    from fsnet.data.components.nocs_objects import NocsObjectDataset, collate_samples
    from fsnet.data.nocs_datamodule import NocsDataModule

    if n < 1:
        raise ValueError(f"--n: expected >= 1, got {n}")
    torch.manual_seed(seed)
    dm = NocsDataModule(root, num_workers=0)  # for its training settings; every training frame is drawn from
    ds = NocsObjectDataset(dm.layout, "train", points=dm.train_cfg, train=True, intrinsics=dm.intrinsics)
    if len(ds) == 0:
        raise ValueError(f"{root}: the training split has no objects")
    order = torch.randperm(len(ds)).tolist()
    samples = []
    for i in order:
        sample = ds[i]
        if sample is not None:
            samples.append(sample)
        if len(samples) == n:
            break
    if not samples:
        raise ValueError(f"{root}: every training sample was dropped (too few object points)")
    batch = collate_samples(samples, ds.cfg.n_points)
    cfg = AugmentConfig(rotate=False, shift=False, noise=False)
    deformed = augment_batch(batch, cfg, torch.Generator().manual_seed(seed))
    return render_samples(batch, deformed, Path(out_dir) / "samples.png")


# --------------------------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    """The ``fsnet-data`` argument parser."""
    parser = argparse.ArgumentParser(prog="fsnet-data", description="Check and preview NOCS-layout datasets "
                                     "(NOCS-REAL and the synthetic data fsnet generates).")
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check", help="verify every frame of a NOCS-layout folder",
                           description="Verify files, image sizes and dtypes, masks against meta, labels "
                           "against masks, that the models exist and (--geometry, on a sample of frames) that "
                           "the label poses put the depth where the NOCS map and the model extents say. "
                           "Prints one '<file>: <problem>' line per problem and a summary; exits 1 on "
                           f"problems. Also reads {DATASET_CARD} if present (intrinsics; a generation that "
                           "did not finish is a problem). A BOP folder gets the BOP checks.")
    check.add_argument("root", type=Path, help="dataset root (holding Real/ and obj_models/, or a BOP folder: "
                       "models/, camera.json and split folders)")
    check.add_argument("--split", default="all", help=f"{', '.join(SPLITS)} or all (a BOP folder: any split "
                       "folder, e.g. train_pbr)")
    check.add_argument("--bbox-tol", type=int, default=None,
                       help=f"pixels a label box may differ from its mask's extent (default {DEFAULT_BBOX_TOL_PX}; "
                       "BOP 1)")
    check.add_argument("--rot-tol", type=float, default=DEFAULT_ROT_TOL,
                       help="tolerance of |R^T R - I| and |det R - 1| (default %(default)s)")
    check.add_argument("--geometry", action=argparse.BooleanOptionalAction, default=True,
                       help="compare the label poses with the depth, the NOCS map and the model extents "
                       "(default: on, for --geometry-frames frames per split)")
    check.add_argument("--geometry-frames", type=int, default=DEFAULT_GEOMETRY_FRAMES, metavar="N",
                       help="frames per split, spread evenly, for --geometry; 0 = every frame "
                       "(default %(default)s)")
    check.add_argument("--no-progress", action="store_true", help="no progress bar")
    preview = sub.add_parser("preview", help="write colour | depth | mask | NOCS previews of some frames")
    preview.add_argument("root", type=Path, help="dataset root (holding Real/ and obj_models/)")
    preview.add_argument("--split", choices=SPLITS, default="test")
    preview.add_argument("--frames", type=int, nargs="+", default=[0],
                         help="frame indices in the split list (default: 0)")
    preview.add_argument("--out", type=Path, required=True, help="output folder")
    samples = sub.add_parser("samples", help="save a picture of training point samples before and after "
                             "the box-cage deformation",
                             description="Writes OUT/samples.png: N training samples (jittered box, cut, "
                             "sampled points; object orange, background grey; target box and axes) next to "
                             "the same samples deformed (deformed box yellow over the original).")
    samples.add_argument("root", type=Path, help="dataset root (holding Real/ and obj_models/)")
    samples.add_argument("--out", type=Path, required=True, help="output folder")
    samples.add_argument("--n", type=int, default=6, help="number of samples (default %(default)s)")
    samples.add_argument("--seed", type=int, default=0, help="random seed (default %(default)s)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``fsnet-data``; returns the exit code (2 on usage errors)."""
    args = build_parser().parse_args(argv)
    if args.command == "check":
        if (args.bbox_tol is not None and args.bbox_tol < 0) or args.rot_tol <= 0 or args.geometry_frames < 0:
            print("fsnet-data: error: --bbox-tol and --geometry-frames must be >= 0 and --rot-tol > 0",
                  file=sys.stderr)
            return 2
        progress = False if args.no_progress else None
        if is_bop_root(args.root):
            return run_bop_check(args.root, args.split, args.bbox_tol, args.rot_tol, progress)
        if args.split not in (*SPLITS, "all"):
            print(f"fsnet-data: error: --split: expected one of {(*SPLITS, 'all')}, got {args.split!r}",
                  file=sys.stderr)
            return 2
        bbox_tol = DEFAULT_BBOX_TOL_PX if args.bbox_tol is None else args.bbox_tol
        return run_check(args.root, _splits(args.split), bbox_tol, args.rot_tol, progress=progress,
                         geometry_frames=args.geometry_frames if args.geometry else None)
    try:
        if args.command == "samples":
            print(run_samples(args.root, args.out, args.n, args.seed))
            return 0
        for path in run_preview(args.root, args.split, args.frames, args.out):
            print(path)
    except (FileNotFoundError, ValueError) as err:
        print(f"fsnet-data: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
