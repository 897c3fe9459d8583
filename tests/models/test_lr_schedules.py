"""Warm-up + cosine learning-rate schedule."""

from __future__ import annotations

import pytest
import torch

from fsnet.models.lr_schedules import warmup_cosine


def lrs(total: int, **kwargs) -> list[float]:
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=0.1)
    sched = warmup_cosine(opt, total, **kwargs)
    out = []
    for _ in range(total):
        out.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return out


def test_warmup_rises_then_cosine_falls_to_the_final_factor():
    lr = lrs(100, warmup_fraction=0.1, final_factor=0.01)
    assert lr[0] == pytest.approx(0.1 / 11) and lr[:11] == sorted(lr[:11])
    assert max(lr) == pytest.approx(0.1) and lr.index(max(lr)) == 10
    assert lr[10:] == sorted(lr[10:], reverse=True)
    assert lr[55] == pytest.approx(0.1 * (0.01 + 0.99 * 0.5), rel=0.05)  # half-way down the cosine
    assert lr[-1] == pytest.approx(0.1 * 0.01, rel=0.1)


def test_any_step_count_works_and_bad_arguments_are_refused():
    assert lrs(1) == [pytest.approx(0.1)]
    with pytest.raises(ValueError, match="total_steps"):
        lrs(0)
    with pytest.raises(ValueError, match="warmup_fraction"):
        lrs(10, warmup_fraction=1.0)
