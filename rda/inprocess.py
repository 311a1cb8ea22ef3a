"""The in-process lock step in one thread: the gateway and the logger run whenever the car waits.

``rda run --transport virtual`` in lock step (``--clock sync``) puts both nodes on python-can's
``virtual`` bus in this process. As threads, each period costs several hand-offs between them,
and one hand-off through a ``queue.Queue`` costs ~35-100 us on the project's machine: as much
as the two nodes' own work of a period (``rda bench``'s ``thread_round_trip_us`` and
``nodes_us_per_period``).

Here nothing runs in another thread. The car's bus is a :class:`PumpedBus`: before the car
would wait for a frame, it lets the gateway run (:class:`OneThreadLockStep`), which takes
every frame queued on its own ``virtual`` bus that its receive filter passes, through the steps
of its own lock-step loop (:meth:`GatewayNode.sync_received`, and :meth:`GatewayNode.sync_idle`
for its hellos before the first sync), and sends its answer. It pumps once for what the car
sent since the last pump, before looking at its own queue; with nothing sent, only until the
gateway's first sync: every empty ``recv`` it saves is a ``queue.Empty`` raised and caught
(fig10 in one process 2-3 % faster, paired, 2026-12-24).

The log is written as each frame is sent (:class:`TappedBus`), not by one more receiver on the
channel. In one thread the order in which frames are sent is the order in which every
receiver gets them, so the log holds the same frames in the same order; a receiver would have
cost each frame one more copy, a queue and a ``recv``: fig10 in one process ran at ~87x real
time with it and ~95x without (2026-12-24, paired). Each logged frame is a copy stamped as
python-can's ``virtual`` bus stamps what it delivers: the time it was sent, received.

So the frames, their order on the bus and every node's code are those of the threaded run;
only who waits for whom changes. The frames still travel between the nodes through python-can's
``virtual`` bus, as copies, one queue per node.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from copy import deepcopy
from typing import TYPE_CHECKING, Any

import can

from busnode.bus import receive_filters
from dbc.can_frame import CanFrame

if TYPE_CHECKING:
    from gateway.node import GatewayNode

__all__ = ["OneThreadLockStep", "PumpedBus", "TappedBus"]


class TappedBus(can.BusABC):
    """A participant's bus that hands every frame it has sent to ``on_sent``.

    ``inner`` is the participant's own bus (with its receive filters); this one sends through
    it and receives from it. ``on_sent`` gets the frame itself, after ``inner.send`` returned,
    and must not keep or change it. It does not own ``inner``: whoever opened it shuts it down.
    """

    def __init__(
        self, inner: can.BusABC, on_sent: Callable[[can.Message], None], **kwargs: Any
    ) -> None:
        super().__init__(channel=inner.channel_info, **kwargs)
        self.inner = inner
        self._on_sent = on_sent
        self.channel_info = f"{inner.channel_info}, tapped"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self._on_sent(msg)  # only once the bus took it

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout=timeout), True  # inner applied the filters


class PumpedBus(TappedBus):
    """A :class:`TappedBus` that runs ``pump`` before it would wait for a frame, once for what
    it sent since the last pump; with nothing sent, only while ``idle_pump()`` says the others
    have something to do on their own (the gateway's hellos before its first sync)."""

    def __init__(
        self,
        inner: can.BusABC,
        pump: Callable[[], None],
        on_sent: Callable[[can.Message], None],
        idle_pump: Callable[[], bool] = lambda: True,
        **kwargs: Any,
    ) -> None:
        super().__init__(inner, on_sent, **kwargs)
        self._pump = pump
        self._idle_pump = idle_pump
        self._sent = False  #: frames sent since the last pump
        self.channel_info = f"{inner.channel_info}, pumped"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        super().send(msg, timeout)
        self._sent = True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._sent:  # the others answer what this participant sent: let them, then read
            self._sent = False
            self._pump()
            return self.inner.recv(timeout=timeout), True
        msg = self.inner.recv(timeout=0.0)
        if msg is None and self._idle_pump():
            self._pump()
            msg = self.inner.recv(timeout=timeout)  # waits only when nobody answered
        elif msg is None and timeout:
            msg = self.inner.recv(timeout=timeout)
        return msg, True


class OneThreadLockStep:
    """The gateway's lock step, run by :meth:`pump` (the car's :class:`PumpedBus`), and the log.

    Parameters
    ----------
    gateway_receive_ids
        The gateway's receive filter (:func:`gateway.node.gateway_receive_ids`): its own bus
        is opened without one, so that an empty queue, not a filtered frame, ends a pump.
    listeners
        What every frame sent by either node goes to, in the order sent (the log writer, a
        progress listener): a copy stamped with the time it was sent, marked received.
    """

    def __init__(
        self, gateway_receive_ids: Sequence[int], listeners: Sequence[can.Listener]
    ) -> None:
        self._accept = frozenset(
            (f["can_id"], bool(f.get("extended"))) for f in receive_filters(gateway_receive_ids)
        )
        self._listeners = tuple(listeners)
        self._gateway: GatewayNode | None = None
        self._gateway_inner: can.BusABC | None = None
        self._pending: list[can.Message] = []
        self.running = False  #: is the gateway's lock step going on?

    def gateway_bus(self, inner: can.BusABC) -> TappedBus:
        """The gateway's bus: ``inner`` (opened without a receive filter), its sends logged."""
        self._gateway_inner = inner
        return TappedBus(inner, self.log)

    def car_bus(self, inner: can.BusABC) -> PumpedBus:
        """The car's bus: ``inner`` (with the car's receive filter), pumped, its sends logged."""
        return PumpedBus(inner, self.pump, self.log, self._gateway_idles)

    def _gateway_idles(self) -> bool:
        """Whether the gateway has something to do with nothing received: its hellos, until
        its first sync (:meth:`GatewayNode.sync_idle`)."""
        gateway = self._gateway
        return gateway is None or gateway.last_sync_cycle is None

    def attach(self, gateway: GatewayNode) -> None:
        """Start ``gateway``'s lock step; its bus must be :meth:`gateway_bus`'s."""
        if self._gateway_inner is None:
            raise RuntimeError("the gateway's bus must come from gateway_bus()")
        self._gateway = gateway
        gateway.need_bus()
        gateway.start_sync()
        self.running = True

    def log(self, msg: can.Message) -> None:
        """Hand a copy of the frame just sent to every listener."""
        # the codec's frames copy themselves directly: copy.deepcopy's own machinery (its memo,
        # its keep-alive list) cost as much again
        logged = msg.__deepcopy__(None) if isinstance(msg, CanFrame) else deepcopy(msg)
        logged.timestamp = time.time()  # as python-can's virtual bus stamps a delivered frame
        logged.is_rx = True
        for listener in self._listeners:
            listener.on_message_received(logged)

    def pump(self) -> None:
        """Let the gateway take what is queued for it, and answer."""
        gateway, bus = self._gateway, self._gateway_inner
        if gateway is None or bus is None or not self.running:
            return
        while self.running and (msg := bus.recv(timeout=0.0)) is not None:
            if (msg.arbitration_id, msg.is_extended_id) not in self._accept:
                continue  # what its receive filter would have dropped
            if not gateway.sync_received(msg, self._pending):
                self._stop()
        if self.running:
            gateway.sync_idle()
            if gateway.bus_lost is not None:
                self._stop()

    def finish(self) -> None:
        """The car is done: the gateway takes what is left and stops (its last words)."""
        self.pump()
        if self.running:
            self._stop()

    def _stop(self) -> None:
        self.running = False
        if self._gateway is not None:
            self._gateway.finish_sync()
