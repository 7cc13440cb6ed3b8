"""SIGTERM and SIGHUP raise a KeyboardInterrupt subclass, once, and the old handlers come back."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from tactile_zoo.signals import TerminationSignal, terminate_as_interrupt


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_raises_a_keyboard_interrupt_and_restores_the_handler(sig: signal.Signals) -> None:
    before = signal.getsignal(sig)
    with pytest.raises(KeyboardInterrupt) as info, terminate_as_interrupt():
        os.kill(os.getpid(), sig)
        signal.sigtimedwait([], 0.01)  # lets the handler run before the block ends
    assert isinstance(info.value, TerminationSignal)
    assert info.value.signum == sig
    assert signal.getsignal(sig) is before


def test_a_second_signal_during_clean_up_is_ignored() -> None:
    cleaned = False
    with pytest.raises(TerminationSignal), terminate_as_interrupt():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            signal.sigtimedwait([], 0.01)
        finally:
            # The clean-up itself receives a second SIGTERM; it must run to its end.
            os.kill(os.getpid(), signal.SIGTERM)
            signal.sigtimedwait([], 0.01)
            cleaned = True
    assert cleaned


def test_a_signal_dropped_by_a_finalizer_is_delivered_again() -> None:
    # An exception raised in a weakref callback or __del__ is printed and dropped by Python;
    # the signal handler can run there (h5py and tqdm run finalizers at any time).
    class Finalized:
        def __del__(self) -> None:
            os.kill(os.getpid(), signal.SIGTERM)
            signal.sigtimedwait([], 0.01)  # the handler raises here, inside the finalizer

    hook = sys.unraisablehook
    with pytest.raises(TerminationSignal), terminate_as_interrupt():
        Finalized()  # dropped at once: __del__ runs, its TerminationSignal is swallowed
        for _ in range(1000):
            time.sleep(0.001)  # ordinary code, where the redelivered signal must surface
    assert sys.unraisablehook is hook


def test_nested_blocks_restore_the_outer_handler() -> None:
    with terminate_as_interrupt():
        outer = signal.getsignal(signal.SIGTERM)
        with terminate_as_interrupt():
            assert signal.getsignal(signal.SIGTERM) is not outer
        assert signal.getsignal(signal.SIGTERM) is outer


def test_off_the_main_thread_it_changes_nothing() -> None:
    seen: list[object] = []

    def work() -> None:
        with terminate_as_interrupt():
            seen.append(signal.getsignal(signal.SIGTERM))

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert seen == [before]


def test_a_sigterm_child_runs_its_keyboard_interrupt_clean_up() -> None:
    code = textwrap.dedent(
        """
        import os, signal, sys, time
        from tactile_zoo.signals import terminate_as_interrupt
        try:
            with terminate_as_interrupt():
                sys.stdout.write("ready\\n"); sys.stdout.flush()
                time.sleep(30)
        except KeyboardInterrupt as err:
            sys.stdout.write(f"cleaned up: {err}\\n")
            sys.exit(130)
        """
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy()
    )
    assert child.stdout is not None
    assert child.stdout.readline() == "ready\n"
    child.send_signal(signal.SIGTERM)
    out, _ = child.communicate(timeout=20)
    assert child.returncode == 130
    assert "cleaned up: received SIGTERM" in out
