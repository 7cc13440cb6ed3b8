"""Termination signals handled the way Ctrl-C is.

Process managers (systemd, ``docker stop``, SLURM's pre-emption, a closed ssh session) end a
program with SIGTERM or SIGHUP, not SIGINT. Python turns only SIGINT into
``KeyboardInterrupt``, so without this module a recorder killed by ``docker stop`` would leave
its episode unflagged and its station not held, and a training run would lose the resume
checkpoint that Ctrl-C writes.

:func:`terminate_as_interrupt` makes SIGTERM and SIGHUP raise :class:`TerminationSignal`, a
``KeyboardInterrupt`` subclass, so every ``except KeyboardInterrupt`` clean-up path (hold the
station, flag and close the episode, write the checkpoint) runs unchanged. Only the first signal
raises: a second one arriving during that clean-up is logged and ignored, since interrupting the
clean-up would cause exactly the damage it exists to prevent (the manager's SIGKILL still ends
the process when its patience runs out).

A signal can arrive while Python runs a finalizer (``__del__``, a weakref callback: h5py and
tqdm run them at any time), where an exception is not raised but printed as "Exception ignored"
and dropped; the interrupt would then be lost. The block therefore also watches
``sys.unraisablehook``: a :class:`TerminationSignal` dropped there is delivered again, so it
surfaces in ordinary code a few bytecodes later.

This module imports nothing from the package (core layer).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

__all__ = ["TERMINATION_SIGNALS", "TerminationSignal", "terminate_as_interrupt"]

logger = logging.getLogger(__name__)

#: The signals handled as Ctrl-C: SIGTERM (process managers) and SIGHUP (a lost terminal).
TERMINATION_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGHUP)


class TerminationSignal(KeyboardInterrupt):
    """Raised in the main thread when a termination signal arrives (a ``KeyboardInterrupt``).

    Attributes:
        signum: the signal's number (``signal.SIGTERM`` ...).
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"received {signal.Signals(signum).name}")


@contextlib.contextmanager
def terminate_as_interrupt(
    signals: tuple[signal.Signals, ...] = TERMINATION_SIGNALS,
) -> Iterator[None]:
    """Within the block, the first of ``signals`` raises :class:`TerminationSignal`.

    Nests (an inner block restores the outer block's handlers on exit) and does nothing outside
    the main thread, where Python cannot install signal handlers: a recorder run on a worker
    thread keeps whatever handling its program chose.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = False

    def redeliver(signum: int) -> None:
        timer = threading.Timer(0.01, os.kill, (os.getpid(), signum))
        timer.daemon = True
        timer.start()

    def handle(signum: int, frame: FrameType | None) -> None:
        nonlocal raised
        if frame is not None and frame.f_code is unraisable.__code__:
            redeliver(signum)  # inside the hook below, a raise would be dropped too
            return
        if raised:
            logger.warning(
                "%s received again while cleaning up; ignored", signal.Signals(signum).name
            )
            return
        raised = True
        raise TerminationSignal(signum)

    def unraisable(info: sys.UnraisableHookArgs) -> None:
        nonlocal raised
        if isinstance(info.exc_value, TerminationSignal) and info.exc_value.signum in previous:
            # Raised inside a finalizer and dropped there: deliver it again, from another
            # thread (signal.raise_signal would run the handler here, inside the hook, where
            # its exception would be dropped too); the main thread takes it at its next check.
            raised = False
            redeliver(info.exc_value.signum)
            return
        previous_hook(info)

    previous = {sig: signal.signal(sig, handle) for sig in signals}
    previous_hook = sys.unraisablehook
    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        if sys.unraisablehook is unraisable:
            sys.unraisablehook = previous_hook
