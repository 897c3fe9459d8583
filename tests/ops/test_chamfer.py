"""Chamfer distance against a brute-force double loop and hand-computed values."""

from __future__ import annotations

import pytest
import torch

from fsnet.ops.chamfer import chamfer_distance, nearest_neighbors


def brute_force(x, y, wx=None, wy=None, reduction="mean"):
    out = []
    for b in range(x.shape[0]):
        total = 0.0
        for src, dst, ws, wd in ((x[b], y[b], wx, wy), (y[b], x[b], wy, wx)):
            ws_b = torch.ones(len(src)) if ws is None else ws[b].double()
            wd_b = torch.ones(len(dst)) if wd is None else wd[b].double()
            term, wsum = 0.0, 0.0
            for i in range(len(src)):
                if ws_b[i] <= 0:
                    continue
                best = min(
                    (float(((src[i] - dst[j]) ** 2).sum()) for j in range(len(dst)) if wd_b[j] > 0),
                    default=None,
                )
                wsum += float(ws_b[i])
                if best is not None:
                    term += float(ws_b[i]) * best
            total += term / wsum if reduction == "mean" and wsum > 0 else term
        out.append(total)
    return torch.tensor(out, dtype=torch.float64)


@pytest.mark.parametrize("reduction", ["mean", "sum"])
def test_matches_brute_force(reduction):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 7, 3, generator=g, dtype=torch.float64)
    y = torch.randn(3, 5, 3, generator=g, dtype=torch.float64)
    got = chamfer_distance(x, y, reduction=reduction)
    assert torch.allclose(got, brute_force(x, y, reduction=reduction), atol=1e-12)


@pytest.mark.parametrize("reduction", ["mean", "sum"])
def test_weights_and_masks_match_brute_force(reduction):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, 9, 3, generator=g, dtype=torch.float64)
    y = torch.randn(2, 6, 3, generator=g, dtype=torch.float64)
    wx = torch.rand(2, 9, generator=g, dtype=torch.float64) * (torch.rand(2, 9, generator=g) > 0.3)
    wy = torch.rand(2, 6, generator=g) > 0.4
    wy[:, 0] = True
    got = chamfer_distance(x, y, wx, wy, reduction=reduction)
    assert torch.allclose(got, brute_force(x, y, wx, wy, reduction), atol=1e-12)


def test_hand_computed_1d():
    x = torch.tensor([[[0.0]]])
    y = torch.tensor([[[1.0], [3.0]]])
    # x->y: 1; y->x: 1 + 9.
    assert chamfer_distance(x, y, reduction="sum").item() == pytest.approx(11.0)
    assert chamfer_distance(x, y, reduction="mean").item() == pytest.approx(1.0 + 10.0 / 2)
    assert chamfer_distance(y, y).item() == 0.0


def test_masked_points_are_ignored():
    g = torch.Generator().manual_seed(2)
    x, y = torch.randn(1, 6, 3, generator=g), torch.randn(1, 4, 3, generator=g)
    far = torch.full((1, 3, 3), 100.0)
    base = chamfer_distance(x, y)
    padded = chamfer_distance(
        torch.cat([x, far], 1), y, x_weights=torch.cat([torch.ones(1, 6), torch.zeros(1, 3)], 1)
    )
    assert torch.allclose(base, padded)


def test_empty_set_gives_zero_term_without_nan():
    x = torch.randn(2, 5, 3, requires_grad=True)
    y = torch.randn(2, 4, 3)
    wy = torch.ones(2, 4, dtype=torch.bool)
    wy[1] = False
    d = chamfer_distance(x, y, y_weights=wy)
    assert torch.isfinite(d).all() and d[1].item() == 0.0
    d.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad[1].abs().sum() == 0


def test_nearest_neighbors_respects_validity():
    x = torch.zeros(1, 1, 3)
    y = torch.tensor([[[0.1, 0, 0], [1.0, 0, 0]]])
    assert nearest_neighbors(x, y).item() == 0
    assert nearest_neighbors(x, y, torch.tensor([[False, True]])).item() == 1


def test_gradcheck():
    g = torch.Generator().manual_seed(3)
    x = torch.randn(2, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.randn(2, 4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.rand(2, 5, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a, b: chamfer_distance(a, b, x_weights=w), (x, y))


def test_gradient_is_exact_difference():
    x = torch.tensor([[[0.0, 0.0, 0.0]]], requires_grad=True)
    y = torch.tensor([[[1.0, 2.0, 0.0]]])
    chamfer_distance(x, y, reduction="sum").backward()
    # Both directed terms pair the same two points: d/dx 2 |x - y|^2 = 4 (x - y).
    assert torch.allclose(x.grad, torch.tensor([[[-4.0, -8.0, 0.0]]]))


def test_errors():
    with pytest.raises(ValueError, match="expected a float tensor"):
        chamfer_distance(torch.zeros(2, 3), torch.zeros(2, 3, 3))
    with pytest.raises(ValueError, match="matching batch"):
        chamfer_distance(torch.zeros(2, 3, 3), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="reduction"):
        chamfer_distance(torch.zeros(1, 3, 3), torch.zeros(1, 3, 3), reduction="max")
    with pytest.raises(ValueError, match="x_weights: expected shape"):
        chamfer_distance(torch.zeros(1, 3, 3), torch.zeros(1, 3, 3), x_weights=torch.ones(1, 4))
    with pytest.raises(ValueError, match="non-negative"):
        chamfer_distance(torch.zeros(1, 3, 3), torch.zeros(1, 3, 3), y_weights=-torch.ones(1, 3))
