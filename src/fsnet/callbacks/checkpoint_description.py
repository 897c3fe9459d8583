"""Write the self-description (:mod:`fsnet.inference.checkpoint`) into every checkpoint of a run."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L

from fsnet.inference.checkpoint import DESCRIPTION_KEY


class CheckpointDescription(L.Callback):
    """Stores ``description`` (plain values) under :data:`fsnet.inference.checkpoint.DESCRIPTION_KEY` in every
    checkpoint the trainer saves; ``fsnet-train`` adds it with the run's resolved settings.

    Args:
        description: what :func:`fsnet.inference.checkpoint.describe_training_run` returns.
    """

    def __init__(self, description: Mapping[str, Any]) -> None:
        self.description = dict(description)

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        checkpoint[DESCRIPTION_KEY] = self.description
