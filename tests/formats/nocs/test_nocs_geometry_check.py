"""The geometric label check (fsnet.formats.nocs.geometry_check, ``fsnet-data check --geometry``) on a folder in
the NOCS-REAL conventions that this test renders and encodes itself, and on broken copies of it."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fsnet.cli.data import main
from fsnet.constants import CATEGORY_ID, MASK_BACKGROUND, NOCS_REAL_INTRINSICS
from fsnet.formats.dataset_card import write_dataset_card
from fsnet.formats.nocs import GeometryTolerances, NocsLayout, measure_frame

H, W = 480, 640  # NOCS-REAL's camera; the folder has no dataset card, so the reader assumes it
# model name -> (category, metric bounding-box extents in metres, as NOCS-REAL's <model>.txt holds them)
MODELS = {"can_red_norm": ("can", (0.068, 0.146, 0.072)), "laptop_grey_norm": ("laptop", (0.34, 0.21, 0.33)),
          "mug_white_norm": ("mug", (0.12, 0.09, 0.10))}
# split -> frames of (model, rotation about y in degrees, tilt about x in degrees, translation in metres)
SCENES = {
    "train": [[("can_red_norm", 30, 10, (-0.12, 0.02, 0.7)), ("laptop_grey_norm", -20, 25, (0.12, 0.05, 0.9))],
              [("mug_white_norm", 75, 15, (0.0, 0.03, 0.6)), ("can_red_norm", -50, 5, (0.15, 0.0, 0.8))]],
    "test": [[("laptop_grey_norm", 40, 30, (-0.05, 0.06, 1.0)), ("mug_white_norm", -100, 10, (0.18, 0.0, 0.7))]],
}


def _rotation(yaw_deg: float, tilt_deg: float) -> np.ndarray:
    a, b = np.deg2rad(yaw_deg), np.deg2rad(tilt_deg)
    yaw = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    tilt = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    flip = np.diag([1.0, -1.0, -1.0])  # camera y points down, z away: an upright object seen from the front
    return tilt @ flip @ yaw


def _render(objects, K: np.ndarray):
    """Ray-cast boxes (normalised models, pose s R p + T): (depth m, mask, model coordinates p), nearest wins."""
    rows, cols = np.mgrid[0:H, 0:W]
    rays = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    depth = np.full((H, W), np.inf)
    mask = np.full((H, W), MASK_BACKGROUND, np.uint8)
    coord = np.zeros((H, W, 3))
    for iid, (extent, s, R, T) in enumerate(objects, start=1):
        origin = -(T @ R) / s  # camera centre in the normalised model frame
        direction = rays @ R / s  # a ray's parameter is the camera depth z (rays have z = 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-extent / 2 - origin) / direction, (extent / 2 - origin) / direction
        near = np.minimum(t1, t2).max(-1)
        far = np.maximum(t1, t2).min(-1)
        hit = (near <= far) & (near > 0) & (near < depth)
        depth[hit], mask[hit] = near[hit], iid
        coord[hit] = origin + near[hit][:, None] * direction[hit]
    return depth, mask, coord


def write_nocs_real_like(root: Path, seed: int = 0) -> None:
    """A NOCS-REAL-style folder written without the fsnet writer: BGR NOCS map with z flipped, uint16 mm depth
    with sensor noise and missing pixels, label scale = norm of the metric extents in ``<model>.txt``."""
    rng = np.random.default_rng(seed)
    K = np.array([[NOCS_REAL_INTRINSICS["fx"], 0, NOCS_REAL_INTRINSICS["cx"]],
                  [0, NOCS_REAL_INTRINSICS["fy"], NOCS_REAL_INTRINSICS["cy"]], [0, 0, 1]])
    for split, frames in SCENES.items():
        models = root / "obj_models" / f"real_{split}"
        models.mkdir(parents=True)
        for name, (_, metric) in MODELS.items():
            extent = np.asarray(metric) / np.linalg.norm(metric)  # normalised: diagonal 1
            corners = np.array(np.meshgrid(*[[-e / 2, e / 2] for e in extent])).reshape(3, -1).T
            (models / f"{name}.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in corners))
            np.savetxt(models / f"{name}.txt", np.asarray(metric)[None])
        names = []
        for scene, frame in enumerate(frames, start=1):
            poses = []
            for name, yaw, tilt, T in frame:
                metric = np.asarray(MODELS[name][1])
                poses.append((metric / np.linalg.norm(metric), np.linalg.norm(metric), _rotation(yaw, tilt),
                              np.asarray(T, float)))
            depth, mask, coord = _render([(e, s, R, T) for e, s, R, T in poses], K)
            obj = mask != MASK_BACKGROUND
            depth = np.where(obj, depth, 0.0)
            noisy = depth + rng.normal(size=depth.shape) * (1.0 + 1.5 * depth ** 2) * 1e-3  # sigma(z) in mm
            depth_mm = np.where(obj & (rng.random(depth.shape) > 0.1), np.rint(noisy * 1000), 0)
            c = coord + 0.5
            c[..., 2] = 1 - c[..., 2]  # the NOCS convention: z flipped
            bgr = np.where(obj[..., None], np.rint(255 * np.clip(c, 0, 1)), 0)[..., ::-1]
            prefix = root / "Real" / split / f"scene_{scene}" / "0000"
            prefix.parent.mkdir(parents=True)
            cv2.imwrite(f"{prefix}_color.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
            cv2.imwrite(f"{prefix}_depth.png", depth_mm.astype(np.uint16))
            cv2.imwrite(f"{prefix}_mask.png", mask)
            cv2.imwrite(f"{prefix}_coord.png", np.ascontiguousarray(bgr).astype(np.uint8))
            ids = [1, 2]
            Path(f"{prefix}_meta.txt").write_text(
                "".join(f"{i} {CATEGORY_ID[MODELS[n][0]]} {n}\n" for i, (n, *_) in zip(ids, frame, strict=True)))
            boxes = []
            for i in ids:
                r, q = np.nonzero(mask == i)
                boxes.append([r.min(), q.min(), r.max() + 1, q.max() + 1])
            label = {  # train labels carry the base keys only (size comes from the .obj), test ones all
                "class_ids": np.array([CATEGORY_ID[MODELS[n][0]] for n, *_ in frame]),
                "instance_ids": np.array(ids), "bboxes": np.array(boxes),
                "scales": np.array([np.linalg.norm(np.loadtxt(models / f"{n}.txt")) for n, *_ in frame],
                                   np.float32),
                "rotations": np.stack([R for _, _, R, _ in poses]).astype(np.float32),
                "translations": np.stack([T for *_, T in poses]).astype(np.float32),
                "model_list": [n for n, *_ in frame]}
            if split == "test":
                label["size"] = np.stack([e for e, *_ in poses]).astype(np.float32)
                label["handle_visibility"] = np.ones(2, np.int64)
            Path(f"{prefix}_label.pkl").write_bytes(pickle.dumps(label, protocol=2))
            names.append(f"{split}/scene_{scene}/0000")
        (root / "Real" / f"{split}_list.txt").write_text("".join(f"{n}\n" for n in names))


@pytest.fixture(scope="module")
def nocs_real_like(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("nocs_real_like") / "NOCS"
    write_nocs_real_like(root)
    return root


@pytest.fixture
def broken(nocs_real_like, tmp_path) -> Path:
    root = tmp_path / "NOCS"
    shutil.copytree(nocs_real_like, root)
    return root


FRAME = "Real/train/scene_1/0000"


def _edit_label(root: Path, k: int, frame: str = FRAME, **edits) -> None:
    path = root / f"{frame}_label.pkl"
    label = pickle.loads(path.read_bytes())
    for key, edit in edits.items():
        label[key][k] = edit(label[key][k])
    path.write_bytes(pickle.dumps(label, protocol=2))


def _check(root: Path, capsys, *args: str) -> tuple[int, str]:
    code = main(["check", str(root), "--no-progress", *args])
    return code, capsys.readouterr().out


def test_a_consistent_nocs_real_folder_passes_with_margin(nocs_real_like, capsys):
    code, out = _check(nocs_real_like, capsys)
    assert code == 0, out
    assert "  train: label poses compared with the depth on 2 frames" in out
    tol = GeometryTolerances()
    layout = NocsLayout(nocs_real_like)
    measured = [m for split in ("train", "test") for f in layout.split_frames(split)
                for m in measure_frame(f, layout.intrinsics())]
    assert len(measured) == 6 and min(m.num_points for m in measured) > 500
    # Noise and 8-bit coordinates leave millimetres, far below the tolerance; the box holds nearly all points.
    assert max(m.median_distance_m for m in measured) < tol.distance_m / 4
    assert min(m.inside_fraction for m in measured) > 0.99


def _turn_90_about_x(R: np.ndarray) -> np.ndarray:
    return (R @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])).astype(np.float32)


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ({"translations": lambda t: t + np.float32([0.5, 0, 0])}, ["cm (median", "% of"]),
        ({"rotations": _turn_90_about_x}, ["cm (median"]),
        ({"scales": lambda s: s * 2}, ["cm (median"]),
        ({"scales": lambda s: s / 2}, ["cm (median", "% of"]),
    ],
    ids=["translation+0.5m", "rotation90", "scale*2", "scale/2"],
)
def test_a_wrong_pose_names_the_frame_and_instance(broken, capsys, edit, expected):
    _edit_label(broken, 1, **edit)  # the laptop, instance 2 of the first train frame
    code, out = _check(broken, capsys)
    assert code == 1
    lines = [line for line in out.splitlines() if line.startswith(str(broken))]
    assert lines and all(line.startswith(f"{broken / FRAME}_label.pkl: instance 2 (laptop): ") for line in lines)
    for what in expected:  # the NOCS-map distance always; the box test too where the points leave the box
        assert any(what in line for line in lines), out
    assert _check(broken, capsys, "--no-geometry")[0] == 0  # nothing else is wrong with the files


def test_bad_camera_entries_are_reported_and_an_incomplete_folder_is_still_measured(broken, capsys):
    write_dataset_card(broken, {"complete": False, "camera": {"fx": 591.0}})
    code, out = _check(broken, capsys)
    assert code == 1 and "'camera' must hold numbers fx, fy, cx, cy" in out and "label poses" not in out
    write_dataset_card(broken, {"complete": False})
    _edit_label(broken, 1, translations=lambda t: t + np.float32([0.5, 0, 0]))
    code, out = _check(broken, capsys, "--split", "train")
    assert '"complete": false' in out and f"{broken / FRAME}_label.pkl: instance 2 (laptop)" in out


def test_geometry_frames_samples_evenly_and_zero_means_all(broken, capsys):
    _edit_label(broken, 0, frame="Real/train/scene_2/0000", translations=lambda t: t + np.float32([0, 0, 0.5]))
    assert _check(broken, capsys, "--geometry-frames", "1", "--split", "train")[0] == 0  # frame 0 only
    code, out = _check(broken, capsys, "--geometry-frames", "0", "--split", "train")
    assert code == 1 and "train/scene_2/0000_label.pkl: instance 1 (mug)" in out
    assert _check(broken, capsys, "--geometry-frames", "-1")[0] == 2
