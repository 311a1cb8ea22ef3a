"""A fixed-rate loop on absolute deadlines (openpilot's ``Ratekeeper`` habit).

Cycle ``k`` of the loop starts at the absolute time ``t0 + k * period``, where ``t0`` is the time
the :class:`RateKeeper` was made. Deadlines are computed from ``k``, never by adding up periods or
measured sleeps, so the loop does not drift: after a million cycles it is as much on the grid as
after one.

When the work of a cycle overruns one or more deadlines, the missed cycles are *skipped*, not
run back to back to catch up (a burst of catch-up frames on a CAN bus is worse than a gap). The
loop sleeps until the next deadline that is still in the future, on the same grid, and the lag is
reported as data (``missed``, ``overruns``, ``lagging``), not raised.

Usage::

    rk = RateKeeper(0.01, clock)       # 100 Hz
    while running:
        step(rk.frame)                 # frame k: nominal start t0 + k * period
        rk.wait()
"""

from __future__ import annotations

import math

from timing.clock import Clock

__all__ = ["RateKeeper"]


class RateKeeper:
    """Keep a loop at a fixed period on absolute monotonic deadlines.

    Parameters
    ----------
    period_s
        The loop period [s], > 0.
    clock
        Where time is read and slept (:class:`timing.clock.MonotonicClock` in real time).

    Attributes
    ----------
    period_s : float
        The loop period [s].
    t0_s : float
        The grid's origin: the clock's time when the keeper was made [s].
    frame : int
        The grid index of the current cycle; the cycle nominally started at
        ``t0_s + frame * period_s``. It starts at 0, grows by 1 per :meth:`wait`, and by
        ``1 + missed`` after an overrun (skipped cycles keep their numbers).
    missed : int
        Deadlines missed by the last :meth:`wait` (0 when it was on time).
    overruns : int
        Deadlines missed in total.
    lagging : bool
        Whether the last :meth:`wait` found one or more deadlines already past.
    """

    def __init__(self, period_s: float, clock: Clock) -> None:
        if not (isinstance(period_s, int | float) and math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, but got {period_s!r}")
        self.period_s = float(period_s)
        self.clock = clock
        self.t0_s = clock.monotonic()
        self.frame = 0
        self.missed = 0
        self.overruns = 0
        self.lagging = False

    def deadline_of(self, frame: int) -> float:
        """The absolute start time of cycle ``frame`` [s]: ``t0 + frame * period``."""
        # One multiplication from the origin, never a running sum: no accumulated rounding.
        return self.t0_s + frame * self.period_s

    @property
    def deadline_s(self) -> float:
        """The next deadline: the end of the current cycle [s]."""
        return self.deadline_of(self.frame + 1)

    @property
    def remaining(self) -> float:
        """Seconds left until the next deadline, now (negative once it is overrun)."""
        return self.deadline_s - self.clock.monotonic()

    def wait(self) -> bool:
        """End the current cycle: sleep until the next deadline that is not yet past.

        Returns
        -------
        bool
            ``True`` when the cycle overran one or more deadlines (see :attr:`missed`).
        """
        now_s = self.clock.monotonic()
        frame = self.frame + 1
        if self.deadline_of(frame) < now_s:
            frame = self._first_frame_not_before(now_s)
        self.missed = frame - (self.frame + 1)
        self.overruns += self.missed
        self.lagging = self.missed > 0
        self.frame = frame
        self.clock.sleep_until(self.deadline_of(frame))
        return self.lagging

    def _first_frame_not_before(self, now_s: float) -> int:
        """The smallest frame > current whose deadline is not before ``now_s``."""
        # floor() gives the answer up to one step of float rounding; the loops settle that
        # step against the very deadlines wait() sleeps to, so the two always agree.
        frame = max(self.frame + 1, math.floor((now_s - self.t0_s) / self.period_s))
        while self.deadline_of(frame) < now_s:
            frame += 1
        while frame - 1 > self.frame and self.deadline_of(frame - 1) >= now_s:
            frame -= 1
        return frame
