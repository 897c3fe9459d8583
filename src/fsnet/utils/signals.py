"""Termination signals as exceptions, and the exit status of a process they stop.

Python turns SIGINT (Ctrl-C) into ``KeyboardInterrupt``, so ``try``/``finally`` and context managers clean up
(e.g. a ``multiprocessing.Pool`` terminates and joins its workers); SIGTERM, what schedulers and ``kill``
send, ends the process at once by default, with no cleanup at all. :func:`interrupt_on` makes SIGTERM take
the Ctrl-C path for the duration of a block.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType


def exit_status(signum: int) -> int:
    """``128 + signum``: the shell's status for a process ended by that signal (143 for SIGTERM)."""
    return 128 + int(signum)


class SignalInterrupt(KeyboardInterrupt):
    """Raised by :func:`interrupt_on`'s handler; a ``KeyboardInterrupt``, so Ctrl-C's handling applies.

    Attributes:
        signum: the signal received.
    """

    def __init__(self, signum: int) -> None:
        self.signum = signal.Signals(signum)
        super().__init__(self.signum.name)


@contextmanager
def interrupt_on(signals: Sequence[signal.Signals] = (signal.SIGTERM,)) -> Iterator[None]:
    """Within the block, each of ``signals`` raises :class:`SignalInterrupt` in the main thread.

    The first such signal puts the previous handlers back before raising, so a second one while the
    interruption is being handled gets them (by default SIGTERM: ends the process at once). They are put
    back when the block ends in any case. Outside the main thread (where Python cannot set handlers) this
    does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def restore() -> None:
        while previous:
            sig, handler = previous.popitem()
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)  # None: set outside Python

    def on_signal(signum: int, frame: FrameType | None) -> None:
        restore()
        raise SignalInterrupt(signum)

    try:
        for sig in signals:
            previous[sig] = signal.signal(sig, on_signal)
        yield
    finally:
        restore()
