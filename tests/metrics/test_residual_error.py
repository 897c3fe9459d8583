"""ResidualError: translation and size errors in centimetres, per class and over the classes present."""

from __future__ import annotations

import pytest
import torch

from fsnet.metrics.residual_error import ResidualError


def test_errors_are_centimetres_averaged_per_class_then_over_the_classes_present():
    metric = ResidualError(["a", "b", "c"])
    T = torch.zeros(3, 3)
    size = torch.full((3, 3), 0.1)
    metric.update(T + torch.tensor([[0.03, 0.04, 0.0]]), T, size, size, torch.tensor([0, 0, 1]))
    metric.update(torch.tensor([[0.0, 0.0, 0.1]]), torch.zeros(1, 3), torch.tensor([[0.12, 0.1, 0.1]]),
                  torch.full((1, 3), 0.1), torch.tensor([1]))
    out = metric.compute()
    assert out["translation_error_cm"]["a"] == pytest.approx(5.0)
    assert out["translation_error_cm"]["b"] == pytest.approx((5.0 + 10.0) / 2)
    assert out["translation_error_cm"]["c"] is None
    assert out["translation_error_cm"]["mean"] == pytest.approx((5.0 + 7.5) / 2)
    assert out["size_error_cm"]["a"] == pytest.approx(0.0) and out["size_error_cm"]["b"] == pytest.approx(1.0)
    metric.reset()
    assert metric.compute()["size_error_cm"] == {"a": None, "b": None, "c": None, "mean": None}
