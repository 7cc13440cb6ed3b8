"""Clocks and a fixed-rate loop helper, injectable so rollout tests run fast and deterministic.

Every rollout component reads time through a :class:`Clock`: :class:`MonotonicClock` is the
host's ``time.monotonic_ns`` (the clock a station stamps its streams with), :class:`FakeClock`
a manual one whose ``sleep`` advances it, so a test of a 30 Hz loop takes no wall time.
:class:`RateLimiter` paces a loop at a fixed rate on such a clock::

    limiter = RateLimiter(30.0, clock)
    for step in range(n):
        t_ns = limiter.wait()      # the start of this control period
        ...                        # observe, act
"""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable

NS_PER_S = 1_000_000_000


def positive_float(value: object, name: str) -> float:
    """``value`` must be a finite real number above zero (not a bool); returns it as float."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


@runtime_checkable
class Clock(Protocol):
    """Host time in ns and a way to wait."""

    def now_ns(self) -> int:
        """Host time in ns on the clock the station's timestamps use."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` (no-op for ``seconds <= 0``)."""
        ...


class MonotonicClock:
    """The host clock: ``time.monotonic_ns`` and ``time.sleep``."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class FakeClock:
    """A manual clock for tests: time only moves by :meth:`sleep` and :meth:`advance`.

    Args:
        start_ns: Initial time in ns.
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._now += round(seconds * NS_PER_S)

    def advance(self, seconds: float) -> None:
        """Move time forward by ``seconds`` (>= 0), as work taking that long would."""
        if seconds < 0:
            raise ValueError(f"FakeClock.advance: expected seconds >= 0, got {seconds}")
        self._now += round(seconds * NS_PER_S)


class RateLimiter:
    """Paces a loop at ``hz`` on ``clock``: :meth:`wait` returns at the start of each period.

    Periods are laid on a fixed grid from the first :meth:`wait`, so short delays do not
    accumulate drift. When a step overruns by a whole period or more, the missed ticks are
    skipped (counted in :attr:`skipped`) instead of being run back to back: a control loop must
    not burst to catch up.

    Args:
        hz: Rate in Hz (> 0).
        clock: Time source (default :class:`MonotonicClock`).
    """

    def __init__(self, hz: float, clock: Clock | None = None) -> None:
        self.hz = positive_float(hz, "RateLimiter: hz")
        self.period_ns = round(NS_PER_S / self.hz)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self._next: int | None = None
        #: Ticks skipped because a step overran by at least one period.
        self.skipped = 0

    def reset(self) -> None:
        """Start a new grid at the next :meth:`wait` (e.g. after a pause)."""
        self._next = None
        self.skipped = 0

    def wait(self) -> int:
        """Sleep until the next tick; return the tick's time in ns (the period's start)."""
        now = self.clock.now_ns()
        if self._next is None:
            self._next = now
        elif now > self._next:
            late = (now - self._next) // self.period_ns
            self.skipped += int(late)
            self._next += int(late) * self.period_ns
        else:
            self.clock.sleep((self._next - now) / NS_PER_S)
        tick = self._next
        self._next += self.period_ns
        return tick
