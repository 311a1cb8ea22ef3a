"""Transport-independent end-to-end checks of the two CAN nodes, for every bus tier.

A test gives a *bus factory*: ``factory(receive_ids) -> can.BusABC``, a new bus on one shared
channel (python-can ``virtual`` here; the HIL tier passes SocketCAN ``vcan0`` or a remote hub),
opened with exact receive filters for ``receive_ids`` (None: every frame). The functions here
run the gateway and the vehicle nodes in threads of this process, in lock step, log every
frame on a third bus (as candump would), and check the run against the offline closed loop.

Usage from another tier::

    from tests.bus_scenarios import check_fig10_reproduces_offline

    def test_fig10_on_vcan(vcan_factory):
        check_fig10_reproduces_offline(vcan_factory)

Nothing here depends on how fast the machine is: the lock-step protocol orders the frames, and
the timeouts only bound how long a broken run hangs.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from busnode.bus import shutdown_bus
from dbc.codec import (
    Codec,
    GatewayCorrection,
    GatewayStatus,
    SimSync,
    SimTruth,
)
from dbc.lockstep import AnswerPairing
from gateway.control_law import Method
from rda.simulation import SimResult, simulate
from rda.wiring import NodePlan, build_nodes
from rda_base.units import RAD_PER_DEG
from vehicle_model.highway import HIGHWAY
from vehicle_sim.scenarios import get_scenario
from vehicle_sim.sensors import SensorChain

BusFactory = Callable[[Sequence[int] | None], can.BusABC]
FloatArray = NDArray[np.float64]

#: only bounds how long a broken run hangs; never a pass/fail threshold
HANG_TIMEOUT_S = 600.0
#: lock-step wait per cycle: generous, so a slow machine (or an emulated VM) never times out
SYNC_TIMEOUT_S = 30.0

# Tolerances of the bus run against the *unquantised* offline loop (rda.simulation.simulate).
# The bus run itself is checked bit for bit against the same loop with the CAN quantisation
# applied (reference_with_can_quantisation), so what is left is quantisation alone: the camera's
# y_la is rounded to 1 mm, the angles to 0.001 deg (+-0.5 LSB each). The controller's direct
# feed-through D ~ 0.09 rad/m turns a 0.5 mm camera rounding into ~0.0026 deg (2.6 LSB) at
# once, and its integral action adds up the (zero-mean, but not independent) rounding errors a
# little more: fig10 shows 6.4 LSB at most, about 1 % of its 0.64 deg peak correction. 10 LSB
# leaves room for another platform's last-bit float differences without hiding a real
# mismatch: a one-cycle shift of the correction differs by up to 0.4 deg/s * 10 ms = 4 LSB per
# cycle and grows from there, and feeding the law a wrong input is off by far more.
CORRECTION_ATOL_RAD = 0.010 * RAD_PER_DEG
# y_cg: the plant integrates the correction difference (< 10 LSB, for a few seconds at most):
# fig10 shows 0.6 mm, plus 0.5 mm of SimTruth's own rounding. 1 cm is 1/40 of the margin between
# y_L = 3.75 m and the road border, and 100x smaller than a wrong run would be off.
Y_CG_ATOL_M = 0.01


@dataclass
class BusRun:
    """One lock-step run on a bus: both nodes' stats and the decoded frame log."""

    gateway: dict[str, Any]
    vehicle: dict[str, Any]
    log: list[can.Message]
    #: per cycle k, in log order: the first GatewayCorrection after SimSync(k)
    correction_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    correction_active: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    #: per cycle k: SimTruth sent before SimSync(k)
    y_cg_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    y_la_desired_true_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    #: every GatewayStatus, in order
    statuses: list[GatewayStatus] = field(default_factory=list)
    #: frames after the last cycle's correction (the gateway's last words)
    tail: list[can.Message] = field(default_factory=list)


class FrameLog:
    """A receive-everything bus drained by a thread, like candump."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="frame-log", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.frames.append(msg)

    def wait_for(self, count: int, timeout_s: float = HANG_TIMEOUT_S) -> None:
        """Return once ``count`` frames are logged (frames may still be in flight)."""
        done = threading.Event()
        waited = 0.0
        while len(self.frames) < count and waited < timeout_s:
            done.wait(0.01)
            waited += 0.01
        assert len(self.frames) >= count, f"logged {len(self.frames)} of {count} frames"

    def stop(self) -> list[can.Message]:
        self._stop.set()
        self._thread.join(timeout=10.0)
        return self.frames


def run_lockstep(
    bus_factory: BusFactory,
    scenario: str = "fig10",
    method: str = "proposed",
    duration_s: float | None = None,
    sensors: SensorChain | None = None,
) -> BusRun:
    """Run the gateway and the vehicle in lock step on ``bus_factory``'s channel (the sensor
    chain: ``sensors``, the default when None)."""
    codec = Codec.default()
    buses: list[can.BusABC] = []

    def bus_for(ids: Sequence[int] | None) -> can.BusABC:
        bus = bus_factory(ids)
        buses.append(bus)
        return bus

    settings = {} if sensors is None else dataclasses.asdict(sensors)
    chain = tuple(f"{k}={v!r}" for k, v in settings.items())
    plan = NodePlan(
        scenario=scenario, method=method, clock="sync", duration_s=duration_s,
        sync_timeout_s=SYNC_TIMEOUT_S, gateway_wait_s=HANG_TIMEOUT_S, sensors=chain,
    )  # fmt: skip
    try:
        frame_log = FrameLog(bus_for(None))
        gateway, vehicle = build_nodes(plan, bus_for, codec)
        stop = threading.Event()
        gateway_thread = threading.Thread(target=gateway.run, args=(stop,), name="gateway")
        vehicle_thread = threading.Thread(target=vehicle.run, args=(stop,), name="vehicle")
        gateway_thread.start()
        vehicle_thread.start()
        vehicle_thread.join(timeout=HANG_TIMEOUT_S)
        stop.set()  # as `rda run` would SIGTERM the gateway once the vehicle is done
        vehicle_thread.join(timeout=HANG_TIMEOUT_S)
        gateway_thread.join(timeout=HANG_TIMEOUT_S)
        assert not vehicle_thread.is_alive() and not gateway_thread.is_alive(), "a node hung"
        g_stats, v_stats = gateway.stats(), vehicle.stats()
        frame_log.wait_for(sum(g_stats["sent"].values()) + sum(v_stats["sent"].values()))
        frames = frame_log.stop()
    finally:
        for bus in buses:
            shutdown_bus(bus)
    return decode_run(codec, g_stats, v_stats, frames)


def decode_run(
    codec: Codec, gateway: dict[str, Any], vehicle: dict[str, Any], frames: list[can.Message]
) -> BusRun:
    """Per-cycle series from a lock-step log, using the sync protocol's frame order."""
    corrections: list[GatewayCorrection] = []
    truths: list[SimTruth] = []
    statuses: list[GatewayStatus] = []
    syncs = 0
    pairing = AnswerPairing()
    last_answer = -1
    for i, msg in enumerate(frames):
        decoded = codec.decode(msg)
        assert decoded is not None and decoded.ok, f"bad frame in the log: {msg}"
        frame = decoded.frame
        if isinstance(frame, SimSync):
            assert frame.cycle == syncs, "SimSync cycles must count 0, 1, 2, ..."
            assert not pairing.awaiting, f"SimSync({syncs}) before cycle {syncs - 1}'s answer"
            syncs += 1
            pairing.on_sync(frame.cycle)
        elif isinstance(frame, GatewayCorrection) and pairing.on_correction() is not None:
            corrections.append(frame)
            last_answer = i
        elif isinstance(frame, SimTruth):
            truths.append(frame)
        elif isinstance(frame, GatewayStatus):
            statuses.append(frame)
    return BusRun(
        gateway=gateway,
        vehicle=vehicle,
        log=frames,
        correction_rad=np.array([c.delta_correction_rad for c in corrections]),
        correction_active=np.array([c.active for c in corrections], dtype=bool),
        y_cg_m=np.array([t.y_cg_m for t in truths]),
        y_la_desired_true_m=np.array([t.y_la_desired_true_m for t in truths]),
        statuses=statuses,
        tail=frames[last_answer + 1 :],
    )


def quantised(codec: Codec, frame: Any) -> Any:
    """``frame`` as it comes off the wire: encoded and decoded by the one codec."""
    decoded = codec.decode(codec.encode(frame, 0))
    assert decoded is not None and decoded.ok
    return decoded.frame


def reference_with_can_quantisation(
    scenario: str,
    method: str,
    duration_s: float | None = None,
    sensors: SensorChain | None = None,
) -> SimResult:
    """The offline loop of rda.simulation with every frame through the codec both ways
    (``quantise=True``): what a lock-step bus run must give bit for bit, the same simulator and
    the same gateway application fed the values exactly as they come off the wire."""
    return simulate(
        get_scenario(scenario), Method(method), duration_s=duration_s, sensors=sensors,
        quantise=True,
    )  # fmt: skip


def check_fig10_reproduces_offline(bus_factory: BusFactory) -> BusRun:
    """Fig. 10 with the proposed method: the bus run is the offline run, up to quantisation.

    * it reproduces the offline loop with CAN quantisation bit for bit (the gateway feeds the
      law exactly the latched values, in the same order);
    * it matches the unquantised :func:`rda.simulation.simulate` within a few LSB on the
      correction and 1 cm on y_cg (see the tolerances' comments above);
    * the correction is exactly 0.0 while the driver's true path is safe, and the gateway then
      intervenes and keeps the car on the road;
    * the lock step lost nothing: one correction per SimSync, no timeouts, never DEGRADED, and
      the gateway's last words are a zero correction with active=0 and a status with mode OFF.
    """
    scenario, method = "fig10", "proposed"
    run = run_lockstep(bus_factory, scenario, method)
    offline = simulate(get_scenario(scenario), Method(method))
    steps = offline.trace.t_s.size
    check_lockstep_complete(run, steps)
    assert run.gateway["mode_cycles"]["DEGRADED"] == 0
    reference = reference_with_can_quantisation(scenario, method).trace
    # inactive while the gateway arms (INIT, STANDBY), then active for good
    np.testing.assert_array_equal(
        run.correction_active, reference.extra["correction_active"] == 1.0
    )
    first_active = int(np.argmax(run.correction_active))
    assert 0 < first_active < 50 and run.correction_active[first_active:].all()

    np.testing.assert_array_equal(run.correction_rad, reference.delta_correction_rad)
    np.testing.assert_allclose(
        run.correction_rad, offline.trace.delta_correction_rad, rtol=0, atol=CORRECTION_ATOL_RAD
    )
    np.testing.assert_allclose(run.y_cg_m, offline.trace.y_cg_m, rtol=0, atol=Y_CG_ATOL_M)
    np.testing.assert_allclose(
        run.y_la_desired_true_m, offline.trace.y_la_desired_true_m, rtol=0, atol=0.0005 + 1e-9
    )

    t_s = offline.trace.t_s
    unsafe = np.abs(run.y_la_desired_true_m) > HIGHWAY.safe_limit_m  # truth from the log
    assert unsafe.any(), "fig10's driver must leave the safe region"
    first_unsafe = int(np.argmax(unsafe))
    assert t_s[first_unsafe] == offline.summary["first_unsafe_s"]
    assert np.all(run.correction_rad[:first_unsafe] == 0.0)
    assert np.any(run.correction_rad[first_unsafe:] != 0.0), "the gateway never intervened"
    assert np.max(np.abs(run.y_cg_m)) < HIGHWAY.road_border_m
    return run


def check_chain_reproduces_offline(bus_factory: BusFactory, sensors: SensorChain) -> BusRun:
    """fig9 with another camera chain (latency, noise): the bus run is still the offline run.

    Both nodes get the chain through the simulator core; the gateway learns the latency from
    CAM_MeasurementAge alone, and the camera noise is the same seeded draw on both sides.
    """
    scenario, method = "fig9", "proposed"
    run = run_lockstep(bus_factory, scenario, method, sensors=sensors)
    offline = simulate(get_scenario(scenario), Method(method), sensors=sensors)
    check_lockstep_complete(run, offline.trace.t_s.size)
    np.testing.assert_array_equal(
        run.correction_rad,
        reference_with_can_quantisation(
            scenario, method, sensors=sensors
        ).trace.delta_correction_rad,
    )
    np.testing.assert_allclose(
        run.correction_rad, offline.trace.delta_correction_rad, rtol=0, atol=CORRECTION_ATOL_RAD
    )
    np.testing.assert_allclose(run.y_cg_m, offline.trace.y_cg_m, rtol=0, atol=Y_CG_ATOL_M)
    assert np.max(np.abs(run.y_cg_m)) < HIGHWAY.road_border_m
    return run


def check_lockstep_complete(run: BusRun, steps: int) -> None:
    """Every cycle ran once on both sides, and the gateway ended with its last words."""
    assert run.vehicle["cycles"] == steps
    assert run.vehicle["sync_timeouts"] == 0
    assert run.vehicle["sent"]["SimSync"] == steps
    assert run.gateway["cycles"] == steps
    assert run.gateway["sent"]["GatewayCorrection"] == steps + 1  # + the zero on shutdown
    assert run.correction_rad.size == steps and run.y_cg_m.size == steps
    # each cycle a command: an angle, or (GWC_Active 0, while the gateway arms) a release
    assert run.vehicle["commands_applied"] == steps and run.vehicle["commands_missing"] == 0
    modes = run.gateway["mode_cycles"]
    assert run.vehicle["inactive_corrections"] == modes["INIT"] + modes["STANDBY"] > 0
    last = [Codec.default().decode(msg) for msg in run.tail]
    frames = [d.frame for d in last if d is not None]
    assert GatewayCorrection(0.0, False) in frames
    assert any(isinstance(f, GatewayStatus) and f.mode.name == "OFF" for f in frames)
