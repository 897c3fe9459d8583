"""Throughput of the training DataLoader (per-object point samples with augmentation).

    .venv/bin/python experiments/bench_data.py                    # data/synthetic, or a temporary folder
    .venv/bin/python experiments/bench_data.py --root data/NOCS --workers 2 --seconds 20

Each training frame is listed ``--repeat`` times so that an epoch has enough batches to time the
steady state (repeats are separate items and are decoded again, as distinct frames would be). Prints a
profile of one sample's steps (single process), the samples/s with ``num_workers=0`` (the
baseline) and with ``--workers`` workers, their ratio, and the figure last. When ``--root`` does not exist
(the synthetic set is made by ``fsnet-synth``), a temporary NOCS-layout folder of ``--frames`` 640x480
frames with 5 objects each (domes on a noisy table plane, sensor-like noise and holes) is written first,
and the output says so.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fsnet.constants import CATEGORIES, CATEGORY_ID, MASK_BACKGROUND, MEAN_SIZES_M, NOCS_REAL_INTRINSICS
from fsnet.data.components.nocs_objects import NocsObjectDataset, collate_samples
from fsnet.data.nocs_datamodule import NocsDataModule
from fsnet.formats.nocs import SUBSET_DIR, frame_prefix, models_dir, write_frame, write_split_list
from fsnet.geometry.rotation import random_rotation

H, W = 480, 640


def _write_model(path: Path, extents: np.ndarray) -> None:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * extents / 2
    path.write_text("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in corners) + "f 1 2 3\n")


def build_bench_folder(root: Path, n_frames: int, seed: int = 0) -> Path:
    """A NOCS-layout folder of ``n_frames`` train frames (and 2 test frames), 5 objects per frame."""
    rng = np.random.default_rng(seed)
    fx, fy, cx, cy = (NOCS_REAL_INTRINSICS[k] for k in ("fx", "fy", "cx", "cy"))
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    for split in ("train", "test"):
        model_dir = models_dir(root, split)
        model_dir.mkdir(parents=True, exist_ok=True)
        names = []
        for k in range(n_frames if split == "train" else 2):
            # A table plane tilted towards the camera, 0.9-1.3 m away.
            depth = 1.1 + 0.0006 * (rows - H / 2) * -1 + rng.normal(0, 0.002, (H, W))
            mask = np.full((H, W), MASK_BACKGROUND, np.uint8)
            meta, label = [], {k2: [] for k2 in ("class_ids", "instance_ids", "bboxes", "scales", "rotations",
                                                  "translations", "size", "model_list")}
            for j in range(5):
                name = CATEGORIES[int(rng.integers(len(CATEGORIES)))]
                extents = np.asarray(MEAN_SIZES_M[name]) * rng.uniform(0.8, 1.2, 3)
                scale = float(np.linalg.norm(extents))
                model = f"{name}_{split}_{k}_{j}"
                _write_model(model_dir / f"{model}.obj", extents / scale)
                u = (j + 0.5) * W / 5 + rng.uniform(-15, 15)
                v = H / 2 + rng.uniform(-60, 60)
                z = rng.uniform(0.7, 1.2)
                T = np.array([(u - cx) / fx * z, (v - cy) / fy * z, z])
                radius = 0.4 * scale  # the silhouette of a box is smaller than its bounding sphere
                rpx = radius / z * fx
                d2 = ((cols - u) ** 2 + (rows - v) ** 2) / rpx**2
                inside = d2 < 1
                dome = z - radius * np.sqrt(np.clip(1 - d2, 0, 1)) * 0.8
                on = inside & (dome < depth)
                depth[on] = dome[on]
                mask[on] = j
                label["class_ids"].append(CATEGORY_ID[name])
                label["instance_ids"].append(j)
                label["scales"].append(scale)
                g = torch.Generator().manual_seed(int(rng.integers(2**31)))
                label["rotations"].append(random_rotation(1, g, dtype=torch.float64)[0].numpy())
                label["translations"].append(T)
                label["size"].append(extents / scale)
                label["model_list"].append(model)
                meta.append((j, CATEGORY_ID[name], model))
            # Boxes from the final mask (neighbours may overlap); hidden instances stay in meta only.
            visible = [i for i, j in enumerate(label["instance_ids"]) if (mask == j).sum() >= 200]
            label = {key: [val[i] for i in visible] if key != "bboxes" else [] for key, val in label.items()}
            for j in label["instance_ids"]:
                rr, cc = np.nonzero(mask == j)
                label["bboxes"].append([rr.min(), cc.min(), rr.max() + 1, cc.max() + 1])
            depth_mm = np.clip(depth * 1000, 0, 65535).astype(np.uint16)
            depth_mm[rng.random((H, W)) < 0.02] = 0  # holes, as a structured-light sensor leaves them
            label = {key: (val if key == "model_list" else np.asarray(val)) for key, val in label.items()}
            color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            write_frame(frame_prefix(root, split, 1, k), color, depth_mm, mask, None, meta, label)
            names.append(f"{split}/scene_1/{k:04d}")
        write_split_list(root, split, names)
    return root


def throughput(dm: NocsDataModule, seconds: float) -> tuple[float, int]:
    """Samples/s of the train loader, timed from the first batch on (worker start-up excluded)."""
    loader = dm.train_dataloader()
    count, start, first = 0, None, True
    while True:
        for batch in loader:
            if first:
                start, first = time.perf_counter(), False
                continue
            count += batch["points"].shape[0]
            if time.perf_counter() - start >= seconds:
                return count / (time.perf_counter() - start), count


def profile(dm: NocsDataModule, n: int = 40) -> dict[str, float]:
    """Milliseconds per sample of each step, single process, no frame cache."""
    ds = dm.train_set
    frames = ds.frames
    steps = ("decode depth", "decode mask", "sample (crop, cut, targets)", "collate + augment")
    t = dict.fromkeys(steps, 0.0)
    samples = []
    cache, ds.cache_frames = ds.cache_frames, 0
    for i in range(n):
        f = int(ds.item_frames[i % len(ds)])
        t0 = time.perf_counter()
        frames[f].load_depth()
        t1 = time.perf_counter()
        frames[f].load_mask()
        t2 = time.perf_counter()
        samples.append(ds[i % len(ds)])
        t3 = time.perf_counter()
        t["decode depth"] += t1 - t0
        t["decode mask"] += t2 - t1
        t["sample (crop, cut, targets)"] += (t3 - t2) - (t2 - t0)  # __getitem__ decodes again: subtract
    ds.cache_frames = cache
    t0 = time.perf_counter()
    for k in range(0, n, 32):
        collate_samples(samples[k:k + 32], ds.cfg.n_points, dm.augment_cfg)
    t["collate + augment"] = time.perf_counter() - t0
    return {k: 1e3 * v / n for k, v in t.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=Path("data/synthetic"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=10.0, help="timed seconds per configuration")
    parser.add_argument("--frames", type=int, default=20, help="frames of the temporary folder")
    parser.add_argument("--repeat", type=int, default=10,
                        help="list each training frame this many times (an epoch of a few batches would "
                             "time the worker pipeline refilling at every epoch start, not its throughput)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    tmp = None
    root = args.root
    if not (root / SUBSET_DIR).is_dir():
        tmp = tempfile.TemporaryDirectory(prefix="fsnet_bench_data_")
        root = build_bench_folder(Path(tmp.name) / "NOCS", args.frames)
        print(f"{args.root} not found: built a temporary NOCS-layout folder of {args.frames} 640x480 frames "
              f"(5 objects each) at {root}")
    try:
        def module(workers: int) -> NocsDataModule:
            dm = NocsDataModule(root, batch_size=args.batch_size, num_workers=workers,
                                persistent_workers=True)
            dm.setup("fit")
            ds = dm.train_set
            dm.train_set = NocsObjectDataset(ds.layout, "train", ds.frames * args.repeat, ds.cfg, train=True)
            return dm

        dm0 = module(0)
        print(f"train objects: {len(dm0.train_set)} in {len(dm0.train_set.frames)} frames "
              f"(each listed {args.repeat} times); "
              f"{dm0.train_cfg.n_points} points, cut {dm0.train_cfg.cut}, augmentation on")
        print("profile, ms per sample (single process, no cache): " + ", ".join(
            f"{k} {v:.2f}" for k, v in profile(dm0).items()))
        base, n0 = throughput(dm0, args.seconds)
        print(f"num_workers=0: {base:.1f} samples/s ({n0} samples)")
        rate, n1 = throughput(module(args.workers), args.seconds)
        print(f"num_workers={args.workers}: {rate:.1f} samples/s ({n1} samples), "
              f"{rate / base:.2f}x the num_workers=0 baseline")
        print(f"train samples/s with {args.workers} workers: {rate:.1f}")
    finally:
        if tmp is not None:
            tmp.cleanup()
    return 0 if math.isfinite(rate) else 1


if __name__ == "__main__":
    sys.exit(main())
