"""ReconstructionError: per-class mean of the reconstruction's Chamfer distance, in 10^-3 m^2."""

from __future__ import annotations

import torch

from fsnet.metrics.reconstruction import ReconstructionError


def test_per_class_means_in_the_papers_unit():
    target = torch.zeros(3, 4, 3)
    recon = torch.zeros(3, 4, 3)
    recon[0, :, 0] = 0.01  # 1 cm off: squared distance 1e-4 m^2 in both directions
    recon[1, :, 0] = 0.02
    mask = torch.ones(3, 4, dtype=torch.bool)
    metric = ReconstructionError(["bottle", "bowl", "camera"])
    metric.update(recon, target, mask, torch.tensor([0, 0, 2]))
    out = metric.compute()
    # bottle: mean of 2e-4 and 8e-4 m^2 -> 0.5 x 10^-3; camera: exact reconstruction
    assert abs(out["bottle"] - 0.5) < 1e-6 and out["camera"] == 0.0 and out["bowl"] is None
    assert abs(out["mean"] - 0.25) < 1e-6


def test_only_object_points_count_and_empty_objects_are_skipped():
    target = torch.zeros(2, 4, 3)
    recon = torch.zeros(2, 4, 3)
    recon[0, 3] = 5.0  # a background point: ignored
    mask = torch.tensor([[True, True, True, False], [False] * 4])
    metric = ReconstructionError(["a"])
    metric.update(recon, target, mask, torch.tensor([0, 0]))
    assert metric.compute()["a"] == 0.0 and int(metric.count[0]) == 1
