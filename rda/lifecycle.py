"""``gateway-kill`` and ``gateway-restart``: the gateway's process dies and comes back.

Two ways, one meaning ("the gateway stops answering at START, without last words; a fresh
gateway, with a fresh law and fresh input latches but the SecOC freshness of its file, starts
at END"):

* in process (``--transport virtual``): :class:`InProcessLifecycle`. The gateway's bus is
  wrapped; on the SimSync of the kill cycle it raises as a vanished bus does, so the node ends
  without sending anything more (as a SIGKILL). The new gateway is built when the old one is
  gone, on a bus opened at the start whose wrapper lets nothing through before the restart
  cycle (the process was not running), and it starts running when the vehicle has sent the
  SimSync before the restart cycle. Both happen on exact cycles: runs stay deterministic.
  While no gateway runs, the vehicle's wait for an answer is cut to :data:`DEAD_WAIT_S`.
* two processes (``remote``, ``socketcan``): :class:`ProcessLifecycle` SIGKILLs the gateway
  child when the orchestrator's logger sees the kill cycle's SimSync, and spawns a new one
  when it sees the restart cycle's. A child answers only once its Python is up, so the restart
  takes effect some cycles later than asked (the summary reports when it did).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Final

import can

from dbc.codec import Codec, SimSync
from dbc.lockstep import first_cycle_at

__all__ = ["DEAD_WAIT_S", "InProcessLifecycle", "ProcessLifecycle", "sync_cycle"]

#: the vehicle's wait for an answer [s, wall] while no gateway is running (in process)
DEAD_WAIT_S: Final = 0.002


def sync_cycle(msg: can.Message, codec: Codec, sync_id: int) -> int | None:
    """The cycle of a good SimSync, else None."""
    if msg.arbitration_id != sync_id or msg.is_extended_id:
        return None
    decoded = codec.decode(msg)
    if decoded is None or not decoded.ok or not isinstance(decoded.frame, SimSync):
        return None
    return decoded.frame.cycle


def _cycle_of(t_s: float | None, period_s: float) -> int | None:
    return None if t_s is None else first_cycle_at(t_s, period_s)


class _ProxyBus(can.BusABC):
    """A bus that passes everything to ``inner``; subclasses decide what gets through."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.channel_info = f"proxy of {inner.channel_info}"
        super().__init__(channel="proxy")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.inner.recv(timeout)

    def shutdown(self) -> None:
        super().shutdown()


class _GatewayPower(_ProxyBus):
    """The gateway's bus while its process lives: off before ``boot_cycle``, gone at
    ``kill_cycle`` (recv raises, as a bus that vanished does; nothing is sent after)."""

    def __init__(
        self,
        inner: can.BusABC,
        codec: Codec,
        boot_cycle: int | None,
        kill_cycle: int | None,
    ) -> None:
        super().__init__(inner)
        self.codec = codec
        self.sync_id = codec.frame_id(SimSync)
        self.booted = boot_cycle is None
        self.boot_cycle = boot_cycle
        self.kill_cycle = kill_cycle
        self.dead = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.dead:
            self.inner.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.dead:
            raise can.CanOperationError("gateway-kill: the process is gone")
        while True:
            msg = self.inner.recv(timeout)
            if msg is None:
                return None
            k = sync_cycle(msg, self.codec, self.sync_id)
            if not self.booted:  # not running yet: frames before the boot cycle are not seen
                if k is not None and self.boot_cycle is not None and k >= self.boot_cycle - 1:
                    self.booted = True
                continue
            if k is not None and self.kill_cycle is not None and k >= self.kill_cycle:
                self.dead = True
                raise can.CanOperationError("gateway-kill: the process is gone")
            return msg


class _VehicleWait(_ProxyBus):
    """The vehicle's bus: its waits are short in the cycles no gateway runs (saves wall time).

    It reads the cycle off the SimSync the vehicle sends, so the choice is exact."""

    def __init__(
        self, inner: can.BusABC, codec: Codec, kill_cycle: int, restart_cycle: int | None
    ) -> None:
        super().__init__(inner)
        self.codec = codec
        self.sync_id = codec.frame_id(SimSync)
        self.kill_cycle = kill_cycle
        self.restart_cycle = restart_cycle
        self.dead = False
        #: set when the vehicle has sent the SimSync before the restart cycle
        self.restart_due = threading.Event()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        k = sync_cycle(msg, self.codec, self.sync_id)
        if k is not None:
            self.dead = k >= self.kill_cycle and (
                self.restart_cycle is None or k < self.restart_cycle
            )
        self.inner.send(msg, timeout)
        if k is not None and self.restart_cycle is not None and k >= self.restart_cycle - 1:
            self.restart_due.set()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.dead and (timeout is None or timeout > DEAD_WAIT_S):
            timeout = DEAD_WAIT_S
        return self.inner.recv(timeout)


class InProcessLifecycle:
    """Kill and restart of the in-process gateway (see the module docstring).

    Parameters
    ----------
    kill_s, restart_s
        Simulated times of the kill and the restart (``restart_s`` None: none).
    codec, period_s
        The wire contract and the lock-step period.
    """

    def __init__(
        self, kill_s: float, restart_s: float | None, codec: Codec, period_s: float
    ) -> None:
        self.codec = codec
        kill_cycle = _cycle_of(kill_s, period_s)
        assert kill_cycle is not None
        self.kill_cycle = kill_cycle
        self.restart_cycle = _cycle_of(restart_s, period_s)
        self._restart_bus: _GatewayPower | None = None
        self._vehicle_bus: _VehicleWait | None = None
        self.gateways: list[Any] = []  #: every gateway node that ran, in order
        self._thread: threading.Thread | None = None

    def gateway_bus(self, bus: can.BusABC) -> can.BusABC:
        """Wrap the first gateway's bus: it dies on the kill cycle's SimSync."""
        return _GatewayPower(bus, self.codec, None, self.kill_cycle)

    def restart_bus(self, bus: can.BusABC) -> can.BusABC | None:
        """Wrap the bus the restarted gateway will use (opened at the start); None: none."""
        if self.restart_cycle is None:
            return None
        self._restart_bus = _GatewayPower(bus, self.codec, self.restart_cycle, None)
        return self._restart_bus

    def vehicle_bus(self, bus: can.BusABC) -> can.BusABC:
        self._vehicle_bus = _VehicleWait(bus, self.codec, self.kill_cycle, self.restart_cycle)
        return self._vehicle_bus

    def start(
        self, gateway: Any, stop: threading.Event, build_restart: Callable[[can.BusABC], Any]
    ) -> None:
        """Run ``gateway``; once it has died, build the new one with ``build_restart`` and
        run it (its bus lets nothing through before the restart cycle)."""
        self.gateways.append(gateway)

        def supervise() -> None:
            gateway.run(stop)
            if self._restart_bus is None or self._vehicle_bus is None:
                return
            new = build_restart(self._restart_bus)  # after the old one's last freshness
            due = self._vehicle_bus.restart_due
            while not due.wait(0.05):  # the process starts at the restart cycle
                if stop.is_set():
                    return
            self.gateways.append(new)
            new.run(stop)

        self._thread = threading.Thread(target=supervise, name="gateway-lifecycle")
        self._thread.start()

    def join(self, timeout_s: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)


class ProcessLifecycle(can.Listener):
    """Kill and restart of a gateway child process, on the SimSync frames the log bus sees.

    ``kill`` and ``restart`` are called from the logger's thread; the orchestrator's loop
    reads :attr:`killed` to tell a killed gateway from a crashed one.
    """

    def __init__(
        self,
        kill_s: float | None,
        restart_s: float | None,
        codec: Codec,
        period_s: float,
        kill: Callable[[], None],
        restart: Callable[[], None],
    ) -> None:
        self.codec = codec
        self.sync_id = codec.frame_id(SimSync)
        self.kill_cycle = _cycle_of(kill_s, period_s)
        self.restart_cycle = _cycle_of(restart_s, period_s)
        self._kill = kill
        self._restart = restart
        self.killed = threading.Event()
        self.restarted = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        k = sync_cycle(msg, self.codec, self.sync_id)
        if k is None:
            return
        if self.kill_cycle is not None and k >= self.kill_cycle and not self.killed.is_set():
            self.killed.set()
            self._kill()
        if (
            self.restart_cycle is not None
            and k >= self.restart_cycle
            and self.killed.is_set()
            and not self.restarted.is_set()
        ):
            self.restarted.set()
            self._restart()
