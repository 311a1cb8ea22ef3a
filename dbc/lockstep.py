"""The lock-step protocol between the vehicle simulator and the gateway, in one place.

The full rules, for someone writing a node of their own, are in ``docs/protocol.md``. What
code needs of them is here:

* :data:`SYNC_CYCLE_MODULO`: a GatewayCorrection carries the SimSync cycle it answers modulo
  256 (``GWC_SyncCycle``, 8 bits); :func:`wire_cycle` is that wrap.
* :func:`answers`: whether a correction that carries ``sync_cycle`` answers ``SimSync(k)``.
* :class:`AnswerPairing`: reading a frame stream in order, which correction answers which
  SimSync: the *first* correction after ``SimSync(k)`` is cycle ``k``'s answer; any further
  one before the next SimSync (the gateway's last words on shutdown, a second answer) is not.
* :func:`first_cycle_at`: the first cycle at or after a time, as every fault window of
  simulated time is turned into cycles.
* :class:`Stalls`: an injected stall of the gateway (``rda run --inject gateway-stall``):
  the cycles over which it neither reads nor answers, and the car does not wait for it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

__all__ = [
    "SYNC_CYCLE_MODULO", "AnswerPairing", "Stalls", "answers", "first_cycle_at", "wire_cycle",
]  # fmt: skip

#: GWC_SyncCycle is 8 bits: the answered cycle travels modulo 256
SYNC_CYCLE_MODULO: Final = 256


def wire_cycle(cycle: int) -> int:
    """The SimSync cycle as a GatewayCorrection carries it (``cycle mod 256``)."""
    return cycle % SYNC_CYCLE_MODULO


def first_cycle_at(t_s: float, period_s: float) -> int:
    """The first cycle ``k`` with ``k * period_s >= t_s``, a time given in decimal seconds
    (``6.3`` is cycle 630 at 10 ms, however it rounds in binary).

    >>> first_cycle_at(6.3, 0.01), first_cycle_at(6.301, 0.01)
    (630, 631)
    """
    return math.ceil(t_s / period_s - 1e-9)


def answers(sync_cycle_on_wire: int, cycle: int) -> bool:
    """Whether a correction carrying ``sync_cycle_on_wire`` answers ``SimSync(cycle)``."""
    return sync_cycle_on_wire == wire_cycle(cycle)


class AnswerPairing:
    """Pairs corrections with the SimSync they answer, reading a log in order.

    Call :meth:`on_sync` for every SimSync and :meth:`on_correction` for every
    GatewayCorrection; the latter says which cycle that correction answers, or None when it
    answers none (before the first SimSync, or not the first after its SimSync).
    """

    def __init__(self) -> None:
        #: the cycle of the latest SimSync, or None before the first
        self.cycle: int | None = None
        self._answered = True

    @property
    def synced(self) -> bool:
        """Whether a SimSync has been seen (the log is a lock-step log from here on)."""
        return self.cycle is not None

    @property
    def awaiting(self) -> bool:
        """Whether the latest SimSync has no answer yet."""
        return self.cycle is not None and not self._answered

    def on_sync(self, cycle: int) -> None:
        self.cycle = cycle
        self._answered = False

    def on_correction(self) -> int | None:
        """The cycle this correction answers, or None."""
        if self.cycle is None or self._answered:
            return None
        self._answered = True
        return self.cycle


class Stalls:
    """Windows ``[START, END)`` of simulated time over which the gateway is stalled, as the
    lock step's cycles: cycle ``k`` is stalled when ``START <= k * period_s < END``.

    Both nodes are told the same windows. The gateway reads and answers nothing in them, as a
    process stopped (SIGSTOP) and continued would; the car sends its frames and SimSync as
    always, but does not wait for answers it knows will not come.

    >>> stalls = Stalls([(0.05, 0.08)], 0.01)
    >>> [k for k in range(10) if stalls.holds(k)]
    [5, 6, 7]

    Raises
    ------
    ValueError
        If a window is not ``0 <= START < END`` (both finite), or the period not > 0.
    """

    __slots__ = ("cycles",)

    def __init__(self, windows_s: Sequence[tuple[float, float]], period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"expected a period > 0 s, but got {period_s!r}")
        for start_s, end_s in windows_s:
            if not (math.isfinite(start_s) and math.isfinite(end_s) and 0 <= start_s < end_s):
                raise ValueError(
                    f"expected a stall window with 0 <= START < END, but got {start_s!r}-{end_s!r}"
                )
        #: each window as ``(first, end)``: its cycles are ``first <= k < end``
        self.cycles = tuple(
            (first_cycle_at(a, period_s), first_cycle_at(b, period_s)) for a, b in windows_s
        )

    def __bool__(self) -> bool:
        return bool(self.cycles)

    def holds(self, cycle: int) -> bool:
        """Whether ``cycle`` is stalled."""
        return any(first <= cycle < end for first, end in self.cycles)
