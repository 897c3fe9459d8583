"""Tests of the k-means anchors: recovery of known clusters, determinism, order, fitness, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fsnet.models.components.anchors import anchor_fitness, kmeans_anchors, wh_iou

CLUSTERS = np.array([[12.0, 10.0], [40.0, 70.0], [150.0, 110.0]])


def _clustered_wh(seed: int, per_cluster: int = 200, sigma: float = 0.05) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    wh = np.concatenate([c * np.exp(rng.normal(0, sigma, (per_cluster, 2))) for c in CLUSTERS])
    return torch.as_tensor(rng.permutation(wh))


def test_wh_iou_hand_values():
    iou = wh_iou(torch.tensor([[10.0, 10.0], [20.0, 5.0]]), torch.tensor([[10.0, 10.0], [5.0, 20.0]]))
    torch.testing.assert_close(iou, torch.tensor([[1.0, 50 / 150], [50 / 150, 25 / 175]]))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_recovers_known_clusters(seed):
    anchors = kmeans_anchors(_clustered_wh(seed), 3, seed=seed)
    assert anchors.dtype == torch.float32 and anchors.shape == (3, 2)
    np.testing.assert_allclose(anchors.numpy(), CLUSTERS, rtol=0.03)


def test_deterministic_for_a_seed_and_sorted_by_area():
    rng = np.random.default_rng(5)
    wh = torch.as_tensor(rng.uniform(5, 300, (400, 2)))
    a, b = kmeans_anchors(wh, 9, seed=7), kmeans_anchors(wh, 9, seed=7)
    assert torch.equal(a, b)
    area = a.prod(dim=1)
    assert (area[1:] >= area[:-1]).all()
    assert len({tuple(x) for x in a.tolist()}) == 9  # no duplicated anchor


def test_result_is_a_lloyd_fixed_point():
    rng = np.random.default_rng(6)
    wh = torch.as_tensor(rng.uniform(5, 300, (300, 2)))
    anchors = kmeans_anchors(wh, 5, iters=1000).double()
    assign = wh_iou(wh, anchors).argmax(dim=1)
    for j in range(5):
        torch.testing.assert_close(anchors[j], wh[assign == j].median(dim=0).values, rtol=1e-6, atol=0)


def test_fitness_better_than_random_anchors():
    rng = np.random.default_rng(8)
    wh = torch.as_tensor(np.concatenate([_clustered_wh(8, 100, 0.3).numpy(), rng.uniform(5, 300, (200, 2))]))
    fit = anchor_fitness(wh, kmeans_anchors(wh, 6))
    for s in range(10):
        random_anchors = np.random.default_rng(100 + s).uniform(5, 300, (6, 2))
        assert fit >= anchor_fitness(wh, random_anchors)
    assert anchor_fitness(wh[:6], wh[:6]) == pytest.approx(1.0)
    assert anchor_fitness([[10.0, 10.0]], [[20.0, 20.0]]) == pytest.approx(0.25)


def test_duplicated_boxes_and_empty_clusters_do_not_fail():
    wh = torch.tensor([[10.0, 10.0]] * 5 + [[50.0, 20.0]] * 3 + [[30.0, 90.0]])
    anchors = kmeans_anchors(wh, 3)
    torch.testing.assert_close(anchors, torch.tensor([[10.0, 10.0], [50.0, 20.0], [30.0, 90.0]]))
    assert kmeans_anchors(wh, 4).shape == (4, 2)


def test_errors():
    with pytest.raises(ValueError, match=r"expected shape \(N, 2\)"):
        kmeans_anchors(torch.ones(10, 3), 2)
    with pytest.raises(ValueError, match="> 0"):
        kmeans_anchors(torch.tensor([[1.0, 2.0], [0.0, 3.0]]), 1)
    with pytest.raises(ValueError, match="> 0"):
        kmeans_anchors(torch.tensor([[1.0, 2.0], [float("nan"), 3.0]]), 1)
    with pytest.raises(ValueError, match="fewer than k = 5"):
        kmeans_anchors(torch.ones(4, 2), 5)
    with pytest.raises(ValueError, match="k must be a positive integer"):
        kmeans_anchors(torch.ones(4, 2), 0)
    with pytest.raises(ValueError, match="iters must be a positive integer"):
        kmeans_anchors(torch.ones(4, 2), 1, iters=0)
    with pytest.raises(ValueError, match=r"anchors: expected shape \(N, 2\)"):
        anchor_fitness(torch.ones(4, 2), torch.ones(3))
    with pytest.raises(ValueError, match="at least one box"):
        anchor_fitness(torch.ones(0, 2), torch.ones(3, 2))
