"""The number format the networks compute in at inference: float32 (default) or bfloat16.

CPUs with AVX512-BF16 (and AMX) multiply bfloat16 matrices several times faster than float32 ones
(``experiments/bench_matmul_dtypes.py``), and most of the shape network's FLOPs are matrix products. With
``bfloat16`` the network runs under ``torch.autocast``: matrix products and convolutions in bfloat16, the rest
(the native neighbour-max and gather kernels, which widen their inputs, norms, the heads' outputs) in float32.
The outputs are widened back before the poses are computed. Results move by the format's 8-bit mantissa
(about 3 significant digits); ``docs/inference.md`` says what that cost on trained checkpoints.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from typing import Any

import torch

PRECISIONS: dict[str, torch.dtype | None] = {"float32": None, "bfloat16": torch.bfloat16}
"""The names a command line takes, and the autocast type of each (None: no autocast)."""


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else ValueError naming them."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {list(PRECISIONS)}, got {precision!r}")
    return precision


def network_precision(precision: str, device: torch.device) -> AbstractContextManager[Any]:
    """The context a network's forward runs in on ``device`` at ``precision``."""
    dtype = PRECISIONS[check_precision(precision)]
    return nullcontext() if dtype is None else torch.autocast(device.type, dtype=dtype)


def widened(outputs: dict[str, Any]) -> dict[str, Any]:
    """The network's outputs with every reduced-precision floating tensor as float32."""
    return {k: v.float() if torch.is_tensor(v) and v.is_floating_point() and v.dtype != torch.float64 else v
            for k, v in outputs.items()}
