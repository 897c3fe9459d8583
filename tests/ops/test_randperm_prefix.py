"""fsnet.ops.randperm_prefix: the point sampler's draw equals torch.randperm's prefix, and leaves the generator
where randperm leaves it (so every sample and every later draw stays as before)."""

from __future__ import annotations

import importlib

import pytest
import torch

from fsnet.ops import native_kernel_error, randperm_prefix

module = importlib.import_module("fsnet.ops.randperm_prefix")  # the package attribute is the function


@pytest.mark.parametrize("m", [1, 2, 3, 7, 511, 512, 513, 14061])
def test_prefix_and_generator_state_equal_randperm(m):
    for n in sorted({0, 1, min(5, m), min(512, m), m}):
        for seed in range(3):
            ours, torchs = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
            got = randperm_prefix(m, n, ours)
            assert torch.equal(got, torch.randperm(m, generator=torchs)[:n]), (m, n, seed)
            assert got.dtype == torch.int64
            assert torch.equal(torch.rand(3, generator=ours), torch.rand(3, generator=torchs))


def test_without_advancing_the_prefix_is_the_same():
    for m, n in ((1, 1), (5, 5), (600, 512), (40000, 512)):
        got = randperm_prefix(m, n, torch.Generator().manual_seed(3), advance=False)
        assert torch.equal(got, torch.randperm(m, generator=torch.Generator().manual_seed(3))[:n])


def test_the_default_generator_is_used_and_advanced_alike():
    torch.manual_seed(7)
    got, after = randperm_prefix(2000, 64), torch.rand(2)
    torch.manual_seed(7)
    assert torch.equal(got, torch.randperm(2000)[:64]) and torch.equal(after, torch.rand(2))


def test_the_native_kernel_is_what_runs_and_the_fallback_agrees(monkeypatch):
    assert native_kernel_error() is None  # the test machine builds the kernels
    calls = []
    real = module.native_kernel
    monkeypatch.setattr(module, "native_kernel", lambda: calls.append(1) or real())
    native = randperm_prefix(300, 10, torch.Generator().manual_seed(1))
    assert calls
    monkeypatch.setattr(module, "native_kernel_error", lambda: "no compiler")
    assert torch.equal(randperm_prefix(300, 10, torch.Generator().manual_seed(1)), native)


def test_more_than_there_are_is_an_error():
    with pytest.raises(ValueError, match="expected 0 <= n <= m, got m = 3, n = 4"):
        randperm_prefix(3, 4)
