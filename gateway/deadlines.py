"""Deadline supervision of the gateway's own cycle (AUTOSAR WdgM's deadline supervision, cut
to one loop): is the gateway keeping the period its controller was certified for?

The controller is designed and certified for a sampled-data loop at the gateway's fixed
period (``controller_design/sampled_loop.py``). A gateway that overruns now and then skips a
cycle, and the actuator holds the last correction 10 ms longer. One that keeps overrunning (an
overloaded CPU, a priority inversion) runs another loop than the certified one, its
corrections at irregular intervals: its internal fault takes the mode machine to FAULT
(``INTERNAL_FAULT``), which fades the correction out. Once the skipped cycles have left the
window the fault heals, and the mode machine restarts the gateway as a watchdog's reset
would: through INIT and STANDBY, re-armed (``gateway/modes.py``).

:class:`DeadlineMonitor` is told, after each wait of the node's
:class:`timing.ratekeeper.RateKeeper`, how many deadlines that wait found already past (the
cycles it skipped). It reports a fault while more than ``max_missed`` of the last
``window_cycles`` cycles of the grid were skipped. A lock-step gateway has no deadlines of
its own: it tells the monitor the cycles of an injected stall (``rda run --inject
gateway-stall``), so the same supervision can be tested deterministically, on every bus.

Pure logic: no clock. The defaults (:data:`WINDOW_CYCLES`, :data:`MAX_MISSED`) allow one
stall of up to 200 ms (the safety concept's fault-tolerant time, ``docs/safety.md``), or one
cycle in five lost for a whole second, before the fault.
"""

from __future__ import annotations

from typing import Final

__all__ = ["MAX_MISSED", "MAX_WINDOW_CYCLES", "WINDOW_CYCLES", "DeadlineMonitor"]

#: the window: 100 cycles of the grid, 1 s at 100 Hz
WINDOW_CYCLES: Final = 100
#: more skipped cycles than this within the window is a fault (one in five)
MAX_MISSED: Final = 20
#: the longest window that can be set: 100 s at 100 Hz (its history is one bit a cycle)
MAX_WINDOW_CYCLES: Final = 10_000


class DeadlineMonitor:
    """Skipped cycles over a sliding window of the loop's grid.

    Parameters
    ----------
    window_cycles
        How many cycles of the grid (run or skipped) the window spans, >= 1.
    max_missed
        The most skipped cycles within the window that are no fault, 0 <= max_missed <
        window_cycles.

    >>> monitor = DeadlineMonitor(window_cycles=10, max_missed=2)
    >>> monitor.record(2); monitor.faulted
    False
    >>> monitor.record(1); monitor.faulted, monitor.missed_in_window
    (True, 3)
    >>> for _ in range(8): monitor.record(0)
    >>> monitor.faulted, monitor.missed_in_window  # the first stall left the window
    (False, 1)
    """

    __slots__ = (
        "_history",
        "_mask",
        "max_missed",
        "missed_in_window",
        "window_cycles",
    )

    def __init__(self, window_cycles: int = WINDOW_CYCLES, max_missed: int = MAX_MISSED) -> None:
        if not (isinstance(window_cycles, int) and 1 <= window_cycles <= MAX_WINDOW_CYCLES):
            raise ValueError(
                f"expected 1 <= window_cycles <= {MAX_WINDOW_CYCLES}, but got {window_cycles!r}"
            )
        if not (isinstance(max_missed, int) and 0 <= max_missed < window_cycles):
            raise ValueError(
                f"expected 0 <= max_missed < window_cycles = {window_cycles}, "
                f"but got {max_missed!r}"
            )
        self.window_cycles = window_cycles
        self.max_missed = max_missed
        # One bit a cycle of the grid, the newest at bit 0: 1 for a skipped cycle
        self._mask = (1 << window_cycles) - 1
        self._history = 0
        #: skipped cycles among the last ``window_cycles`` of the grid
        self.missed_in_window = 0

    @property
    def faulted(self) -> bool:
        """More than ``max_missed`` cycles of the window skipped."""
        return self.missed_in_window > self.max_missed

    def record(self, missed: int) -> None:
        """One wait of the loop: the cycle that ran, then the ``missed`` cycles it skipped."""
        if missed < 0:
            raise ValueError(f"expected missed >= 0, but got {missed}")
        skipped = min(missed, self.window_cycles)  # more than a window's worth: all of it
        history = (self._history << 1) << skipped | ((1 << skipped) - 1)
        self._history = history & self._mask
        self.missed_in_window = self._history.bit_count()

    def reset(self) -> None:
        """Forget the window (a restarted loop)."""
        self._history = 0
        self.missed_in_window = 0
