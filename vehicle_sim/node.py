"""The simulated car as a CAN node: its sensors' frames out, the gateway's correction in.

Per gateway period ``k`` the node takes ``m = sim.measure()`` and publishes every input frame
at its DBC cycle time: SteeringAngle and ActuatorStatus every 10 ms, VehicleSpeed every 20 ms,
CameraLane whenever the camera takes a frame (``m.camera_new``, 25 Hz = the DBC's 40 ms), and
SimTruth (ground truth for test benches: ``sim.car.y_cg_m`` and the shadow plant's ``y_la``)
every period; in lock-step mode a ``SimSync(cycle=k)`` goes last. Then it advances the
simulator by one period with the command it got: ``sim.advance(cmd or None)``.

A GatewayCorrection is used only if it passes its SecOC and E2E checks. One that says
``active`` commands its angle; one that says ``active=False`` (the gateway arming, or faded out)
releases the wheel: a command of zero, which the actuator ramps to at its own rate. Anything
else (a bad MAC or CRC, a wrong DLC, a repeated or jumped counter) counts as no command, and
the actuator's own timeout (:mod:`vehicle_sim.actuator`) zeroes the correction when commands
stop: the car does not trust the gateway.

Clocks (``clock_mode``):

``sync``
    Lock step. Before cycle 0 the node waits up to ``gateway_wait_s`` (wall) for any frame
    from the gateway (it announces itself with GatewayStatus until the first sync). Per cycle:
    corrections still queued from earlier cycles are drained and dropped (they still pass
    through the E2E receiver, so its counter reference stays right); the cycle's frames and
    ``SimSync(k)`` are sent; then the node waits up to ``sync_timeout_s`` (wall) for the
    cycle's answer: the first E2E-good GatewayCorrection after the sync (a WRONG_SEQUENCE one
    is an answer too, but not a usable command). Frames failing CRC, length or repetition are
    not answers: the wait goes on. No answer in time: ``advance(None)``, counted in
    ``sync_timeouts``. Over an injected stall of the gateway (``gateway_stalls``, the windows
    the gateway is told too) the node sends as always but does not wait: ``advance(None)``,
    counted in ``stalled_cycles``.
``wall``
    Real time at the gateway period (:class:`timing.ratekeeper.RateKeeper`): each period
    drains the bus and applies the latest usable command received since the previous period.

The run ends after the scenario's duration (or ``duration_s``), on the stop event, or when the
bus is lost (:attr:`VehicleNode.bus_lost`, never an exception). The bus belongs to whoever
opened it: the node never shuts it down.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import can

from busnode.base import CanNode, ClockMode
from dbc.codec import (
    CameraLane,
    Codec,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
)
from dbc.e2e import Counter, E2EReceiver, E2EStatus
from dbc.frames import RELEASE_RAD
from dbc.freshness import FreshnessFile
from dbc.lockstep import Stalls, answers
from dbc.secoc import Authenticator, SecOCReceiver, VerifyStatus, load_key
from timing.clock import Clock
from timing.ratekeeper import RateKeeper
from vehicle_sim.actuator import ActuatorConfig
from vehicle_sim.faults import SensorFault, SensorFaults
from vehicle_sim.publisher import PERIODIC_TYPES, FramePublisher
from vehicle_sim.sensors import SensorChain
from vehicle_sim.simulator import Measurements, VehicleSimulator

__all__ = ["PERIODIC_TYPES", "VehicleNode", "build_vehicle", "vehicle_receive_ids"]

_SENT_TYPES: Final = (*PERIODIC_TYPES, CameraLane, SimSync)


def vehicle_receive_ids(codec: Codec) -> list[int]:
    """The IDs the vehicle reads: the gateway's correction and its status (the bus filter)."""
    return [codec.frame_id(GatewayCorrection), codec.frame_id(GatewayStatus)]


class VehicleNode(CanNode):
    """The vehicle simulator on a CAN bus.

    Parameters
    ----------
    bus
        An open bus (filter: :func:`vehicle_receive_ids`).
    codec
        The wire contract.
    sim
        The simulator; the node drives it from its current state.
    clock
        Wall-mode timing, and the wall time of the sync-mode waits.
    clock_mode
        ``"wall"`` (real time) or ``"sync"`` (lock step with a gateway in sync mode).
    duration_s
        Simulated time to run; the scenario's duration if None.
    sync_timeout_s
        Sync mode: how long one cycle waits for the gateway's correction [s, wall].
    gateway_wait_s
        Sync mode: how long to wait for the gateway before cycle 0 [s, wall]; 0 to not wait.
    faults
        Sensor faults to inject (:mod:`vehicle_sim.faults`), applied in :meth:`frames_for`.
    gateway_stalls
        Sync mode: windows ``[START, END)`` of simulated time [s] over which the gateway is
        stalled (:class:`dbc.lockstep.Stalls`): no wait for its answers there.
    """

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        sim: VehicleSimulator,
        clock: Clock,
        *,
        clock_mode: ClockMode = "wall",
        duration_s: float | None = None,
        sync_timeout_s: float = 1.0,
        gateway_wait_s: float = 10.0,
        secoc: SecOCReceiver | None = None,
        secoc_state: FreshnessFile | None = None,
        faults: SensorFaults | None = None,
        gateway_stalls: Sequence[tuple[float, float]] = (),
    ) -> None:
        if clock_mode not in ("wall", "sync"):
            raise ValueError(f"expected clock_mode 'wall' or 'sync', but got {clock_mode!r}")
        if duration_s is not None and not duration_s > 0:
            raise ValueError(f"expected a duration > 0 s, but got {duration_s!r}")
        if not sync_timeout_s > 0:
            raise ValueError(f"expected a sync timeout > 0 s, but got {sync_timeout_s!r}")
        if not gateway_wait_s >= 0:
            raise ValueError(f"expected a gateway wait >= 0 s, but got {gateway_wait_s!r}")
        if gateway_stalls and clock_mode != "sync":
            raise ValueError("expected gateway stalls only in lock step (clock_mode 'sync')")
        super().__init__(bus, {codec.frame_id(t): t.__name__ for t in _SENT_TYPES})
        self.bus: can.BusABC = bus
        self.codec = codec
        self.sim = sim
        self.clock = clock
        self.clock_mode: ClockMode = clock_mode
        self.steps = sim.duration_steps(duration_s)
        self.sync_timeout_s = sync_timeout_s
        self.gateway_wait_s = gateway_wait_s
        self.publisher = FramePublisher(codec, sim)
        self.every = self.publisher.every
        self._counters = {t: Counter() for t in _SENT_TYPES}
        self._correction_id = codec.frame_id(GatewayCorrection)
        self._correction_rx = E2EReceiver()
        #: verifies every GatewayCorrection's MAC and freshness before anything else (SecOC)
        self.secoc = secoc or SecOCReceiver(Authenticator(load_key()))
        self._secured = codec.secured(GatewayCorrection)
        self._secoc_state = secoc_state
        if secoc_state is not None:
            self.secoc.resynchronise(max(self.secoc.last_freshness, secoc_state.start))
        self.faults = faults or SensorFaults((), codec)
        #: state, all of it data: read it, or take :meth:`stats`
        self.cycles = 0
        self.correction_counts: dict[E2EStatus, int] = dict.fromkeys(E2EStatus, 0)
        self.inactive_corrections = 0
        self.commands_applied = 0  #: periods advanced with a usable command
        self.commands_missing = 0  #: periods advanced with None
        self.stale_corrections = 0  #: sync mode: answers that came after their cycle ended
        self.sync_timeouts = 0
        #: sync mode: the gateway's stalls, and the periods advanced in them without waiting
        self.gateway_stalls = Stalls(gateway_stalls, sim.dt_s)
        self.stalled_cycles = 0
        self.overruns = 0
        self.gateway_modes: dict[GatewayMode, int] = dict.fromkeys(GatewayMode, 0)
        self.gateway_seen = False
        #: why the run could not go on, other than a lost bus (e.g. no gateway answered)
        self.failure: str | None = None

    # -------------------------------------------------------------- frames out
    def frames_for(self, m: Measurements, k: int) -> list[can.Message]:
        """The frames of period ``k`` from its measurements, SimSync last in sync mode."""
        frames = self.publisher.frames(m, k)
        t_s = k * self.sim.dt_s
        if self.faults:  # the fault-injection hook: sensor values, then the wire
            frames = self.faults.on_frames(frames, t_s)
        if self.clock_mode == "sync":
            frames.append(SimSync(k))
        msgs = [self.codec.encode(f, self._counters[type(f)].next()) for f in frames]
        return self.faults.on_messages(msgs, t_s) if self.faults else msgs

    # ------------------------------------------------------------------- CAN in
    def on_frame(
        self, msg: can.Message, expect_cycle: int | None = None
    ) -> tuple[bool, float | None]:
        """Check one received frame: (is it the gateway's answer, the usable command or None).

        With ``expect_cycle`` (lock step), only a correction that answers that SimSync cycle
        (``sync_cycle == expect_cycle mod 256``) is an answer; a late one for an earlier cycle
        is counted in ``stale_corrections`` and ignored. Never raises on bus data. A
        GatewayStatus is only counted (it shows the gateway is up).
        """
        decoded = self.codec.decode(msg)
        if decoded is None:
            return False, None
        self.count_received(decoded.frame_type.__name__)
        if decoded.frame_type is GatewayStatus:
            if decoded.ok and isinstance(decoded.frame, GatewayStatus):
                self.gateway_seen = True
                self.gateway_modes[decoded.frame.mode] += 1
            return False, None
        if decoded.frame_type is not GatewayCorrection:
            return False, None
        if self._secured:
            if self.secoc.verify(bytes(msg.data)) is not VerifyStatus.OK:
                return False, None  # forged, replayed or stale: as if it never came
            if self._secoc_state is not None:
                self._secoc_state.save(self.secoc.last_freshness)
        status = self._correction_rx.check(decoded)
        frame = decoded.frame
        if status is E2EStatus.OK and not isinstance(frame, GatewayCorrection):
            status = E2EStatus.LENGTH_ERROR
        self.correction_counts[status] += 1
        if (
            expect_cycle is not None
            and isinstance(frame, GatewayCorrection)
            and status in (E2EStatus.OK, E2EStatus.WRONG_SEQUENCE)
            and not answers(frame.sync_cycle, expect_cycle)
        ):
            self.gateway_seen = True
            self.stale_corrections += 1
            return False, None
        if status is E2EStatus.WRONG_SEQUENCE:
            self.gateway_seen = True
            return True, None
        if status is not E2EStatus.OK or not isinstance(frame, GatewayCorrection):
            return False, None
        self.gateway_seen = True
        if not frame.active:
            # GWC_Active = 0: the gateway releases the wheel, a command to ramp to zero (it
            # is talking: not a timeout, which is for commands that stop coming)
            self.inactive_corrections += 1
            return True, RELEASE_RAD
        return True, frame.delta_correction_rad

    # ------------------------------------------------------------------ the loops
    def run(self, stop: threading.Event) -> None:
        """Run the loop of :attr:`clock_mode` until the end, ``stop`` or a lost bus."""
        try:
            if self.clock_mode == "sync":
                self.run_sync(stop)
            else:
                self.run_wall(stop)
        except self.recv_lost_errors as exc:
            self.lost(exc)

    def run_sync(self, stop: threading.Event) -> None:
        """Lock step with the gateway: frames, SimSync(k), wait for the answer, advance."""
        if self.gateway_wait_s > 0 and not self._wait_for_gateway(stop):
            if not stop.is_set() and self.bus_lost is None:
                self.failure = (
                    f"no gateway answered within {self.gateway_wait_s:g} s "
                    f"(is `rda gateway --clock sync` running on this bus?)"
                )
            return
        sim = self.sim
        for _ in range(self.steps):
            if stop.is_set():
                return
            self._drain(stale=True)
            k = sim.k
            self.send(self.frames_for(sim.measure(), k))
            if self.bus_lost is not None:
                return
            if self.gateway_stalls and self.gateway_stalls.holds(k):
                self.stalled_cycles += 1  # no answer will come: none is waited for
                command = None
            else:
                answered, command = self._await_answer(k)
                if not answered:
                    self.sync_timeouts += 1
            self._advance(command)
        waited = self.cycles - self.stalled_cycles
        if waited and self.sync_timeouts == waited and self.failure is None:
            # not one answer (--gateway-wait 0 does not wait for the gateway's hello first)
            self.failure = (
                f"no gateway answered any of the {waited} SimSyncs "
                f"(is `rda gateway --clock sync` running on this bus?)"
            )

    def run_wall(self, stop: threading.Event) -> None:
        """Real time at the simulator's period; the latest usable command is applied."""
        sim = self.sim
        keeper = RateKeeper(sim.dt_s, self.clock)
        for _ in range(self.steps):
            if stop.is_set():
                return
            command = self._drain(stale=False)
            k = sim.k
            self.send(self.frames_for(sim.measure(), k))
            if self.bus_lost is not None:
                return
            self._advance(command)
            keeper.wait()
            self.overruns = keeper.overruns

    def _advance(self, command: float | None) -> None:
        if command is None:
            self.commands_missing += 1
        else:
            self.commands_applied += 1
        self.sim.advance(command)
        self.cycles += 1

    def _drain(self, stale: bool) -> float | None:
        """Read what is queued; the latest usable command among the answers, or None."""
        command: list[float | None] = [None]

        def take(msg: can.Message) -> None:
            answered, value = self.on_frame(msg)
            if answered:
                command[0] = value
                if stale:
                    self.stale_corrections += 1

        self.drain(take)
        return command[0]

    def _await_answer(self, k: int) -> tuple[bool, float | None]:
        """Wait up to ``sync_timeout_s`` for the correction that answers cycle ``k``."""
        deadline_s = self.clock.monotonic() + self.sync_timeout_s
        while (remaining_s := deadline_s - self.clock.monotonic()) > 0:
            msg = self.bus.recv(timeout=remaining_s)
            if msg is None:  # recv's own timeout ran out: whatever the clock says, no answer
                break
            answered, command = self.on_frame(msg, expect_cycle=k)
            if answered:
                return True, command
        return False, None

    def _wait_for_gateway(self, stop: threading.Event) -> bool:
        """Sync mode, before cycle 0: wait for any frame from the gateway (its hello)."""
        deadline_s = self.clock.monotonic() + self.gateway_wait_s
        idle_s = 0.0  # time spent in recv timeouts: bounds the wait even on a fake clock
        while not self.gateway_seen and not stop.is_set():
            remaining_s = min(deadline_s - self.clock.monotonic(), self.gateway_wait_s - idle_s)
            if remaining_s <= 0:
                return False
            chunk_s = min(remaining_s, 0.1)
            msg = self.bus.recv(timeout=chunk_s)
            if msg is None:
                idle_s += chunk_s
            else:
                self.on_frame(msg)
        # Corrections from before cycle 0 (a gateway still running from another run) must not
        # be taken as cycle 0's answer; the drain before each cycle takes care of that.
        return self.gateway_seen

    # ---------------------------------------------------------------------- stats
    def stats(self) -> dict[str, Any]:
        """Counters of the run so far, as plain JSON-able data."""
        ids = {t.__name__: self.codec.frame_id(t) for t in _SENT_TYPES}
        ids[GatewayCorrection.__name__] = self._correction_id
        ids[GatewayStatus.__name__] = self.codec.frame_id(GatewayStatus)
        return {
            "node": "vehicle",
            "clock": self.clock_mode,
            "scenario": self.sim.scenario.name,
            "period_s": self.sim.dt_s,
            "cycles": self.cycles,
            "steps_planned": self.steps,
            **self.bus_stats(),
            "e2e": {
                GatewayCorrection.__name__: {
                    status.value: n for status, n in self.correction_counts.items()
                }
            },
            "secoc": {status.value: n for status, n in self.secoc.counts.items()},
            "inactive_corrections": self.inactive_corrections,
            "commands_applied": self.commands_applied,
            "commands_missing": self.commands_missing,
            "stale_corrections": self.stale_corrections,
            "sync_timeouts": self.sync_timeouts,
            "stalled_cycles": self.stalled_cycles,
            "overruns": self.overruns,
            "gateway_modes": {m.name: n for m, n in self.gateway_modes.items()},
            "max_abs_y_cg_m": self.sim.max_abs_y_cg_m,
            "faults_applied": dict(self.faults.applied),
            "failure": self.failure,
            "frame_ids": ids,
        }


def build_vehicle(
    bus: can.BusABC,
    codec: Codec,
    *,
    scenario: str = "fig10",
    params: Sequence[str] = (),
    plant: str = "linear",
    actuator: ActuatorConfig | None = None,
    clock: Clock | None = None,
    clock_mode: ClockMode = "wall",
    duration_s: float | None = None,
    sync_timeout_s: float = 1.0,
    gateway_wait_s: float = 10.0,
    key_file: str | Path | None = None,
    secoc_state_file: str | Path | None = None,
    sensors: SensorChain | None = None,
    faults: Sequence[SensorFault] = (),
    gateway_stalls: Sequence[tuple[float, float]] = (),
) -> VehicleNode:
    """The vehicle node as ``rda vehicle``, ``rda run`` and the tests build it: ``scenario``
    on the nominal car with ``--param`` style ``params`` overrides, at the DBC's period."""
    from timing.clock import MonotonicClock
    from vehicle_model.params import params_with_overrides
    from vehicle_sim.scenarios import get_scenario

    sim = VehicleSimulator(
        get_scenario(scenario),
        params_with_overrides(params),
        codec.cycle_time_s(GatewayCorrection),
        plant=plant,
        actuator=actuator,
        sensors=sensors,
    )
    return VehicleNode(
        bus,
        codec,
        sim,
        clock or MonotonicClock(),
        clock_mode=clock_mode,
        duration_s=duration_s,
        sync_timeout_s=sync_timeout_s,
        gateway_wait_s=gateway_wait_s,
        secoc=SecOCReceiver(Authenticator(load_key(key_file))),
        secoc_state=FreshnessFile(secoc_state_file, -1) if secoc_state_file else None,
        faults=SensorFaults(faults, codec),
        gateway_stalls=gateway_stalls,
    )
