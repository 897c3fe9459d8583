"""A tiny BOP-layout dataset written by hand, file by file, in the real conventions (not with fsnet's writer):
two objects (1, a box; 10, a box marked 2-fold symmetric about z, like LINEMOD's eggbox), an 80x60 camera,
``train`` (three scenes) and ``test`` (two) splits.

Conventions followed exactly (``docs/data_formats.md``): JSON keys are ids as strings; ``scene_gt`` and
``scene_gt_info`` hold one list entry per instance, aligned by index; rotations row-major, translations and
models in millimetres; boxes ``[x, y, w, h]`` with ``w = x_max - x_min``; masks
``mask_visib/IIIIII_GGGGGG.png`` 255 inside; depth uint16 x ``depth_scale`` = mm; object 1's PLY is
binary_little_endian, object 10's ASCII.

A plain module that test files import (``tests/conftest.py`` puts ``tests/`` on the path).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np

H, W = 60, 80
FX = FY = 100.0
CX, CY = 40.0, 30.0
DEPTH_SCALE = 0.5  # PNG units are half millimetres: the reader must multiply
TABLE_MM = 900.0
SIZES_MM = {1: (60.0, 40.0, 50.0), 10: (40.0, 40.0, 30.0)}
HALF_TURN_Z = np.array([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]])
# split -> scene id -> image id -> list of (obj_id, rotation, t in mm)
SCENES = {
    "train": {1: {0: [(1, np.eye(3), (-80.0, -40.0, 500.0)), (10, np.eye(3), (60.0, 30.0, 550.0))],
                  1: [(1, HALF_TURN_Z, (-60.0, 20.0, 520.0))]},
              2: {0: [(10, HALF_TURN_Z, (0.0, 0.0, 480.0))]},
              3: {0: [(1, np.eye(3), (-40.0, 0.0, 470.0)), (10, HALF_TURN_Z, (60.0, 0.0, 500.0))],
                  1: [(1, HALF_TURN_Z, (40.0, -20.0, 510.0)), (10, np.eye(3), (-70.0, 20.0, 540.0))]}},
    "test": {1: {0: [(1, np.eye(3), (-50.0, 10.0, 500.0)), (10, np.eye(3), (70.0, -20.0, 530.0))],
                 3: [(10, HALF_TURN_Z, (20.0, 20.0, 510.0))]},
             2: {5: [(1, HALF_TURN_Z, (30.0, -30.0, 490.0))]}},
}


def box_mesh(size) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) corners of a centred box (mm) and its (12, 3) triangles."""
    sx, sy, sz = (0.5 * s for s in size)
    v = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)], dtype=np.float64)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    return v, f


def ply_binary(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    header = ("ply\nformat binary_little_endian 1.0\ncomment TextureFile none.png\n"
              f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    body = b"".join(struct.pack("<6f3B", *v, *(v / np.linalg.norm(v)), 200, 100, 50) for v in vertices)
    body += b"".join(struct.pack("<B3i", 3, *f) for f in faces)
    return header + body


def ply_ascii(vertices: np.ndarray, faces: np.ndarray) -> str:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property double x",
             "property double y", "property double z", f"element face {len(faces)}",
             "property list uchar int vertex_index", "end_header"]
    lines += [" ".join(repr(float(c)) for c in v) for v in vertices]
    lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    return "\n".join(lines) + "\n"


def silhouette(obj_id: int, R: np.ndarray, t) -> tuple[np.ndarray, float]:
    """(H, W) bool: the bounding rectangle of the projected model corners; and the depth (mm) of the face
    nearest to the camera (every test pose keeps the box axis-aligned)."""
    corners, _ = box_mesh(SIZES_MM[obj_id])
    cam = corners @ R.T + np.asarray(t)
    u = FX * cam[:, 0] / cam[:, 2] + CX
    v = FY * cam[:, 1] / cam[:, 2] + CY
    mask = np.zeros((H, W), dtype=bool)
    x1, x2 = int(np.clip(np.floor(u.min()), 0, W)), int(np.clip(np.ceil(u.max()), 0, W))
    y1, y2 = int(np.clip(np.floor(v.min()), 0, H)), int(np.clip(np.ceil(v.max()), 0, H))
    mask[y1:y2, x1:x2] = True
    return mask, float(cam[:, 2].min())


def bbox_xywh(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))


def build_tiny_bop(root: Path) -> dict:
    """Write the dataset under ``root``; returns ``{"images": {(split, scene, im): {"depth_mm", "masks",
    "gts"}}}`` with the arrays as written (depth in mm)."""
    root = Path(root)
    write_json(root / "camera.json", {"cx": CX, "cy": CY, "depth_scale": DEPTH_SCALE, "fx": FX, "fy": FY,
                                      "height": H, "width": W})
    info = {}
    for obj_id, size in SIZES_MM.items():
        v, f = box_mesh(size)
        path = root / "models" / f"obj_{obj_id:06d}.ply"
        path.parent.mkdir(parents=True, exist_ok=True)
        if obj_id == 1:
            path.write_bytes(ply_binary(v, f))
        else:
            path.write_text(ply_ascii(v, f))
        entry = {"diameter": float(np.linalg.norm(size))}
        for axis, lo, s in zip("xyz", v.min(axis=0), size, strict=True):
            entry[f"min_{axis}"], entry[f"size_{axis}"] = float(lo), float(s)
        if obj_id == 10:
            T = np.eye(4)
            T[:3, :3] = HALF_TURN_Z
            entry["symmetries_discrete"] = [T.reshape(-1).tolist()]
        info[str(obj_id)] = entry
    write_json(root / "models" / "models_info.json", info)
    written: dict = {"images": {}}
    targets = []
    rng = np.random.default_rng(0)
    for split, scenes in SCENES.items():
        for scene_id, images in scenes.items():
            scene = root / split / f"{scene_id:06d}"
            cams, gts, infos = {}, {}, {}
            for im_id, objects in images.items():
                depth = np.full((H, W), TABLE_MM)
                owner = np.full((H, W), -1)
                near = np.full((H, W), np.inf)
                sils = []
                for k, (obj_id, R, t) in enumerate(objects):
                    sil, z = silhouette(obj_id, R, t)
                    sils.append(sil)
                    closer = sil & (z < near)
                    near[closer], owner[closer], depth[closer] = z, k, z
                depth[0, 0] = 0  # a hole
                rgb = rng.integers(0, 255, size=(H, W, 3), dtype=np.uint8)
                name = f"{im_id:06d}"
                for kind in ("rgb", "depth", "mask", "mask_visib"):
                    (scene / kind).mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(scene / "rgb" / f"{name}.png"), rgb[..., ::-1])
                cv2.imwrite(str(scene / "depth" / f"{name}.png"), np.round(depth / DEPTH_SCALE).astype(np.uint16))
                masks = []
                cams[str(im_id)] = {"cam_K": [FX, 0.0, CX, 0.0, FY, CY, 0.0, 0.0, 1.0], "depth_scale": DEPTH_SCALE}
                gts[str(im_id)], infos[str(im_id)] = [], []
                for k, (obj_id, R, t) in enumerate(objects):
                    visible = owner == k
                    masks.append(visible)
                    cv2.imwrite(str(scene / "mask_visib" / f"{name}_{k:06d}.png"), visible.astype(np.uint8) * 255)
                    cv2.imwrite(str(scene / "mask" / f"{name}_{k:06d}.png"), sils[k].astype(np.uint8) * 255)
                    gts[str(im_id)].append({"cam_R_m2c": np.asarray(R, float).reshape(-1).tolist(),
                                            "cam_t_m2c": [float(c) for c in t], "obj_id": obj_id})
                    n_all, n_vis = int(sils[k].sum()), int(visible.sum())
                    infos[str(im_id)].append({
                        "bbox_obj": bbox_xywh(sils[k]), "bbox_visib": bbox_xywh(visible),
                        "px_count_all": n_all, "px_count_valid": int((sils[k] & (depth > 0)).sum()),
                        "px_count_visib": n_vis, "visib_fract": n_vis / n_all if n_all else 0.0})
                    if split == "test":
                        targets.append({"im_id": im_id, "inst_count": 1, "obj_id": obj_id, "scene_id": scene_id})
                written["images"][(split, scene_id, im_id)] = {"depth_mm": depth, "masks": masks,
                                                                "gts": objects}
            write_json(scene / "scene_camera.json", cams)
            write_json(scene / "scene_gt.json", gts)
            write_json(scene / "scene_gt_info.json", infos)
    write_json(root / "test_targets_bop19.json", targets)
    return written
