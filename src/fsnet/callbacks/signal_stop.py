"""Stop training cleanly on SIGTERM or SIGINT: write ``last.ckpt`` at the next training step, then stop.

Without this, Lightning ends a fit at the first step after a SIGTERM with a bare ``SystemExit`` (status 0, no
checkpoint: the work since the last epoch's ``last.ckpt`` is lost and a scheduler sees success), and a Ctrl-C
interrupts wherever it lands (status 1, no checkpoint). Here either signal only sets a flag; the next
``on_train_batch_end`` (or the end of the epoch or of the fit, when it arrives during validation) writes the
checkpoint at the path of the last-checkpoint ``ModelCheckpoint`` (``conf/callbacks/default.yaml``) and raises
:class:`StoppedBySignal`, so nothing after the fit (the test) runs. ``fsnet-train ckpt_path=<that file>``
continues, mid-epoch included. A second signal while stopping gets the handler that was there before (a second
Ctrl-C aborts at once).

The handlers are installed at ``on_train_start``, after Lightning has set up its own (which it restores when the
fit ends), and only in the main thread. With several processes the ranks agree on the signal every step (one
max-reduce of a scalar), so all of them write and stop at the same step even if only one was signalled.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from types import FrameType

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from fsnet.utils.signals import exit_status

STOP_SIGNALS: tuple[str, ...] = ("SIGTERM", "SIGINT")


class StoppedBySignal(Exception):
    """A fit stopped by :class:`SignalStop`; ``str()`` says where the checkpoint is and how to resume.

    Attributes:
        signal_name: e.g. ``"SIGTERM"``.
        checkpoint: the checkpoint written before stopping.
        exit_status: ``128 + signal number``, the shell's status for a process ended by that signal.
    """

    def __init__(self, signum: int, checkpoint: Path, epoch: int, step: int) -> None:
        self.signal_name = signal.Signals(signum).name
        self.checkpoint = checkpoint
        self.exit_status = exit_status(signum)
        super().__init__(f"stopped on {self.signal_name} in epoch {epoch} after {step} optimiser steps; wrote "
                         f"{checkpoint}; resume with ckpt_path={checkpoint}")


class SignalStop(L.Callback):
    """On SIGTERM / SIGINT during training: write the last checkpoint at the next step and stop the fit.

    Args:
        checkpoint_filename: ``filename`` of the ``ModelCheckpoint`` whose file is written (the one that
            ``ckpt_path=`` resumes from, ``last``).
        signals: names of the signals handled.
    """

    def __init__(self, checkpoint_filename: str = "last", signals: tuple[str, ...] | list[str] = STOP_SIGNALS) -> None:
        unknown = [name for name in signals if name not in signal.Signals.__members__]
        if unknown:
            raise ValueError(f"signals: expected signal names like {list(STOP_SIGNALS)}, got {unknown}")
        self.checkpoint_filename = checkpoint_filename
        self.signals = [signal.Signals[name] for name in signals]
        self.received = 0  # signal number, 0 for none
        self._previous: dict[signal.Signals, object] = {}

    def checkpoint_path(self, trainer: L.Trainer) -> Path:
        """Where the checkpoint goes: the file of the ModelCheckpoint named ``checkpoint_filename``."""
        for callback in trainer.checkpoint_callbacks:
            if isinstance(callback, ModelCheckpoint) and callback.filename == self.checkpoint_filename:
                return Path(callback.format_checkpoint_name({}))
        found = [getattr(c, "filename", None) for c in trainer.checkpoint_callbacks]
        raise ValueError(f"SignalStop: no ModelCheckpoint with filename {self.checkpoint_filename!r} among the "
                         f"trainer's callbacks (found filenames {found}); set callbacks.signal_stop."
                         "checkpoint_filename to one of them or remove callbacks.signal_stop")

    # ------------------------------------------------------------------------------------------- handlers
    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self.received:  # the second one: what was there before decides
            self._restore()
            signal.raise_signal(signum)
            return
        self.received = signum

    def _install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signal.signal works in the main thread only
        for sig in self.signals:
            self._previous[sig] = signal.signal(sig, self._on_signal)

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    # ---------------------------------------------------------------------------------------------- hooks
    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.checkpoint_path(trainer)  # refuse before the first step, not at the signal
        self.received = 0
        self._install()

    def _stop_if_signalled(self, trainer: L.Trainer) -> None:
        signum = self.received
        if trainer.world_size > 1:
            agreed = trainer.strategy.reduce(torch.tensor(signum, device=trainer.strategy.root_device),
                                             reduce_op="max")
            signum = int(agreed)
        if not signum:
            return
        path = self.checkpoint_path(trainer)
        trainer.save_checkpoint(path)
        raise StoppedBySignal(signum, path, trainer.current_epoch, trainer.global_step)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch,
                           batch_idx: int) -> None:
        self._stop_if_signalled(trainer)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._stop_if_signalled(trainer)  # a signal during the epoch's validation

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        try:
            self._stop_if_signalled(trainer)  # a signal after the last step: still no test
        finally:
            self._restore()

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        self._restore()
