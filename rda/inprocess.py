"""The in-process lock step in one thread: the gateway and the logger run whenever the car waits.

``rda run --transport virtual`` in lock step (``--clock sync``) puts both nodes and the logger
on python-can's ``virtual`` bus in this process. As three threads, each period costs several
hand-offs between them, and one hand-off through a ``queue.Queue`` costs ~100 us on the
project's machine: more than the two nodes' own work of a period (``rda bench``'s
``thread_round_trip_us`` and ``nodes_us_per_period``).

Here nothing runs in another thread. The car's bus is a :class:`PumpedBus`: before the car
would wait for a frame, it lets the other participants run (:class:`OneThreadLockStep`):

* the gateway takes every frame queued on its own ``virtual`` bus that its receive filter
  passes, through the steps of its own lock-step loop (:meth:`GatewayNode.sync_received`, and
  :meth:`GatewayNode.sync_idle` for its hellos before the first sync), and sends its answer;
* the logger writes every frame queued on its bus.

So the frames, their order on the bus and every node's code are those of the threaded run;
only who waits for whom changes. The frames still travel through python-can's ``virtual``
bus, as copies, one queue per participant.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import can

from busnode.bus import receive_filters

if TYPE_CHECKING:
    from gateway.node import GatewayNode

__all__ = ["OneThreadLockStep", "PumpedBus"]


class PumpedBus(can.BusABC):
    """A participant's bus that runs ``pump`` before it would wait for a frame.

    ``inner`` is the participant's own bus (with its receive filters); this one sends through
    it, and receives from it after the pump. It does not own ``inner``: whoever opened it
    shuts it down.
    """

    def __init__(self, inner: can.BusABC, pump: Callable[[], None], **kwargs: Any) -> None:
        super().__init__(channel=inner.channel_info, **kwargs)
        self.inner = inner
        self._pump = pump
        self.channel_info = f"{inner.channel_info}, pumped"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout=0.0)
        if msg is None:
            self._pump()  # what the others had to do with what this participant sent
            msg = self.inner.recv(timeout=timeout)  # waits only when nobody answered
        return msg, True


class OneThreadLockStep:
    """The gateway's lock step and the logger, run by :meth:`pump` (the car's :class:`PumpedBus`).

    Parameters
    ----------
    gateway_receive_ids
        The gateway's receive filter (:func:`gateway.node.gateway_receive_ids`): its own bus
        is opened without one, so that an empty queue, not a filtered frame, ends a pump.
    log_bus
        The logger's bus, which receives every frame.
    listeners
        What every frame on ``log_bus`` goes to (the log writer, a progress listener).
    """

    def __init__(
        self,
        gateway_receive_ids: Sequence[int],
        log_bus: can.BusABC,
        listeners: Sequence[can.Listener],
    ) -> None:
        self._accept = frozenset(
            (f["can_id"], bool(f.get("extended"))) for f in receive_filters(gateway_receive_ids)
        )
        self._log_bus = log_bus
        self._listeners = tuple(listeners)
        self._gateway: GatewayNode | None = None
        self._pending: list[can.Message] = []
        self.running = False  #: is the gateway's lock step going on?

    def attach(self, gateway: GatewayNode) -> None:
        """Start ``gateway``'s lock step (on its own bus, opened without a receive filter)."""
        self._gateway = gateway
        gateway.need_bus()
        gateway.start_sync()
        self.running = True

    def pump(self) -> None:
        """Let the gateway take what is queued for it, then the logger."""
        gateway = self._gateway
        if gateway is not None and self.running:
            bus = gateway.need_bus()
            while self.running and (msg := bus.recv(timeout=0.0)) is not None:
                if (msg.arbitration_id, msg.is_extended_id) not in self._accept:
                    continue  # what its receive filter would have dropped
                if not gateway.sync_received(msg, self._pending):
                    self._stop()
            if self.running:
                gateway.sync_idle()
                if gateway.bus_lost is not None:
                    self._stop()
        self._log()

    def finish(self) -> None:
        """The car is done: the gateway takes what is left and stops, the log takes the rest."""
        self.pump()
        if self.running:
            self._stop()
        self._log()

    def _stop(self) -> None:
        self.running = False
        if self._gateway is not None:
            self._gateway.finish_sync()

    def _log(self) -> None:
        bus = self._log_bus
        while (msg := bus.recv(timeout=0.0)) is not None:
            for listener in self._listeners:
                listener.on_message_received(msg)
