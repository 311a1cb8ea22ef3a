"""The lock-step protocol between the vehicle simulator and the gateway, in one place.

The full rules, for someone writing a node of their own, are in ``docs/protocol.md``. What
code needs of them is here:

* :data:`SYNC_CYCLE_MODULO`: a GatewayCorrection carries the SimSync cycle it answers modulo
  256 (``GWC_SyncCycle``, 8 bits); :func:`wire_cycle` is that wrap.
* :func:`answers`: whether a correction that carries ``sync_cycle`` answers ``SimSync(k)``.
* :class:`AnswerPairing`: reading a frame stream in order, which correction answers which
  SimSync: the *first* correction after ``SimSync(k)`` is cycle ``k``'s answer; any further
  one before the next SimSync (the gateway's last words on shutdown, a second answer) is not.
"""

from __future__ import annotations

from typing import Final

__all__ = ["SYNC_CYCLE_MODULO", "AnswerPairing", "answers", "wire_cycle"]

#: GWC_SyncCycle is 8 bits: the answered cycle travels modulo 256
SYNC_CYCLE_MODULO: Final = 256


def wire_cycle(cycle: int) -> int:
    """The SimSync cycle as a GatewayCorrection carries it (``cycle mod 256``)."""
    return cycle % SYNC_CYCLE_MODULO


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
