"""Signals as exceptions (fsnet.utils.signals): SIGTERM takes Ctrl-C's path within the block only."""

from __future__ import annotations

import signal
import threading

import pytest

from fsnet.utils.signals import SignalInterrupt, exit_status, interrupt_on


def test_sigterm_raises_a_keyboard_interrupt_in_the_block_and_the_old_handler_is_back_after():
    calls = []
    old = signal.signal(signal.SIGTERM, lambda signum, frame: calls.append(signum))
    try:
        with pytest.raises(SignalInterrupt) as raised, interrupt_on([signal.SIGTERM]):
            signal.raise_signal(signal.SIGTERM)
        assert isinstance(raised.value, KeyboardInterrupt) and raised.value.signum == signal.SIGTERM
        assert calls == []
        signal.raise_signal(signal.SIGTERM)  # after the block: the previous handler
        assert calls == [signal.SIGTERM]
        with interrupt_on([signal.SIGTERM]):
            pass
        signal.raise_signal(signal.SIGTERM)  # also after a block that ended normally
        assert calls == [signal.SIGTERM] * 2
    finally:
        signal.signal(signal.SIGTERM, old)


def test_a_second_signal_while_handling_the_first_goes_to_the_previous_handler():
    calls = []
    old = signal.signal(signal.SIGTERM, lambda signum, frame: calls.append(signum))
    try:
        with pytest.raises(SignalInterrupt), interrupt_on([signal.SIGTERM]):
            try:
                signal.raise_signal(signal.SIGTERM)
            finally:  # cleanup in progress
                signal.raise_signal(signal.SIGTERM)
        assert calls == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, old)


def test_outside_the_main_thread_nothing_is_installed():
    seen = []

    def body():
        with interrupt_on([signal.SIGTERM]):
            seen.append(signal.getsignal(signal.SIGTERM))

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert seen == [before]


def test_exit_status_is_the_shells():
    assert (exit_status(signal.SIGTERM), exit_status(signal.SIGINT)) == (143, 130)
