"""Save the random number generators' states in checkpoints, so a resumed run continues exactly.

Lightning restores weights, optimiser, scheduler and loop counters but not the global RNGs that per-sample
draws, augmentation, dropout and the training-mode pooling use. A checkpoint stores the states of the
moment it is written; a resumed fit must set them back before the first random number that the
uninterrupted run drew after that moment. That first draw is the train DataLoader's: building an
iterator draws its workers' base seed from torch's global generator, even with ``num_workers=0``. In an
uninterrupted run the iterator of every epoch after the first is built after ``on_train_epoch_start``,
but Lightning builds the first iterator of a fit (so also of a resumed one) in ``FitLoop.setup_data``,
before ``on_train_start``. The states are therefore restored as soon as the checkpoint is loaded, when
fitting: nothing before the train iterator draws random numbers (the sanity-check validation runs inside
Lightning's ``isolate_rng``, and the training sampler draws nothing when it is built).

Exact with ``num_workers=0`` and with non-persistent workers (their seeds derive from that base seed).
Persistent workers keep their own generators across epochs, which no checkpoint holds.
"""

from __future__ import annotations

import random
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.trainer.states import TrainerFn

_KEY = "rng_states"


class RngStateCheckpoint(L.Callback):
    """Stores python, numpy and torch (CPU and CUDA) RNG states with every checkpoint; a resumed fit restores
    them when it loads the checkpoint."""

    def state_dict(self) -> dict[str, Any]:
        name, keys, pos, has_gauss, cached = np.random.get_state()
        # Plain lists and tensors only, so that checkpoints still load with torch.load(weights_only=True).
        states: dict[str, Any] = {"python": random.getstate(), "torch": torch.get_rng_state(),
                                  "numpy": [name, keys.tolist(), pos, has_gauss, cached]}
        if torch.cuda.is_available():
            states["cuda"] = torch.cuda.get_rng_state_all()
        return states

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        checkpoint[_KEY] = self.state_dict()

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        # Only a resumed fit continues a random stream; testing from a checkpoint leaves the RNGs alone.
        states = checkpoint.get(_KEY)
        if states is not None and trainer.state.fn == TrainerFn.FITTING:
            restore_rng_states(states)


def restore_rng_states(states: dict[str, Any]) -> None:
    """Set the global RNGs to states saved by :meth:`RngStateCheckpoint.state_dict`.

    Raises:
        ValueError: ``states`` lacks the python, numpy or torch entry.
    """
    missing = {"python", "numpy", "torch"} - set(states)
    if missing:
        raise ValueError(f"rng states: expected python, numpy and torch entries, missing {sorted(missing)}")
    random.setstate(states["python"])
    name, keys, pos, has_gauss, cached = states["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(states["torch"])
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])
