"""Learning-rate schedules that Hydra configs can name (``_target_`` + ``_partial_: true``)."""

from __future__ import annotations

import math

import torch
from torch.optim.lr_scheduler import LambdaLR


def warmup_cosine(optimizer: torch.optim.Optimizer, total_steps: int | None, warmup_fraction: float = 0.05,
                  final_factor: float = 0.01) -> LambdaLR:
    """Linear warm-up from ~0 over ``warmup_fraction`` of the steps, then cosine decay to ``final_factor`` x lr.

    Stepped once per optimisation step; ``total_steps`` is filled by the module from the trainer when None.
    Any positive step count works (a 1-step run just uses the base lr).
    """
    if total_steps is None or total_steps < 1:
        raise ValueError(f"total_steps: expected >= 1, got {total_steps}")
    if not 0 <= warmup_fraction < 1 or not 0 <= final_factor <= 1:
        raise ValueError(f"expected 0 <= warmup_fraction < 1 and 0 <= final_factor <= 1, got {warmup_fraction}, "
                         f"{final_factor}")
    warmup = int(warmup_fraction * total_steps)

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / (warmup + 1)
        progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
        return final_factor + (1 - final_factor) * 0.5 * (1 + math.cos(math.pi * progress))

    return LambdaLR(optimizer, factor)
