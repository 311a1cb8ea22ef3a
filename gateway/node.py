"""The RDA gateway as a CAN node: inputs in, one control cycle, correction and status out.

The split follows openpilot's: :mod:`gateway.inputs` turns received frames into state
("CAN in -> state"), :meth:`GatewayNode.cycle` turns that state into this cycle's frames
("command -> frames out") and sends nothing itself, and the ``run_*`` loops do the bus I/O.
``cycle`` is what a replay calls, frame by frame, with the logged times.

Per cycle, with every required input fresh (SteeringAngle, CameraLane, VehicleSpeed,
ActuatorStatus; see :mod:`gateway.inputs`), the control law runs on exactly the latched values:
``law.step(y_la, delta_driver, delta_applied, speed, camera_age)``, the same call the offline
loop (:func:`rda.simulation.simulate`) makes, so a lock-step bus run reproduces it up to the CAN
quantisation. ``camera_age`` is the camera's own measurement age (``CAM_MeasurementAge``) plus
the time the gateway has held the frame. The mode is ACTIVE when the correction is non-zero,
STANDBY when it is zero. When any input is stale or invalid the mode is DEGRADED: the correction
is 0 with ``active=False`` and the law is reset, so its states cannot wind up on stale data. A
non-finite correction (a programming or design error) gives FAULT, handled the same way.

Clocks (``clock_mode``):

``wall``
    :meth:`GatewayNode.run_wall`: a :class:`gateway.ratekeeper.RateKeeper` on absolute
    deadlines. Each cycle drains the bus (``recv(timeout=0)``), runs, sends. A missed deadline
    is skipped and counted (never a burst), and shows in GatewayStatus.
``sync``
    :meth:`GatewayNode.run_sync`, lock step with the vehicle simulator. The simulator sends the
    inputs of cycle ``k`` and then ``SimSync(cycle=k)``; on that sync the gateway latches the
    inputs received since the previous sync at time ``k * period``, runs the cycle with
    ``now = k * period`` and sends its correction right away. Until the first sync arrives the
    gateway announces itself with a GatewayStatus every status cycle (100 ms on its clock), so a
    simulator can wait for it before cycle 0.

On stop (the event, or ``duration_s`` of node time) the gateway sends a last zero correction
(``active=False``) and a GatewayStatus with mode OFF. The bus belongs to whoever opened it: the
node never shuts it down. A bus that is lost (a remote hub gone, a SocketCAN interface down)
ends the loop with :attr:`GatewayNode.bus_lost` set, never an exception.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable
from typing import Any, Final, Literal

import can

from dbc.codec import (
    Codec,
    Decoded,
    Faults,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
)
from dbc.e2e import Counter, E2EReceiver, E2EStatus
from gateway.clock import Clock
from gateway.control_law import ControlLaw
from gateway.inputs import INPUT_TYPES, GatewayInputs
from gateway.ratekeeper import RateKeeper
from rda.errors import UsageError

__all__ = [
    "BUS_LOST_ERRORS",
    "ClockMode",
    "GatewayNode",
    "gateway_receive_ids",
]

ClockMode = Literal["wall", "sync"]

_OVERRUN: Final = int(Faults.OVERRUN)
_E2E_ERROR: Final = int(Faults.E2E_ERROR)
_MAX_OVERRUN_COUNT: Final = 65535  # GWS_OverrunCount saturates here (16 bits)
_MAX_DRAIN: Final = 1000  # frames read per wall-mode cycle at most: a flood cannot stall the loop
_TIME_EPS_S: Final = 1e-9


def _bus_lost_errors() -> tuple[type[BaseException], ...]:
    """What a bus raises when it is gone: OSError (BrokenPipeError from a remote bus whose hub
    died, ENETDOWN on SocketCAN) and python-can-remote's WebsocketClosed, a plain Exception."""
    errors: list[type[BaseException]] = [OSError]
    try:
        from can_remote.websocket import WebsocketClosed
    except ImportError:  # pragma: no cover - python-can-remote is a dependency
        pass
    else:
        errors.append(WebsocketClosed)
    return tuple(errors)


#: exceptions that mean "the bus is gone" from ``send``; ``recv`` adds :class:`can.CanError`
BUS_LOST_ERRORS: Final[tuple[type[BaseException], ...]] = _bus_lost_errors()
_RECV_LOST_ERRORS: Final[tuple[type[BaseException], ...]] = (*BUS_LOST_ERRORS, can.CanError)


def gateway_receive_ids(codec: Codec) -> list[int]:
    """The IDs the gateway reads: its four inputs and SimSync (the bus's receive filter)."""
    return [codec.frame_id(t) for t in (*INPUT_TYPES, SimSync)]


def describe_bus_error(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class GatewayNode:
    """The gateway ECU on a CAN bus.

    Parameters
    ----------
    bus
        An open bus (see :func:`gateway_receive_ids` for its filter), or None to use only
        :meth:`on_frame` and :meth:`cycle` (a replay).
    codec
        The wire contract.
    law
        The control law; its state is the gateway's.
    clock
        Wall-mode timing, and receive times of frames given without one.
    period_s
        The cycle period; the controller bank's sample time by default.
    status_every
        A GatewayStatus goes out with every ``status_every``-th correction (10: 100 ms, its DBC
        cycle time).
    clock_mode
        Which loop :meth:`run` runs: ``"wall"`` or ``"sync"``.
    duration_s
        Stop after this much node time (None: run until the stop event).
    recv_timeout_s
        How long one blocking ``recv`` waits in sync mode before the stop event is checked.
    inputs
        The input latches (a default :class:`GatewayInputs` of ``codec``).
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        codec: Codec,
        law: ControlLaw,
        clock: Clock,
        *,
        period_s: float | None = None,
        status_every: int = 10,
        clock_mode: ClockMode = "wall",
        duration_s: float | None = None,
        recv_timeout_s: float = 0.05,
        inputs: GatewayInputs | None = None,
    ) -> None:
        period = law.dt_s if period_s is None else period_s
        if not (math.isfinite(period) and period > 0):
            raise UsageError(f"expected a gateway period > 0 s, but got {period!r}")
        if status_every < 1:
            raise UsageError(f"expected status_every >= 1, but got {status_every}")
        if clock_mode not in ("wall", "sync"):
            raise UsageError(f"expected clock_mode 'wall' or 'sync', but got {clock_mode!r}")
        if duration_s is not None and not duration_s > 0:
            raise UsageError(f"expected a duration > 0 s, but got {duration_s!r}")
        self.bus = bus
        self.codec = codec
        self.law = law
        self.clock = clock
        self.period_s = float(period)
        self.status_every = status_every
        self.clock_mode: ClockMode = clock_mode
        self.duration_s = duration_s
        self.recv_timeout_s = recv_timeout_s
        self.inputs = inputs or GatewayInputs(codec)
        self._sync_rx = E2EReceiver()
        self._sync_id = codec.frame_id(SimSync)
        self._counters = {GatewayCorrection: Counter(), GatewayStatus: Counter()}
        self._names = {codec.frame_id(t): t.__name__ for t in (*INPUT_TYPES, SimSync)}
        self._names.update({codec.frame_id(t): t.__name__ for t in self._counters})
        #: state, all of it data: read it, or take :meth:`stats`
        self.mode = GatewayMode.OFF
        self.cycles = 0
        self.overruns = 0
        self.last_correction_rad = 0.0
        self.bus_lost: str | None = None
        self.sent: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.unknown_received = 0
        self.send_errors = 0
        self.sync_counts: dict[E2EStatus, int] = dict.fromkeys(E2EStatus, 0)
        self.mode_cycles: dict[GatewayMode, int] = dict.fromkeys(GatewayMode, 0)
        self.last_sync_cycle: int | None = None
        self._overruns_at_status = 0
        self._e2e_errors_at_status = 0

    # ------------------------------------------------------------------- CAN in
    def on_frame(self, msg: can.Message, t_s: float | None = None) -> Decoded | None:
        """Decode one received frame and latch it if it is an input; never raises on bus data.

        ``t_s`` is its receive time in the node's time base (the clock's time if None).
        Unknown IDs are counted and ignored (None). A SimSync is decoded, not acted on:
        the sync loop does that.
        """
        decoded = self.codec.decode(msg)
        if decoded is None:
            self.unknown_received += 1
            return None
        name = decoded.frame_type.__name__
        self.received[name] = self.received.get(name, 0) + 1
        if decoded.frame_type is not SimSync:
            self.inputs.update(decoded, self.clock.monotonic() if t_s is None else t_s)
        return decoded

    # -------------------------------------------------------- command -> frames
    def cycle(self, now_s: float) -> list[can.Message]:
        """Run one control cycle at node time ``now_s``; return the frames to send.

        Always a GatewayCorrection; a GatewayStatus too on every ``status_every``-th cycle
        (the first cycle included). Sends nothing: the caller does.
        """
        inputs = self.inputs
        camera, steering = inputs.camera, inputs.steering
        speed, actuator = inputs.speed, inputs.actuator
        if (
            inputs.all_fresh(now_s)
            and camera is not None
            and steering is not None
            and speed is not None
            and actuator is not None
        ):
            step = self.law.step(
                camera.y_la_m,
                steering.delta_driver_rad,
                actuator.delta_applied_rad,
                speed.speed_mps,
                inputs.camera_age_s(now_s),
            )
            correction = float(step)  # the law is scalar (n=None): a float
            if math.isfinite(correction):
                mode = GatewayMode.ACTIVE if correction != 0.0 else GatewayMode.STANDBY
            else:
                mode = GatewayMode.FAULT
        else:
            mode = GatewayMode.DEGRADED
        if mode is GatewayMode.DEGRADED or mode is GatewayMode.FAULT:
            self.law.reset()
            correction = 0.0
        self.mode = mode
        self.mode_cycles[mode] += 1
        self.last_correction_rad = correction
        active = mode is GatewayMode.ACTIVE or mode is GatewayMode.STANDBY
        frames = [self._encode(GatewayCorrection(correction, active, self._answering))]
        if self.cycles % self.status_every == 0:
            frames.append(self.status_frame(now_s))
        self.cycles += 1
        return frames

    def status_frame(self, now_s: float, mode: GatewayMode | None = None) -> can.Message:
        """A GatewayStatus for now: mode, faults, overrun count, the DDE estimate y_la_d_hat.

        ``E2E_ERROR`` and ``OVERRUN`` are set when any happened since the previous status.
        """
        bits = self.inputs.fault_bits(now_s)
        e2e_errors = self.inputs.e2e_errors + self._sync_errors()
        if e2e_errors > self._e2e_errors_at_status:
            bits |= _E2E_ERROR
        if self.overruns > self._overruns_at_status:
            bits |= _OVERRUN
        self._e2e_errors_at_status = e2e_errors
        self._overruns_at_status = self.overruns
        estimate = float(self.law.y_la_desired_est_m[0])
        status = GatewayStatus(
            self.mode if mode is None else mode,
            Faults(bits),
            min(self.overruns, _MAX_OVERRUN_COUNT),
            estimate if math.isfinite(estimate) else 0.0,
        )
        return self._encode(status)

    def shutdown_frames(self, now_s: float) -> list[can.Message]:
        """The last words: a zero correction with ``active=False`` and a status with mode OFF."""
        self.law.reset()
        self.mode = GatewayMode.OFF
        self.last_correction_rad = 0.0
        return [
            self._encode(GatewayCorrection(0.0, False, self._answering)),
            self.status_frame(now_s, GatewayMode.OFF),
        ]

    @property
    def _answering(self) -> int:
        """The SimSync cycle (mod 256) a correction now answers; 0 in real time."""
        return (self.last_sync_cycle or 0) % 256

    def _encode(self, frame: GatewayCorrection | GatewayStatus) -> can.Message:
        return self.codec.encode(frame, self._counters[type(frame)].next())

    def _sync_errors(self) -> int:
        counts = self.sync_counts
        return sum(n for status, n in counts.items() if status is not E2EStatus.OK)

    # ------------------------------------------------------------------ the loops
    def run(self, stop: threading.Event) -> None:
        """Run the loop of :attr:`clock_mode` until ``stop``, ``duration_s`` or a lost bus."""
        if self.clock_mode == "sync":
            self.run_sync(stop)
        else:
            self.run_wall(stop)

    def run_wall(self, stop: threading.Event) -> None:
        """Real time: a cycle every ``period_s`` on absolute deadlines of :attr:`clock`."""
        bus = self._need_bus()
        clock = self.clock
        keeper = RateKeeper(self.period_s, clock)
        t0_s = keeper.t0_s
        now_s = t0_s
        try:
            while not stop.is_set():
                for _ in range(_MAX_DRAIN):
                    msg = bus.recv(timeout=0.0)
                    if msg is None:
                        break
                    self.on_frame(msg)
                now_s = clock.monotonic()
                if self.duration_s is not None and now_s - t0_s >= self.duration_s - _TIME_EPS_S:
                    break
                self._send(self.cycle(now_s))
                if self.bus_lost is not None:
                    return
                keeper.wait()
                self.overruns = keeper.overruns
        except _RECV_LOST_ERRORS as exc:
            self.bus_lost = describe_bus_error(exc)
        finally:
            self._finish(now_s)

    def run_sync(self, stop: threading.Event) -> None:
        """Lock step: one cycle per SimSync, at ``now = cycle * period`` (simulation time)."""
        bus = self._need_bus()
        clock = self.clock
        pending: list[can.Message] = []
        hello_period_s = self.status_every * self.period_s
        next_hello_s = clock.monotonic()
        now_s = 0.0
        try:
            while not stop.is_set():
                if self.last_sync_cycle is None and clock.monotonic() >= next_hello_s:
                    self._send([self.status_frame(0.0)])  # "here I am", until the first sync
                    next_hello_s += hello_period_s
                if self.bus_lost is not None:
                    return
                msg = bus.recv(timeout=self.recv_timeout_s)
                if msg is None:
                    continue
                out = self.on_sync_stream(msg, pending)
                if out is None:
                    continue
                assert self.last_sync_cycle is not None
                k = self.last_sync_cycle
                now_s = k * self.period_s
                self._send(out)
                if self.bus_lost is not None:
                    return
                end_s = (k + 1) * self.period_s
                if self.duration_s is not None and end_s >= self.duration_s - _TIME_EPS_S:
                    break
        except _RECV_LOST_ERRORS as exc:
            self.bus_lost = describe_bus_error(exc)
        finally:
            self._finish(now_s)

    def on_sync_stream(
        self, msg: can.Message, pending: list[can.Message]
    ) -> list[can.Message] | None:
        """Lock step, one received frame at a time: what :meth:`run_sync` and a replay do.

        Frames before a SimSync wait in ``pending`` and are latched at that sync's time; a
        usable SimSync runs one cycle and returns its frames to send. Anything else: None.
        """
        if msg.arbitration_id != self._sync_id or msg.is_extended_id:
            pending.append(msg)  # latched at the time of the sync that follows
            return None
        k = self._accept_sync(msg)
        if k is None:
            return None
        now_s = k * self.period_s
        for early in pending:
            self.on_frame(early, now_s)
        pending.clear()
        return self.cycle(now_s)

    def _accept_sync(self, msg: can.Message) -> int | None:
        """The cycle number of a usable SimSync, else None (counted either way).

        A counter jump (WRONG_SEQUENCE: syncs were lost) still runs the cycle: the cycle
        number is in the payload. A repeated counter, a bad CRC or length does not.
        """
        decoded = self.on_frame(msg)
        if decoded is None:
            return None
        status = self._sync_rx.check(decoded)
        frame = decoded.frame
        if status is E2EStatus.OK and not isinstance(frame, SimSync):
            status = E2EStatus.LENGTH_ERROR
        self.sync_counts[status] += 1
        if status not in (E2EStatus.OK, E2EStatus.WRONG_SEQUENCE) or not isinstance(frame, SimSync):
            return None
        if self.last_sync_cycle is not None and frame.cycle <= self.last_sync_cycle:
            # The simulator started over: forget the old run's inputs and the law's state.
            self.inputs.reset()
            self.law.reset()
        self.last_sync_cycle = frame.cycle
        return frame.cycle

    def _need_bus(self) -> can.BusABC:
        if self.bus is None:
            raise UsageError("this GatewayNode has no bus: it can only replay (on_frame/cycle)")
        return self.bus

    def _send(self, frames: Iterable[can.Message]) -> None:
        bus = self._need_bus()
        for msg in frames:
            try:
                bus.send(msg)
            except BUS_LOST_ERRORS as exc:
                self.bus_lost = describe_bus_error(exc)
                return
            except can.CanError:
                self.send_errors += 1  # e.g. a full transmit queue: that frame is lost
                continue
            name = self._names.get(msg.arbitration_id, hex(msg.arbitration_id))
            self.sent[name] = self.sent.get(name, 0) + 1

    def _finish(self, now_s: float) -> None:
        if self.bus_lost is None:
            self._send(self.shutdown_frames(now_s))
        else:
            self.mode = GatewayMode.OFF

    # ---------------------------------------------------------------------- stats
    def stats(self) -> dict[str, Any]:
        """Counters of the run so far, as plain JSON-able data."""
        e2e = self.inputs.counts()
        e2e[SimSync.__name__] = {status.value: n for status, n in self.sync_counts.items()}
        ids: dict[str, int] = {}
        for frame_type in (*INPUT_TYPES, SimSync, GatewayCorrection, GatewayStatus):
            ids[frame_type.__name__] = self.codec.frame_id(frame_type)
        return {
            "node": "gateway",
            "clock": self.clock_mode,
            "method": self.law.config.method.value,
            "period_s": self.period_s,
            "cycles": self.cycles,
            "mode_cycles": {m.name: n for m, n in self.mode_cycles.items()},
            "overruns": self.overruns,
            "sent": dict(self.sent),
            "received": dict(self.received),
            "unknown_received": self.unknown_received,
            "send_errors": self.send_errors,
            "e2e": e2e,
            "last_sync_cycle": self.last_sync_cycle,
            "bus_lost": self.bus_lost,
            "frame_ids": ids,
        }
