"""The first entries of a random permutation, as ``torch.randperm`` draws it, without shuffling all of it."""

from __future__ import annotations

import torch
from torch import Tensor

from fsnet.ops.native import native_kernel, native_kernel_error


def randperm_prefix(m: int, n: int, generator: torch.Generator | None = None, advance: bool = True) -> Tensor:
    """``torch.randperm(m, generator=generator)[:n]``, and (``advance``) the generator left as that leaves it.

    The point sampler draws a few hundred of some ten thousand candidate points per object; the native
    kernel does only the first ``n`` swaps of torch's CPU shuffle (and the rest of its draws), several times
    faster than the whole permutation. Without the kernel, or for a generator on another device, torch's own.

    Args:
        m: how many items (0 <= n <= m).
        n: how many of the permutation's first entries.
        generator: the random source (None: torch's default CPU generator).
        advance: draw as many numbers as ``torch.randperm`` draws; False stops after the prefix's (cheaper for
            large ``m``, for a generator the caller discards afterwards; the prefix is the same).

    Returns:
        (n,) int64 distinct indices into 0..m-1.
    """
    if not 0 <= n <= m:
        raise ValueError(f"randperm_prefix: expected 0 <= n <= m, got m = {m}, n = {n}")
    if (generator is None or generator.device.type == "cpu") and native_kernel_error() is None:
        return native_kernel().randperm_prefix(int(m), int(n), generator, bool(advance))
    return torch.randperm(m, generator=generator)[:n]
