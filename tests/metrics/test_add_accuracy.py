"""AddAccuracy against a brute-force reference, bop_toolkit's add / adi formulas near the threshold, the YCB-Video
toolbox's VOCap for the AUC, missing estimates, and a two-process gloo run."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from scipy import spatial

from fsnet.geometry.rotation import axis_angle_to_matrix, random_rotation
from fsnet.metrics.add_accuracy import AddAccuracy, add_tables, format_add_table


# ---------------------------------------------------------------- transcriptions of the published formulas
def bop_add(R_est, t_est, R_gt, t_gt, pts):
    """bop_toolkit pose_error.add."""
    pts_est = pts @ R_est.T + t_est
    pts_gt = pts @ R_gt.T + t_gt
    return np.linalg.norm(pts_est - pts_gt, axis=1).mean()


def bop_adi(R_est, t_est, R_gt, t_gt, pts):
    """bop_toolkit pose_error.adi (nearest neighbour by a k-d tree)."""
    pts_est = pts @ R_est.T + t_est
    pts_gt = pts @ R_gt.T + t_gt
    nn_dists, _ = spatial.cKDTree(pts_est).query(pts_gt, k=1)
    return nn_dists.mean()


def voc_ap(rec, prec):
    """The YCB-Video toolbox's VOCap (as DenseFusion / PVN3D ship it)."""
    idx = np.where(rec != np.inf)
    if len(idx[0]) == 0:
        return 0
    rec, prec = rec[idx], prec[idx]
    mrec = np.array([0.0] + list(rec) + [0.1])
    mpre = np.array([0.0] + list(prec) + [prec[-1]])
    for i in range(1, prec.shape[0]):
        mpre[i] = max(mpre[i], mpre[i - 1])
    i = np.where(mrec[1:] != mrec[0:-1])[0] + 1
    return np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) * 10


def cal_auc(add_dis, max_dis=0.1):
    D = np.array(add_dis, dtype=np.float64)
    D[np.where(D > max_dis)] = np.inf
    D = np.sort(D)
    n = len(add_dis)
    acc = np.cumsum(np.ones((1, n)), dtype=np.float32) / n
    return voc_ap(D, acc)


# ---------------------------------------------------------------------------------------------- helpers
def models(seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(scale=0.03, size=(m, 3)) * np.array(s) for m, s in ((300, (1, 1, 2)), (150, (2, 1, 1)))]


def random_poses(n, seed, noise_deg=8.0, noise_m=0.01):
    g = torch.Generator().manual_seed(seed)
    R_gt = random_rotation(n, generator=g, dtype=torch.float64)
    t_gt = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([0, 0, 0.8], dtype=torch.float64)
    axis = torch.randn(n, 3, generator=g, dtype=torch.float64)
    angle = torch.rand(n, generator=g, dtype=torch.float64) * math.radians(noise_deg)
    R_pred = axis_angle_to_matrix(axis / axis.norm(dim=1, keepdim=True), angle) @ R_gt
    t_pred = t_gt + torch.randn(n, 3, generator=g, dtype=torch.float64) * noise_m
    return R_pred, t_pred, R_gt, t_gt


def test_accuracy_and_auc_equal_a_brute_force_reference():
    pts = models()
    diam = [0.2, 0.15]
    metric = AddAccuracy(pts, diam, [False, True], names=["obj_000001", "obj_000010"], thresholds=(0.1, 0.05))
    n = 60
    cls = torch.tensor([k % 2 for k in range(n)])
    R_pred, t_pred, R_gt, t_gt = random_poses(n, seed=1)
    found = torch.ones(n, dtype=torch.bool)
    found[[3, 10]] = False
    for lo in range(0, n, 7):  # batches of unequal sizes
        sl = slice(lo, lo + 7)
        metric.update(cls[sl], R_pred[sl], t_pred[sl], R_gt[sl], t_gt[sl], found[sl])
    result = metric.compute()
    errors = {0: [], 1: []}
    for k in range(n):
        c = int(cls[k])
        args = (R_pred[k].numpy(), t_pred[k].numpy(), R_gt[k].numpy(), t_gt[k].numpy(), pts[c])
        errors[c].append((bop_adi if c == 1 else bop_add)(*args) if found[k] else np.inf)
    for c in (0, 1):
        e = np.array(errors[c])
        for j, frac in enumerate((0.1, 0.05)):
            assert result["accuracy"][c, j].item() == pytest.approx(np.mean(e < frac * diam[c]), abs=1e-12)
        assert result["auc"][c].item() == pytest.approx(cal_auc(e), abs=1e-6)
        assert 0 < result["accuracy"][c, 0] < 1  # the case is not trivial
    assert result["mean_accuracy"][0].item() == pytest.approx(result["accuracy"][:, 0].mean().item())
    assert result["count"].tolist() == [30, 30]
    doc = add_tables(result, metric.names)
    assert set(doc["add_s"]) == {"obj_000001", "obj_000010", "mean"} and doc["threshold"] == 0.1
    assert doc["add_s_by_threshold"]["0.05"]["obj_000001"] == pytest.approx(result["accuracy"][0, 1].item())
    assert "obj_000010" in format_add_table(doc)


@pytest.mark.parametrize("symmetric", [False, True])
def test_the_threshold_is_strict_on_errors_just_around_it(symmetric):
    # a lattice 5 cm apart: a shift below 2.5 cm finds its own vertex nearest, so ADD-S equals the shift too
    pts = np.stack(np.meshgrid(*[np.arange(-2, 3) * 0.05] * 3), axis=-1).reshape(-1, 3)
    diameter = 0.2
    limit = 0.1 * diameter
    R = torch.eye(3, dtype=torch.float64)
    t = torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64)
    # a pure shift by s along x gives ADD = s; check the premise with the bop_toolkit formulas, then the metric
    cases = []
    for s in (limit * (1 - 1e-9), limit, limit * (1 + 1e-9)):
        t_pred = t + torch.tensor([s, 0, 0], dtype=torch.float64)
        ref = (bop_adi if symmetric else bop_add)(R.numpy(), t_pred.numpy(), R.numpy(), t.numpy(), pts)
        cases.append((t_pred, ref))
    metric = AddAccuracy([pts], [diameter], [symmetric])
    for t_pred, ref in cases:
        metric.reset()
        metric.update(torch.tensor([0]), R[None], t_pred[None], R[None], t[None])
        assert metric.compute()["accuracy"].item() == float(ref < limit)
        error = metric.errors(torch.tensor([0]), R[None], t_pred[None], R[None], t[None])
        assert metric.correct(torch.tensor([0]), error).tolist() == [[ref < limit]]  # the rule the accuracy counts
    assert [ref < limit for _, ref in cases][0] and not [ref < limit for _, ref in cases][2]
    assert metric.correct(torch.tensor([0]), torch.tensor([math.nan], dtype=torch.float64)).tolist() == [[False]]


def test_ads_s_forgives_the_symmetry_and_add_does_not():
    # a box of vertices is unchanged by a half turn about z
    pts = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.02, 0.02) for z in (-0.01, 0.01)])
    half = torch.tensor([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]], dtype=torch.float64)
    R, t = torch.eye(3, dtype=torch.float64)[None], torch.tensor([[0, 0, 0.5]], dtype=torch.float64)
    metric = AddAccuracy([pts, pts], [0.075, 0.075], [False, True])
    metric.update(torch.tensor([0, 1]), torch.stack([half, half]), t.expand(2, 3), R.expand(2, 3, 3), t.expand(2, 3))
    assert metric.compute()["accuracy"].reshape(-1).tolist() == [0.0, 1.0]


def test_missing_degenerate_and_absent_classes():
    pts = models()
    metric = AddAccuracy(pts, [0.2, 0.15], [False, False])
    R_pred, t_pred, R_gt, t_gt = random_poses(3, seed=2, noise_deg=0.0, noise_m=0.0)
    t_pred = t_pred.clone()
    t_pred[1] = math.nan
    metric.update(torch.tensor([0, 0, 0]), R_pred, t_pred, R_gt, t_gt, torch.tensor([True, True, False]))
    result = metric.compute()
    assert result["accuracy"][0].item() == pytest.approx(1 / 3)  # (C, T) = (2, 1) squeezed to (2,)
    assert math.isnan(result["accuracy"][1].item()) and result["count"].tolist() == [3, 0]
    assert result["mean_accuracy"].item() == pytest.approx(1 / 3)  # the class without targets is left out
    third = pytest.approx(1 / 3)
    assert add_tables(result, ["a", "b"])["add_s"] == {"a": third, "b": None, "mean": third}
    assert result["auc"][0].item() == pytest.approx(cal_auc([0.0, np.inf, np.inf]), abs=1e-6)
    with pytest.raises(ValueError, match="class_index"):
        metric.update(torch.tensor([2]), R_pred[:1], t_pred[:1], R_gt[:1], t_gt[:1])
    with pytest.raises(ValueError, match="one model, diameter"):
        AddAccuracy(pts, [0.2], [False, False])


def _worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    metric = AddAccuracy(models(), [0.2, 0.15], [False, True])
    R_pred, t_pred, R_gt, t_gt = random_poses(40, seed=3)
    cls = torch.arange(40) % 2
    sl = slice(rank, None, world)
    metric.update(cls[sl], R_pred[sl], t_pred[sl], R_gt[sl], t_gt[sl])
    result = metric.compute()
    np.save(os.path.join(out_dir, f"acc_{rank}.npy"), result["accuracy"].numpy())
    np.save(os.path.join(out_dir, f"auc_{rank}.npy"), result["auc"].numpy())
    dist.destroy_process_group()


@pytest.mark.slow
def test_two_process_gloo_equals_single_process(tmp_path):
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    metric = AddAccuracy(models(), [0.2, 0.15], [False, True])
    R_pred, t_pred, R_gt, t_gt = random_poses(40, seed=3)
    metric.update(torch.arange(40) % 2, R_pred, t_pred, R_gt, t_gt)
    single = metric.compute()
    for rank in (0, 1):
        np.testing.assert_allclose(np.load(tmp_path / f"acc_{rank}.npy"), single["accuracy"].numpy(), atol=1e-12)
        np.testing.assert_allclose(np.load(tmp_path / f"auc_{rank}.npy"), single["auc"].numpy(), atol=1e-12)
