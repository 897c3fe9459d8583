"""Plausible random NOCS-format results (ground truth plus noisy detections) for tests and benchmarks."""

from __future__ import annotations

import numpy as np

from fsnet.constants import CATEGORIES, CATEGORY_ID, MEAN_SIZES_M


def _random_rotation(rng: np.random.Generator, upright: bool) -> np.ndarray:
    """Uniform rotation, or mostly upright (yaw plus a few degrees of tilt) like objects on a table."""
    if upright:
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        return _perturb(r, rng, np.deg2rad(5.0))
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _perturb(r: np.ndarray, rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.normal(scale=sigma_rad)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return (np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k) @ r


def _pose(r: np.ndarray, t: np.ndarray, size: np.ndarray, scaled: bool) -> tuple[np.ndarray, np.ndarray]:
    """(RT 4x4, scales 3) in one of the two NOCS conventions: sR with model extents, or R with metres."""
    rt = np.eye(4)
    if scaled:
        s = np.linalg.norm(size)
        rt[:3, :3], scales = s * r, size / s
    else:
        rt[:3, :3], scales = r, size
    rt[:3, 3] = t
    return rt, scales


def random_nocs_results(n_images: int, seed: int = 0, objects: tuple[int, int] = (5, 6),
                        rot_noise_deg: float = 8.0, shift_noise_cm: float = 1.5,
                        miss_rate: float = 0.1, false_positive_rate: float = 0.3) -> list[dict]:
    """Per-image dicts with the keys of NOCS result pickles (``gt_*`` and ``pred_*``), numpy arrays.

    Objects are 5-6 per image by default, with category mean sizes varied by +-20 %; predictions are noisy
    copies of the ground truth (a few are missed, a few mislabelled) plus random false positives.
    """
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(n_images):
        n = int(rng.integers(objects[0], objects[1] + 1))
        gt_cls = rng.integers(1, len(CATEGORIES) + 1, size=n)
        scaled = bool(rng.integers(2))
        gt_rt, gt_scales, pr_rt, pr_scales, pr_cls, pr_scores = [], [], [], [], [], []
        for c in gt_cls:
            size = np.array(MEAN_SIZES_M[CATEGORIES[c - 1]]) * rng.uniform(0.8, 1.2, size=3)
            r = _random_rotation(rng, upright=rng.random() < 0.8)
            t = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 1.2])
            rt, sc = _pose(r, t, size, scaled)
            gt_rt.append(rt)
            gt_scales.append(sc)
            if rng.random() < miss_rate:
                continue
            pr = _perturb(r, rng, np.deg2rad(rot_noise_deg))
            pt = t + rng.normal(scale=shift_noise_cm / 100, size=3)
            psize = size * (1 + rng.normal(scale=0.08, size=3)).clip(0.5, 1.5)
            rt, sc = _pose(pr, pt, psize, scaled)
            pr_rt.append(rt)
            pr_scales.append(sc)
            pr_cls.append(c if rng.random() > 0.05 else int(rng.integers(1, len(CATEGORIES) + 1)))
            pr_scores.append(rng.uniform(0.3, 1.0))
        while rng.random() < false_positive_rate:
            c = int(rng.integers(1, len(CATEGORIES) + 1))
            size = np.array(MEAN_SIZES_M[CATEGORIES[c - 1]])
            t = rng.uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 1.2])
            rt, sc = _pose(_random_rotation(rng, upright=True), t, size, scaled)
            pr_rt.append(rt)
            pr_scales.append(sc)
            pr_cls.append(c)
            pr_scores.append(rng.uniform(0.0, 0.7))
        handle = np.where(gt_cls == CATEGORY_ID["mug"], rng.integers(0, 2, size=n), 1)
        images.append({
            "gt_class_ids": gt_cls.astype(np.int64),
            "gt_RTs": np.array(gt_rt).reshape(-1, 4, 4),
            "gt_scales": np.array(gt_scales).reshape(-1, 3),
            "gt_handle_visibility": handle.astype(np.int64),
            "pred_class_ids": np.array(pr_cls, dtype=np.int64),
            "pred_RTs": np.array(pr_rt).reshape(-1, 4, 4),
            "pred_scales": np.array(pr_scales).reshape(-1, 3),
            "pred_scores": np.array(pr_scores, dtype=np.float64),
        })
    return images


def split_result(image: dict) -> tuple[dict, dict]:
    """A NOCS result dict as the ``(preds, targets)`` dicts that ``NocsPoseMAP.update`` takes."""
    preds = {k: image[f"pred_{k}"] for k in ("class_ids", "RTs", "scales", "scores")}
    targets = {k: image[f"gt_{k}"] for k in ("class_ids", "RTs", "scales", "handle_visibility")}
    return preds, targets
