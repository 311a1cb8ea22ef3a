"""The RDA gateway as a CAN node: inputs in, one control cycle, correction and status out.

The split follows openpilot's: :mod:`gateway.inputs` turns received frames into state
("CAN in -> state"), :meth:`GatewayNode.cycle` turns that state into this cycle's frames
("command -> frames out") and sends nothing itself, and the ``run_*`` loops do the bus I/O.
``cycle`` is what a replay calls, frame by frame, with the logged times.

Per cycle, :meth:`GatewayNode.cycle` runs :class:`gateway.ecu.GatewayEcu`: the inputs' E2E
state machines and plausibility, the control law on exactly the latched values
(``law.step(y_la, delta_driver, delta_applied, speed, camera_age)``), the mode machine of
:mod:`gateway.modes` and the limits of :mod:`gateway.limits`: the same object the offline loop
(:func:`rda.simulation.simulate`) steps, so a lock-step bus run reproduces it up to the CAN
quantisation. ``camera_age`` is the camera's own measurement age (``CAM_MeasurementAge``) plus
the time the gateway has held the frame. GatewayStatus carries the mode and its reason code.

Clocks (``clock_mode``):

``wall``
    :meth:`GatewayNode.run_wall`: a :class:`timing.ratekeeper.RateKeeper` on absolute
    deadlines. Each cycle drains the bus (``recv(timeout=0)``), runs, sends. A missed deadline
    is skipped and counted (never a burst), and shows in GatewayStatus. More than 20 cycles
    skipped within 100 (:mod:`gateway.deadlines`) are an internal fault: FAULT until they have
    left the window, then a restart through INIT.
``sync``
    :meth:`GatewayNode.run_sync`, lock step with the vehicle simulator. The simulator sends the
    inputs of cycle ``k`` and then ``SimSync(cycle=k)``; on that sync the gateway latches the
    inputs received since the previous sync at time ``k * period``, runs the cycle with
    ``now = k * period`` and sends its correction right away. Until the first sync arrives the
    gateway announces itself with a GatewayStatus every status cycle (100 ms on its clock), so a
    simulator can wait for it before cycle 0.
    An injected stall (``stalls``, ``rda run --inject gateway-stall``) skips the cycles of
    its window: the gateway reads and answers nothing, then takes what queued at the cycle it
    resumes, and its deadline supervision counts the skipped cycles as the wall loop's would.

On stop the gateway sends a last zero correction (``active=False``) and a GatewayStatus with
mode OFF. Stopped by the event (SIGINT, SIGTERM) in wall mode while it corrects, it first
fades its correction out: it keeps cycling, switched off (the mode machine's OFF, which ramps
to zero at the rate limit like every mode but ACTIVE, ``GWC_Active`` still 1), until the output
is zero or ``stop_fade_s`` has passed; only then does it release the wheel. At the end of
``duration_s``, and in sync mode (no SimSync, no cycle), the release comes at once and the
actuator ramps to zero at its own rate. The bus belongs to whoever opened it: the
node never shuts it down. A bus that is lost (a remote hub gone, a SocketCAN interface down)
ends the loop with :attr:`GatewayNode.bus_lost` set, never an exception.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import can

from busnode.base import CanNode, ClockMode
from dbc.codec import (
    Codec,
    Decoded,
    Faults,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    ModeReason,
    SimSync,
)
from dbc.e2e import Counter, E2EReceiver, E2EStatus
from dbc.freshness import FreshnessFile
from dbc.lockstep import Stalls, wire_cycle
from dbc.secoc import AUTHENTIC_LENGTH, Authenticator, SecOCSender, load_key
from gateway.control_law import ControlLaw
from gateway.controller import ControllerBank
from gateway.deadlines import DeadlineMonitor
from gateway.ecu import GatewayEcu
from gateway.inputs import INPUT_TYPES, GatewayInputs
from gateway.modes import DEFAULT_MODE_CONFIG, ModeConfig
from rda_base.errors import ConfigError
from timing.clock import Clock
from timing.ratekeeper import RateKeeper

__all__ = [
    "GatewayNode",
    "build_gateway",
    "gateway_receive_ids",
]

_OVERRUN: Final = int(Faults.OVERRUN)
_E2E_ERROR: Final = int(Faults.E2E_ERROR)
_MAX_OVERRUN_COUNT: Final = 65535  # GWS_OverrunCount saturates here (16 bits)
_TIME_EPS_S: Final = 1e-9


def gateway_receive_ids(codec: Codec) -> list[int]:
    """The IDs the gateway reads: its four inputs and SimSync (the bus's receive filter)."""
    return [codec.frame_id(t) for t in (*INPUT_TYPES, SimSync)]


class GatewayNode(CanNode):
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
        A GatewayStatus goes out with every ``status_every``-th correction, and in between on a
        change of the mode or its reason (the DBC's ``CyclicAndSpontanWithDelay``), at most
        one such per ``status_gap`` cycles. None: GatewayStatus's GenMsgCycleTime over the
        period (10: 100 ms).
    status_gap
        The fewest cycles between a spontaneous GatewayStatus and the status before it; a
        change within it goes out when the gap is over. None: GatewayStatus's GenMsgDelayTime
        over the period (2: 20 ms), at least 1.
    clock_mode
        Which loop :meth:`run` runs: ``"wall"`` or ``"sync"``.
    duration_s
        Stop after this much node time (None: run until the stop event).
    recv_timeout_s
        How long one blocking ``recv`` waits in sync mode before the stop event is checked:
        how long a SIGTERM may wait for the gateway's last words (a signal handler only sets
        the event; the interrupted ``recv`` goes on waiting).
    inputs
        The input latches (a default :class:`GatewayInputs` of ``codec``).
    stop_fade_s
        Wall mode, stopped by the event: how long the gateway may fade its correction out
        before it releases the wheel [s]. 0 releases at once.
    deadlines
        The supervision of the cycle's deadlines (:mod:`gateway.deadlines`), whose fault is
        the mode machine's internal fault. A default :class:`DeadlineMonitor`. Wall mode tells
        it the cycles each wait skipped; lock step, the cycles of an injected stall.
    stalls
        Lock step: windows ``[START, END)`` of simulated time [s] over which the gateway is
        stalled (``rda run --inject gateway-stall``, :class:`dbc.lockstep.Stalls`), as a
        process stopped and continued: it reads and sends nothing, then takes everything that
        queued, latched at the time it resumes, and its deadline supervision is told the
        cycles it skipped.
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        codec: Codec,
        law: ControlLaw,
        clock: Clock,
        *,
        period_s: float | None = None,
        status_every: int | None = None,
        status_gap: int | None = None,
        clock_mode: ClockMode = "wall",
        duration_s: float | None = None,
        recv_timeout_s: float = 0.01,
        inputs: GatewayInputs | None = None,
        secoc: SecOCSender | None = None,
        freshness_file: FreshnessFile | None = None,
        mode_config: ModeConfig = DEFAULT_MODE_CONFIG,
        stop_fade_s: float = 2.0,
        deadlines: DeadlineMonitor | None = None,
        stalls: Sequence[tuple[float, float]] = (),
    ) -> None:
        period = law.dt_s if period_s is None else period_s
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"expected a gateway period > 0 s, but got {period!r}")
        if status_every is None:
            status_every = round(codec.cycle_time_s(GatewayStatus) / period)
        if status_gap is None:
            status_gap = max(1, round(codec.delay_time_s(GatewayStatus) / period))
        if status_every < 1:
            raise ValueError(f"expected status_every >= 1, but got {status_every}")
        if status_gap < 1:
            raise ValueError(f"expected status_gap >= 1, but got {status_gap}")
        if clock_mode not in ("wall", "sync"):
            raise ValueError(f"expected clock_mode 'wall' or 'sync', but got {clock_mode!r}")
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"expected a duration > 0 s, but got {duration_s!r}")
        if not (math.isfinite(stop_fade_s) and stop_fade_s >= 0):
            raise ValueError(f"expected stop_fade_s >= 0 s, but got {stop_fade_s!r}")
        if stalls and clock_mode != "sync":
            raise ValueError("expected stalls only in lock step (clock_mode 'sync')")
        names = {codec.frame_id(t): t.__name__ for t in (GatewayCorrection, GatewayStatus)}
        super().__init__(bus, names)
        self.codec = codec
        self.law = law
        self.clock = clock
        self.period_s = float(period)
        self.status_every = status_every
        self.status_gap = status_gap
        #: the mode and reason the last GatewayStatus carried, and the cycle it went out in
        self._status_mode_reason: tuple[GatewayMode, ModeReason] | None = None
        self._status_cycle = -(1 << 30)
        #: spontaneous GatewayStatus frames (a mode or reason change between the cyclic ones)
        self.spontaneous_statuses = 0
        self.clock_mode: ClockMode = clock_mode
        self.duration_s = duration_s
        self.recv_timeout_s = recv_timeout_s
        self.stop_fade_s = float(stop_fade_s)
        #: cycles run after the stop event, fading the correction out (wall mode)
        self.fade_cycles = 0
        self.inputs = inputs or GatewayInputs(codec)
        #: inputs -> law -> mode machine -> limits: what the offline loop runs too
        self.ecu = GatewayEcu(law, self.inputs, mode_config)
        #: too many skipped cycles (missed deadlines; in lock step, a stall's) are an internal
        #: fault (FAULT while they last)
        self.deadlines = deadlines or DeadlineMonitor()
        #: lock step: the injected stalls, and the cycles skipped since the last cycle run
        self.stalls = Stalls(stalls, period)
        self.stalled_cycles = 0
        self._skipped = 0
        #: the time of the last cycle run: how long the commands stopped (a stall, skipped
        #: cycles) is what the next one measures from it
        self._last_cycle_s: float | None = None
        #: signs every GatewayCorrection (SecOC); the key comes from the environment if None
        self.secoc = secoc or SecOCSender(Authenticator(load_key()))
        self._freshness_file = freshness_file
        if freshness_file is not None:
            self.secoc.freshness = max(self.secoc.freshness, freshness_file.start)
        self._secured = codec.secured(GatewayCorrection)
        self._sync_rx = E2EReceiver()
        self._sync_id = codec.frame_id(SimSync)
        self._counters = {GatewayCorrection: Counter(), GatewayStatus: Counter()}
        #: state, all of it data: read it, or take :meth:`stats`
        self.mode = GatewayMode.OFF
        self.reason = ModeReason.DISABLED
        self.limited_cycles = 0  #: cycles whose output differs from the law's request
        self.correcting_cycles = 0  #: cycles that sent a non-zero correction, active
        self.max_abs_correction_rad = 0.0
        self.cycles = 0
        self.overruns = 0
        self.deadline_fault_cycles = 0  #: cycles run with the deadline supervision's fault
        self.last_correction_rad = 0.0
        self.unknown_received = 0
        self.sync_counts: dict[E2EStatus, int] = dict.fromkeys(E2EStatus, 0)
        self.mode_cycles: dict[GatewayMode, int] = dict.fromkeys(GatewayMode, 0)
        self.last_sync_cycle: int | None = None
        self._next_hello_s = 0.0  #: lock step: when the next hello is due (before the first sync)
        self._sync_now_s = 0.0  #: lock step: the time of the last cycle run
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
        self.count_received(decoded.frame_type.__name__)
        if decoded.frame_type is not SimSync:
            self.inputs.update(decoded, self.clock.monotonic() if t_s is None else t_s)
        return decoded

    # -------------------------------------------------------- command -> frames
    def cycle(self, now_s: float, *, enabled: bool = True) -> list[can.Message]:
        """Run one control cycle at node time ``now_s``; return the frames to send.

        Always a GatewayCorrection, first; a GatewayStatus too on every ``status_every``-th cycle
        (the first cycle included), and on a cycle whose mode or reason differs from the last
        status's, once ``status_gap`` cycles have passed since it. Sends nothing: the caller
        does. ``enabled=False`` is the
        driver's (or the ignition's) switch off: the mode machine goes OFF and fades out.
        """
        deadline_fault = self.deadlines.faulted
        self.deadline_fault_cycles += deadline_fault
        last_s = self._last_cycle_s
        gap_s = now_s - last_s if last_s is not None else 0.0  # since the previous command
        self._last_cycle_s = now_s
        out = self.ecu.cycle(now_s, enabled=enabled, internal_fault=deadline_fault, gap_s=gap_s)
        mode, correction = out.mode, out.correction_rad
        self.mode = mode
        self.reason = out.reason
        self.mode_cycles[mode] += 1
        self.limited_cycles += out.limited
        self.correcting_cycles += out.active and correction != 0.0
        self.max_abs_correction_rad = max(self.max_abs_correction_rad, abs(correction))
        self.last_correction_rad = correction
        active = out.active
        frames = [self._encode(GatewayCorrection(correction, active, self._answering))]
        k = self.cycles
        if k % self.status_every == 0:
            frames.append(self.status_frame(now_s))
        elif (
            self._status_mode_reason != (mode, out.reason)
            and k - self._status_cycle >= self.status_gap
        ):
            frames.append(self.status_frame(now_s))
            self.spontaneous_statuses += 1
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
        estimate = float(self.law.y_la_desired_est_m)
        status = GatewayStatus(
            self.mode if mode is None else mode,
            Faults(bits),
            min(self.overruns, _MAX_OVERRUN_COUNT),
            estimate if math.isfinite(estimate) else 0.0,
            ModeReason.DISABLED if mode is GatewayMode.OFF else self.reason,
        )
        self._status_mode_reason = (status.mode, status.reason)
        self._status_cycle = self.cycles
        return self._encode(status)

    def shutdown_frames(self, now_s: float) -> list[can.Message]:
        """The last words: a zero correction with ``active=False`` and a status with mode OFF."""
        self.ecu.switch_off()
        self.mode = GatewayMode.OFF
        self.reason = ModeReason.DISABLED
        self.last_correction_rad = 0.0
        return [
            self._encode(GatewayCorrection(0.0, False, self._answering)),
            self.status_frame(now_s, GatewayMode.OFF),
        ]

    @property
    def _answering(self) -> int:
        """The SimSync cycle (mod 256) a correction now answers; 0 in real time."""
        return wire_cycle(self.last_sync_cycle or 0)

    def start_status_counter(self, counter: int) -> None:
        """The E2E alive counter (0..15) of the next GatewayStatus. A replay starts its gateway
        where the log's first status says the logged one stood: a logger started after the
        first hellos (each advances the counter) has missed them."""
        self._counters[GatewayStatus] = Counter(counter)

    def _encode(self, frame: GatewayCorrection | GatewayStatus) -> can.Message:
        msg = self.codec.encode(frame, self._counters[type(frame)].next())
        if self._secured and type(frame) is GatewayCorrection:
            msg.data = self.secoc.secure(msg.data[:AUTHENTIC_LENGTH])
            if self._freshness_file is not None:  # before the frame goes out: never reused
                self._freshness_file.save(self.secoc.freshness)
        return msg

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
        self.need_bus()
        clock = self.clock
        keeper = RateKeeper(self.period_s, clock)
        t0_s = keeper.t0_s
        now_s = t0_s
        try:
            while not stop.is_set():
                self.drain(self.on_frame)
                now_s = clock.monotonic()
                if self.duration_s is not None and now_s - t0_s >= self.duration_s - _TIME_EPS_S:
                    break
                self.send(self.cycle(now_s))
                if self.bus_lost is not None:
                    return
                self._wait(keeper)
            if stop.is_set():
                now_s = self._fade_out(keeper, now_s)
        except self.recv_lost_errors as exc:
            self.lost(exc)
        finally:
            self._finish(now_s)

    def _wait(self, keeper: RateKeeper) -> None:
        """Until the next deadline; what it skipped goes to the deadline supervision."""
        keeper.wait()
        self.overruns = keeper.overruns
        self.deadlines.record(keeper.missed)

    def _fade_out(self, keeper: RateKeeper, now_s: float) -> float:
        """Stopped while correcting: cycle switched off until the output is zero (at most
        ``stop_fade_s``); the time of the last cycle."""
        clock = self.clock
        end_s = clock.monotonic() + self.stop_fade_s
        last = self.ecu.last
        while last is not None and last.active and last.correction_rad != 0.0:
            if clock.monotonic() >= end_s - _TIME_EPS_S:
                break
            self.drain(self.on_frame)
            now_s = clock.monotonic()
            self.send(self.cycle(now_s, enabled=False))
            self.fade_cycles += 1
            if self.bus_lost is not None:
                break
            self._wait(keeper)
            last = self.ecu.last
        return now_s

    def run_sync(self, stop: threading.Event) -> None:
        """Lock step: one cycle per SimSync, at ``now = cycle * period`` (simulation time)."""
        bus = self.need_bus()
        clock = self.clock
        pending: list[can.Message] = []
        self.start_sync()
        try:
            while not stop.is_set():
                timeout_s = self.recv_timeout_s
                if self.last_sync_cycle is None:  # until the first sync: a hello when due
                    timeout_s = min(timeout_s, max(0.0, self._next_hello_s - clock.monotonic()))
                msg = bus.recv(timeout=timeout_s)
                if msg is None:
                    self.sync_idle()
                    if self.bus_lost is not None:
                        return
                    continue
                if not self.sync_received(msg, pending):
                    break
        except self.recv_lost_errors as exc:
            self.lost(exc)
        finally:
            self.finish_sync()

    # The lock step in steps: :meth:`run_sync` drives them from its own blocking loop, and an
    # in-process run (:mod:`rda.inprocess`) from the car's, whenever the car waits.
    def start_sync(self) -> None:
        """Before the lock step's first frame: the first hello is due now."""
        self._next_hello_s = self.clock.monotonic()
        self._sync_now_s = 0.0

    def sync_idle(self) -> None:
        """Nothing received: until the first sync, a hello ("here I am") when one is due.

        Only when nothing is waiting: a hello never follows a SimSync(0) already queued.
        """
        if self.last_sync_cycle is None and self.clock.monotonic() >= self._next_hello_s:
            self.send([self.status_frame(0.0)])
            self._next_hello_s += self.status_every * self.period_s

    def sync_received(self, msg: can.Message, pending: list[can.Message]) -> bool:
        """One received frame: a usable SimSync runs its cycle and sends its frames
        (:meth:`on_sync_stream`). False once the run is over: its duration reached, or the
        bus lost."""
        out = self.on_sync_stream(msg, pending)
        if out is None:
            return True
        assert self.last_sync_cycle is not None
        k = self.last_sync_cycle
        self._sync_now_s = k * self.period_s
        self.send(out)
        if self.bus_lost is not None:
            return False
        end_s = (k + 1) * self.period_s
        return not (self.duration_s is not None and end_s >= self.duration_s - _TIME_EPS_S)

    def finish_sync(self) -> None:
        """The lock step's end: the last words at the last cycle's time (:meth:`_finish`)."""
        self._finish(self._sync_now_s)

    def on_sync_stream(
        self, msg: can.Message, pending: list[can.Message]
    ) -> list[can.Message] | None:
        """Lock step, one received frame at a time: what :meth:`run_sync` and a replay do.

        Frames before a SimSync wait in ``pending`` and are latched at that sync's time; a
        usable SimSync runs one cycle and returns its frames to send, the answer to the sync
        (GatewayCorrection) last. Anything else: None.
        """
        if msg.arbitration_id != self._sync_id or msg.is_extended_id:
            pending.append(msg)  # latched at the time of the sync that follows
            return None
        k = self._accept_sync(msg)
        if k is None:
            return None
        if self.stalls:  # lock step has no deadlines but those an injected stall misses
            if self.stalls.holds(k):  # stopped: what came stays queued
                self.stalled_cycles += 1
                self._skipped += 1
                return None
            # the cycle before this one ran, then the stall's cycles were skipped (as
            # RateKeeper's wait reports them on the wall clock)
            self.deadlines.record(self._skipped)
            self._skipped = 0
        now_s = k * self.period_s
        for early in pending:
            self.on_frame(early, now_s)
        pending.clear()
        frames = self.cycle(now_s)
        # The answer last: it releases the car's next period, so with it last every frame of
        # cycle k is on the bus before any of cycle k+1. (A GatewayStatus sent after it raced
        # the car's next frames through the hub: two runs of one plan logged it a cycle apart.)
        frames.append(frames.pop(0))
        return frames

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
            # The simulator started over: forget the old run's inputs, modes and law state.
            self.ecu.reset()
            self.deadlines.reset()
            self._skipped = 0
            self._last_cycle_s = None
        self.last_sync_cycle = frame.cycle
        return frame.cycle

    def _finish(self, now_s: float) -> None:
        if self.bus_lost is None:
            self.send(self.shutdown_frames(now_s))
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
            "limited_cycles": self.limited_cycles,
            "correcting_cycles": self.correcting_cycles,
            "max_abs_correction_rad": self.max_abs_correction_rad,
            "overruns": self.overruns,
            "deadlines": {  # the supervision (gateway.deadlines) and the cycles in its fault
                "max_missed": self.deadlines.max_missed,
                "window_cycles": self.deadlines.window_cycles,
                "fault_cycles": self.deadline_fault_cycles,
                "stalled_cycles": self.stalled_cycles,  # lock step: an injected stall's
            },
            "fade_cycles": self.fade_cycles,
            "spontaneous_statuses": self.spontaneous_statuses,
            **self.bus_stats(),
            "unknown_received": self.unknown_received,
            "e2e": e2e,
            "last_sync_cycle": self.last_sync_cycle,
            "frame_ids": ids,
        }


def checked_bank(codec: Codec, controller: str | Path | None = None) -> ControllerBank:
    """The controller bank ``controller`` (the packaged one if None), checked against the DBC.

    Raises
    ------
    ConfigError
        The bank's sample time is not the DBC's GatewayCorrection cycle time.
    """
    from gateway.controller import load_bank

    bank = load_bank(controller)
    period_s = codec.cycle_time_s(GatewayCorrection)
    if abs(bank.dt_s - period_s) > 1e-9:
        raise ConfigError(
            f"expected a controller with sample time {period_s:g} s (GatewayCorrection's cycle "
            f"time in the DBC), but {controller or 'the packaged bank'} has {bank.dt_s:g} s"
        )
    return bank


def build_gateway(
    bus: can.BusABC | None,
    codec: Codec,
    *,
    method: str = "proposed",
    controller: str | Path | None = None,
    clock: Clock | None = None,
    clock_mode: ClockMode = "wall",
    duration_s: float | None = None,
    key_file: str | Path | None = None,
    freshness_file: str | Path | None = None,
    deadline_fault: tuple[int, int] | None = None,
    stalls: Sequence[tuple[float, float]] = (),
) -> GatewayNode:
    """The gateway as ``rda gateway``, ``rda run`` and the tests build it: the law of
    ``method`` on the controller bank ``controller`` (:func:`checked_bank`), signing its
    corrections with the SecOC key of ``key_file`` (else the environment's, see
    :func:`dbc.secoc.load_key`), its freshness kept in ``freshness_file`` if given; its
    deadline supervision more than ``M`` skipped of ``W`` cycles for ``deadline_fault=(M, W)``
    (:mod:`gateway.deadlines`'s default if None); stalled over the windows ``stalls`` (lock
    step, :class:`GatewayNode`).
    """
    from gateway.control_law import LawConfig, Method
    from timing.clock import MonotonicClock

    law = ControlLaw(checked_bank(codec, controller), LawConfig(method=Method(method)))
    return GatewayNode(
        bus, codec, law, clock or MonotonicClock(), clock_mode=clock_mode, duration_s=duration_s,
        secoc=SecOCSender(Authenticator(load_key(key_file))),
        freshness_file=FreshnessFile(freshness_file) if freshness_file else None,
        deadlines=DeadlineMonitor(deadline_fault[1], deadline_fault[0]) if deadline_fault else None,
        stalls=stalls,
    )  # fmt: skip
