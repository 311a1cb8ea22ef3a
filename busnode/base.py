"""The plumbing both CAN nodes share, written once (as python-can's ``BusABC`` writes ``recv``
once over a small ``_recv_internal`` hook).

:class:`CanNode` sends with accounting (frames sent per message name, send errors), drains
what is queued into the node's own ``on_frame``, and turns a lost bus into *state*
(:attr:`CanNode.bus_lost`), never an exception. A node subclasses it, implements its frame
handling and its loops, and calls :meth:`CanNode.send` and :meth:`CanNode.drain`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Final, Literal

import can

__all__ = [
    "BUS_LOST_ERRORS",
    "MAX_DRAIN",
    "RECV_LOST_ERRORS",
    "CanNode",
    "ClockMode",
    "bus_lost_errors",
    "describe_bus_error",
]

#: ``wall``: real time on a monotonic clock; ``sync``: lock step (see :mod:`dbc.lockstep`)
ClockMode = Literal["wall", "sync"]

#: frames read per drain at most: a flood cannot stall a fixed-rate loop
MAX_DRAIN: Final = 1000


def bus_lost_errors() -> tuple[type[BaseException], ...]:
    """What ``bus.send`` raises when the bus is gone: OSError (BrokenPipeError from a remote bus
    whose hub died, ENETDOWN on SocketCAN), and python-can-remote's WebsocketClosed, a plain
    Exception, once python-can-remote is loaded. It is not imported here: it costs ~45 ms of
    start-up (much more under the HIL tier's emulation), and a remote bus, the only kind that
    raises it, has loaded it by the time it is open."""
    errors: list[type[BaseException]] = [OSError]
    websocket = sys.modules.get("can_remote.websocket")
    closed = getattr(websocket, "WebsocketClosed", None)
    if isinstance(closed, type) and issubclass(closed, BaseException):
        errors.append(closed)
    return tuple(errors)


#: what a bus raises when it is gone, from ``send`` (as known at import: see the nodes' own)
BUS_LOST_ERRORS: Final[tuple[type[BaseException], ...]] = bus_lost_errors()
#: ... and from ``recv``, which also raises :class:`can.CanError` when the bus goes away
RECV_LOST_ERRORS: Final[tuple[type[BaseException], ...]] = (*BUS_LOST_ERRORS, can.CanError)


def describe_bus_error(exc: BaseException) -> str:
    """One line for a bus failure: ``"BrokenPipeError: ..."``."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class CanNode:
    """A CAN node's bus plumbing.

    Parameters
    ----------
    bus
        An open bus, or None for a node that is only fed frames (a replay).
    names
        Message name per CAN ID of what the node sends, for :attr:`sent`.
    """

    def __init__(self, bus: can.BusABC | None, names: Mapping[int, str]) -> None:
        self.bus = bus
        self._names = dict(names)
        #: frames sent per message name
        self.sent: dict[str, int] = {}
        #: frames received per message name (the node counts them in its ``on_frame``)
        self.received: dict[str, int] = {}
        #: frames the bus refused (e.g. a full transmit queue): each one is lost
        self.send_errors = 0
        #: why the bus was lost (one line), or None while it works
        self.bus_lost: str | None = None
        #: what this bus raises when it is gone, from ``send``, and from ``recv`` (the bus is
        #: open now: python-can-remote is loaded if it is a remote bus)
        self.send_lost_errors: tuple[type[BaseException], ...] = bus_lost_errors()
        self.recv_lost_errors: tuple[type[BaseException], ...] = (
            *self.send_lost_errors,
            can.CanError,
        )

    def need_bus(self) -> can.BusABC:
        """The bus; a node without one can only be fed frames."""
        if self.bus is None:
            raise RuntimeError(f"this {type(self).__name__} has no bus: it can only be fed frames")
        return self.bus

    def count_received(self, name: str) -> None:
        self.received[name] = self.received.get(name, 0) + 1

    def send(self, frames: Iterable[can.Message]) -> None:
        """Send in order, counting each; stop at a lost bus (:attr:`bus_lost` set)."""
        bus = self.need_bus()
        for msg in frames:
            try:
                bus.send(msg)
            except self.send_lost_errors as exc:
                self.bus_lost = describe_bus_error(exc)
                return
            except can.CanError:
                self.send_errors += 1
                continue
            name = self._names.get(msg.arbitration_id, hex(msg.arbitration_id))
            self.sent[name] = self.sent.get(name, 0) + 1

    def drain(self, handle: Callable[[can.Message], Any], limit: int = MAX_DRAIN) -> int:
        """Hand every queued frame (at most ``limit``) to ``handle``; return how many.

        A lost bus raises one of :attr:`recv_lost_errors`; the node's loop catches it with
        :meth:`lost`.
        """
        bus = self.need_bus()
        for n in range(limit):
            msg = bus.recv(timeout=0.0)
            if msg is None:
                return n
            handle(msg)
        return limit

    def lost(self, exc: BaseException) -> None:
        """Record a lost bus."""
        self.bus_lost = describe_bus_error(exc)

    def bus_stats(self) -> dict[str, Any]:
        """The plumbing's counters, for a node's ``stats()``."""
        return {
            "sent": dict(self.sent),
            "received": dict(self.received),
            "send_errors": self.send_errors,
            "bus_lost": self.bus_lost,
        }
