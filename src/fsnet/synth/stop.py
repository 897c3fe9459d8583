"""A generation stopped by Ctrl-C or SIGTERM, and how to complete it.

:func:`fsnet.synth.generate.generate_dataset` turns either signal into :class:`GenerationStopped` once the
frame workers are stopped (the pool terminated and joined) and their temporary files removed: the frames
written so far are complete or recognisably incomplete, and the dataset card still says ``complete: false``,
so ``resume=true`` with the same settings completes the dataset.
"""

from __future__ import annotations

import signal
from pathlib import Path

from fsnet.synth.refusal import RESUME_COMMAND
from fsnet.utils.signals import exit_status


class GenerationStopped(KeyboardInterrupt):
    """The generation into ``root`` was stopped by a signal; ``str()`` says how to complete it.

    A ``KeyboardInterrupt``, so callers that handle Ctrl-C handle SIGTERM alike.

    Args:
        signum: the signal (SIGINT for Ctrl-C).
        root: the dataset root.
        done: frames written, in output order, when it stopped (workers may have written a few more).
        total: frames of the dataset.

    Attributes:
        signal_name: e.g. ``"SIGTERM"``.
        exit_status: ``128 + signal number``, the shell's status for a process ended by that signal.
    """

    def __init__(self, signum: int, root: str | Path, done: int, total: int) -> None:
        self.signal_name = signal.Signals(signum).name
        self.exit_status = exit_status(signum)
        self.root, self.done, self.total = Path(root), int(done), int(total)
        super().__init__(f"stopped on {self.signal_name} after {self.done} of {self.total} frames; {self.root} is "
                         f"incomplete: complete it with `{RESUME_COMMAND.format(root=self.root)}` and the settings "
                         "it was started with")

