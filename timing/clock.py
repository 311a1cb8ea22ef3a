"""Clocks for the fixed-rate loops: the real monotonic clock, and a fake one for tests.

A node never reads the time or sleeps by itself: it is given a :class:`Clock`. The real-time
gateway gets a :class:`MonotonicClock`; tests get a :class:`FakeClock`, whose time moves only when
the test (or the loop's simulated work) says so, so no test depends on how busy the machine is.

All times are seconds on a monotonic time base; the origin is arbitrary.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "FakeClock", "MonotonicClock"]


@runtime_checkable
class Clock(Protocol):
    """What a fixed-rate loop needs from a clock."""

    def monotonic(self) -> float:
        """Return the current time [s]. Never goes backwards."""
        ...

    def sleep_until(self, deadline_s: float) -> None:
        """Return once ``monotonic() >= deadline_s``; return at once if that is already so."""
        ...


class MonotonicClock:
    """The machine's monotonic clock (:func:`time.monotonic`).

    Parameters
    ----------
    spin_s
        Sleep with :func:`time.sleep` until ``spin_s`` before the deadline, then busy-wait the
        rest. The kernel usually wakes a sleeper 50-100 µs late (much later on a loaded
        machine); a short spin trades CPU for punctuality. ``0`` (the default) never spins.
    """

    def __init__(self, spin_s: float = 0.0) -> None:
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ValueError(f"spin_s must be a finite number >= 0, but got {spin_s!r}")
        self.spin_s = spin_s

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        # A loop, not one sleep: time.sleep may return early (it is rounded to the timer's
        # resolution), and the spin phase needs to re-read the clock anyway.
        while True:
            remaining_s = deadline_s - time.monotonic()
            if remaining_s <= 0.0:
                return
            if remaining_s > self.spin_s:
                time.sleep(remaining_s - self.spin_s)
            # else: spin; time.monotonic() is cheap and releases nothing, which is the point


class FakeClock:
    """A clock that only moves when told to, for deterministic tests.

    ``sleep_until`` jumps the time forward to the deadline (never backwards). To simulate a
    loop body that takes time, either call :meth:`advance` from the test, or give ``work_s``:
    a callable returning how long the work after each wake-up takes, which the clock adds right
    after every ``sleep_until`` (so the loop sees that time pass before its next ``wait``).

    Parameters
    ----------
    start_s
        The initial time [s].
    work_s
        Optional hook ``() -> seconds`` of simulated work after each wake-up.

    Examples
    --------
    >>> clock = FakeClock(start_s=10.0)
    >>> clock.sleep_until(12.5); clock.monotonic()
    12.5
    >>> clock.advance(0.5); clock.monotonic()
    13.0
    >>> clock.sleep_until(1.0); clock.monotonic()  # a past deadline: no time passes
    13.0
    """

    def __init__(self, start_s: float = 0.0, work_s: Callable[[], float] | None = None) -> None:
        self._now_s = float(start_s)
        self.work_s = work_s
        #: the time at which each ``sleep_until`` returned, before any simulated work
        self.wake_times: list[float] = []

    def monotonic(self) -> float:
        return self._now_s

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass (``dt_s >= 0``)."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"a clock only moves forward: expected dt_s >= 0, but got {dt_s!r}")
        self._now_s += dt_s

    def sleep_until(self, deadline_s: float) -> None:
        self._now_s = max(self._now_s, deadline_s)
        self.wake_times.append(self._now_s)
        if self.work_s is not None:
            self.advance(self.work_s())
