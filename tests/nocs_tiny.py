"""A tiny NOCS-REAL-style dataset (2 train frames, 1 test frame, 64x48 pixels) written with the fsnet writer.

A plain module (not conftest) that test files of any folder import (``tests/conftest.py`` puts ``tests/`` on
the path); its fixtures are in ``tests/conftest.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from fsnet.constants import CATEGORY_ID, MASK_BACKGROUND
from fsnet.formats.nocs import frame_name, frame_prefix, models_dir, pose_matrices, write_frame, write_split_list

H, W = 48, 64
# split -> (model name, category, bounding-box extents before normalisation to diagonal 1)
MODELS = {
    "train": [("bottle_a_norm", "bottle", (0.3, 0.9, 0.3)), ("mug_b_norm", "mug", (0.8, 0.5, 0.6))],
    "test": [("can_c_norm", "can", (0.4, 0.9, 0.45)), ("laptop_d_norm", "laptop", (1.0, 0.6, 0.9))],
}
FRAMES = {"train": [(1, 0), (2, 0)], "test": [(1, 0)]}  # (scene, index)


def model_extents(split: str) -> dict[str, np.ndarray]:
    """Normalised extents (diagonal 1) of the tiny models of a split."""
    return {name: np.asarray(ext) / np.linalg.norm(ext) for name, _, ext in MODELS[split]}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def make_frame(split: str, k: int, rng: np.random.Generator) -> dict:
    """Arrays of one frame: two visible instances (ids 1, 2) and one listed in meta but hidden (id 3)."""
    (name_a, cat_a, _), (name_b, cat_b, _) = MODELS[split]
    mask = np.full((H, W), MASK_BACKGROUND, dtype=np.uint8)
    boxes = np.array([[5 + k, 4, 20 + k, 30], [22, 35 + k, 41, 60]])  # [y1, x1, y2, x2], exclusive ends
    for iid, (y1, x1, y2, x2) in zip((1, 2), boxes, strict=True):
        mask[y1:y2, x1:x2] = iid
    depth = rng.integers(300, 3000, size=(H, W)).astype(np.uint16)
    depth[0, :5] = 0
    depth[1, 0] = 65535
    coord = rng.uniform(-0.5, 0.5, size=(H, W, 3)).astype(np.float32)
    coord[mask == MASK_BACKGROUND] = np.nan
    meta = [(1, CATEGORY_ID[cat_a], name_a), (2, CATEGORY_ID[cat_b], name_b), (3, CATEGORY_ID[cat_a], name_a)]
    scales = np.array([0.25, 0.18], dtype=np.float32)
    rotations = np.stack([random_rotation(rng), random_rotation(rng)]).astype(np.float32)
    translations = rng.uniform(-0.2, 0.2, size=(2, 3)).astype(np.float32) + np.float32([0, 0, 0.8])
    label = {
        "class_ids": np.array([CATEGORY_ID[cat_a], CATEGORY_ID[cat_b]]),
        "instance_ids": np.array([1, 2]),
        "bboxes": boxes,
        "scales": scales,
        "rotations": rotations,
        "translations": translations,
        "model_list": [name_a, name_b],
    }
    if split == "test":  # NOCS test labels carry the filled keys; real train labels lack them
        ext = model_extents(split)
        label["size"] = np.stack([ext[name_a], ext[name_b]]).astype(np.float32)
        label["poses"] = pose_matrices(scales, rotations, translations)
        label["handle_visibility"] = np.array([1, 1])
    color = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    return {"color": color, "depth": depth, "mask": mask, "coord": coord, "meta": meta, "label": label}


def build_tiny_nocs(root: Path, seed: int = 0) -> dict[str, dict]:
    """Write the tiny dataset under ``root``; returns ``{frame name: arrays}`` for comparisons."""
    rng = np.random.default_rng(seed)
    written: dict[str, dict] = {}
    for split, models in MODELS.items():
        model_dir = models_dir(root, split)
        model_dir.mkdir(parents=True, exist_ok=True)
        for name, _, ext in models:
            mesh = trimesh.creation.box(extents=np.asarray(ext) / np.linalg.norm(ext))
            mesh.apply_translation([0.01, -0.02, 0.0])  # extents must not depend on centring
            (model_dir / f"{name}.obj").write_text(mesh.export(file_type="obj"))
        names = []
        for k, (scene, index) in enumerate(FRAMES[split]):
            arrays = make_frame(split, k, rng)
            write_frame(frame_prefix(root, split, scene, index), arrays["color"], arrays["depth"],
                        arrays["mask"], arrays["coord"], arrays["meta"], arrays["label"])
            name = frame_name(split, scene, index)
            names.append(name)
            written[name] = arrays
        write_split_list(root, split, names)
    return written
