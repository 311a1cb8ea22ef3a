"""The two nodes as separate processes on SocketCAN ``vcan0``, recorded by a real ``candump -L``,
poked with real can-utils (``cansend``, ``cangen``) and killed with SIGKILL.

Every result is read back from the candump log, decoded with the project's codec, unless a
check is *about* what a node says (its ``--stats-json``), e.g. that the log holds every frame
a node says it sent. All runs are lock step (``--clock sync``), so what happens on the bus is
ordered by the protocol, not by how fast the emulated guest runs.

Starting a node process costs 20-70 s of imports in the guest, so this module makes four runs
and shares each between several tests (module-scoped fixtures):

``fig10``          clean Fig. 10 run: end to end, filters.
``fig9``           clean Fig. 9 run ("falling asleep"): end to end.
``fig10-injected`` Fig. 10 with garbage on the gateway's inputs, spoofed corrections and a
                   flood of foreign frames, all from can-utils while the run goes on.
``fig9-restart``   Fig. 9 with the gateway SIGKILLed while it corrects, then restarted.

Injecting at a known point: the test watches the bus (:class:`tests.hil.helpers.BusMonitor`)
and, once the run is far enough, freezes the vehicle with SIGSTOP. In lock step the gateway
then only waits, so the bus is quiet; a barrier makes sure the test has seen every frame so
far (the last E2E counters), and the injected frames land at one place in the frame order.
The expected outcomes below follow from that order alone, so they hold wherever in the run
the frames land, however slowly the guest goes.

Each run leaves its candump log and its record (:mod:`tests.hil.node_runs`) in the out folder;
the checks that need nothing else (frame rates, E2E of every frame, completeness against the
nodes' stats, the log summaries) run on the host after the VM, in ``tests/hil/logs``.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from numpy.typing import NDArray

from dbc.codec import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Decoded,
    Faults,
    Frame,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.e2e import COUNTER_MODULO
from gateway.node import gateway_receive_ids
from rda.wiring import NodePlan
from rda_base.units import RAD_PER_DEG
from tests.bus_scenarios import (
    BusRun,
    check_lockstep_complete,
    decode_run,
)
from tests.hil.conftest import Candump
from tests.hil.helpers import (
    HANG_S,
    MARKER_ID,
    BusMonitor,
    Node,
    Nodes,
    can_tool,
    cangen,
    cansend,
    kernel_filters,
    receive_all_sockets,
    socketcan_args,
)
from tests.hil.node_runs import (
    CODEC,
    DT_S,
    GATEWAY_READS,
    ID,
    STEPS,
    NodeRun,
)
from tests.hil.references import Reference
from tests.hil.references import compute as compute_reference
from tests.hil.references import load as load_references
from vehicle_model.highway import HIGHWAY
from vehicle_sim.actuator import ActuatorConfig
from vehicle_sim.node import vehicle_receive_ids
from vehicle_sim.sensors import DEFAULT_CHAIN

#: the gateway's SecOC freshness counter, in the run's state folder (kept across a restart)
FRESHNESS = "gateway.freshness"
#: the actuator's last accepted SecOC freshness (``rda vehicle --secoc-state-file``)
ACTUATOR_STATE = "actuator.freshness"
#: lock step: how long the vehicle waits for each answer. Never reached in a healthy run; a
#: hang bound only (the restart run, which needs timeouts, sets its own).
SYNC_TIMEOUT_S = 60.0
#: candump's socket receive buffer: big enough to queue a whole cangen burst, which candump
#: logs at only a few thousand frames/s in the guest
CANDUMP_RCVBUF = 64 << 20
#: the flood: an 11-bit ID next to the gateway's SteeringAngle input (0x110), not in the DBC;
#: an exact-match kernel filter drops it, a sloppy mask (0x7F0) would not
FLOOD_ID = 0x111
FLOOD_FRAMES = 20_000
#: what the spoofed corrections command: far above anything the real gateway sends in fig10
SPOOF_RAD = 2.0 * RAD_PER_DEG
MONITOR_IDS = [ID[t] for t in (SimSync, GatewayCorrection, GatewayStatus, ActuatorStatus,
                               VehicleSpeed)]  # fmt: skip


# --- one run of the two processes ------------------------------------------------------------


@dataclass
class Running:
    """A run in progress, as a ``during`` script sees it."""

    channel: str
    monitor: BusMonitor
    nodes: Nodes
    gateway: Node
    vehicle: Node
    #: the nodes' SecOC state files (:data:`FRESHNESS`, :data:`ACTUATOR_STATE`)
    state: Path
    #: every frame the test put on the bus, except markers and the cangen flood
    injected: list[can.Message] = field(default_factory=list)
    notes: dict[str, Any] = field(default_factory=dict)

    def cycle(self) -> int:
        return monitor_cycle(self.monitor)

    def barrier(self, tag: str) -> None:
        """Every frame so far has reached the monitor; ``tag`` marks the place in the log."""
        self.monitor.barrier(self.channel, tag.encode())

    def inject(self, msg: can.Message) -> None:
        cansend(self.channel, msg)
        self.injected.append(msg)


def monitor_frame(monitor: BusMonitor, frame_type: type[Frame]) -> Any:
    """The latest frame of ``frame_type`` the monitor saw, decoded (None if none or bad)."""
    msg = monitor.last(ID[frame_type])
    decoded = CODEC.decode(msg) if msg is not None else None
    return decoded.frame if decoded is not None and decoded.ok else None


def monitor_cycle(monitor: BusMonitor) -> int:
    sync = monitor_frame(monitor, SimSync)
    return sync.cycle if isinstance(sync, SimSync) else -1


def run_nodes(
    hil_out: Path,
    channel: str,
    name: str,
    scenario: str,
    *,
    vehicle_args: Sequence[str] = (),
    during: Callable[[Running], None] | None = None,
    freshness_seed: int | None = None,
    actuator_seed: int | None = None,
) -> NodeRun:
    """Gateway and vehicle as two processes in lock step on ``channel``, candump recording.

    ``during`` runs once cycle 0 has been seen, while the run goes on; then the bus monitor
    stops reading the nodes' frames. At the end the vehicle exits by itself, the (last)
    gateway gets SIGTERM, and candump stops once it has logged everything (a marker frame
    sent after the nodes are gone has reached its log).

    The gateway keeps its SecOC freshness in a file (``--freshness-file``), from
    ``freshness_seed`` if given, as if it had run before; with ``actuator_seed`` the vehicle
    keeps the last value it accepted too (``--secoc-state-file``), as having accepted up to
    it. Both files live in a local scratch folder while the nodes run (they write one before
    every secured frame: in the guest's 9p out folder each write cost ~0.5 ms of the lock
    step) and are copied into the run's folder at the end.
    """
    started = time.monotonic()
    folder = hil_out / "runs" / name
    folder.mkdir(parents=True, exist_ok=True)
    # a fresh car meets a fresh gateway: a new state folder, never one of an earlier run
    state = Path(tempfile.mkdtemp(prefix=f"rda-hil-{name}-"))
    if freshness_seed is not None:  # as if the gateway had run before: resume from there
        (state / FRESHNESS).write_text(f"{freshness_seed}\n")
    if actuator_seed is not None:
        (state / ACTUATOR_STATE).write_text(f"{actuator_seed}\n")
        vehicle_args = [*vehicle_args, "--secoc-state-file", str(state / ACTUATOR_STATE)]
    dump = Candump(channel, hil_out / "candump" / f"{name}.log", ("-r", str(CANDUMP_RCVBUF)))
    try:
        with (
            BusMonitor({"interface": "socketcan", "channel": channel}, MONITOR_IDS) as monitor,
            Nodes(folder, socketcan_args(channel)) as nodes,
        ):
            filters_before = kernel_filters(channel)
            all_before = receive_all_sockets(channel)
            # the one wiring of the two nodes (rda.wiring), as `rda run` starts them
            plan = NodePlan(
                scenario=scenario, clock="sync", gateway_wait_s=HANG_S,
                sync_timeout_s=SYNC_TIMEOUT_S,
            )  # fmt: skip
            gateway = nodes.start_planned(
                "gateway", "gateway", plan, "--freshness-file", str(state / FRESHNESS)
            )
            vehicle = nodes.start_planned("vehicle", "vehicle", plan, *vehicle_args)
            monitor.wait_until(
                lambda m: monitor_cycle(m) >= 0 or not vehicle.alive() or not gateway.alive(),
                "cycle 0",
            )
            assert vehicle.alive() and gateway.alive(), f"{vehicle.tail()}\n{gateway.tail()}"
            running = Running(channel, monitor, nodes, gateway, vehicle, state)
            running.notes["startup_s"] = time.monotonic() - started
            filters_during = kernel_filters(channel)
            all_during = receive_all_sockets(channel)
            if during is not None:
                during(running)
            # nothing reads it from here on: spare the guest's CPUs a thread woken per frame
            monitor.watch([])
            vehicle.wait()
            running.gateway.stop()
            for node in nodes.started:
                if node is not running.gateway and node.name.startswith("gateway"):
                    continue  # a gateway the script killed on purpose
                node.check_clean_exit()
            gateway_stats = running.gateway.stats()
            vehicle_stats = vehicle.stats()
        log_caught_up(dump, channel)
    finally:
        log = dump.stop()
        for kept in state.iterdir():
            shutil.copyfile(kept, folder / kept.name)
        shutil.rmtree(state, ignore_errors=True)
    frames = list(can.LogReader(str(log)))
    run = NodeRun(
        name, scenario, log, frames, gateway_stats, vehicle_stats,
        filters_before, filters_during, all_before, all_during,
        running.injected, running.notes, time.monotonic() - started,
    )  # fmt: skip
    run.save(hil_out)  # for the checks of its log on the host (tests/hil/logs)
    print(f"run {name}: {run.wall_s:.1f} s wall, {len(frames)} frames logged, notes {run.notes}")
    return run


def log_caught_up(dump: Candump, channel: str) -> None:
    """Return once candump has written every frame sent so far (it flushes each line).

    SIGINT makes candump drop what is still queued in its socket, and in the slow guest it
    can lag behind the nodes; so one more marker goes out, and candump stops only once it has
    logged it (in its live file, :attr:`Candump.live_path`).
    """
    tag = b"logged"
    cansend(channel, can.Message(arbitration_id=MARKER_ID, is_extended_id=False, data=tag))
    needle = f" {MARKER_ID:03X}#{tag.hex().upper()}".encode()
    deadline = time.monotonic() + HANG_S
    while time.monotonic() < deadline:
        with dump.live_path.open("rb") as log:
            log.seek(max(0, dump.live_path.stat().st_size - 4096))
            if needle in log.read():
                return
        time.sleep(0.2)
    raise AssertionError(f"candump did not log the end marker within {HANG_S:.0f} s")


# --- reading the log -----------------------------------------------------------------------


def decoded_frames(frames: Sequence[can.Message]) -> list[Decoded]:
    out = []
    for m in frames:
        decoded = CODEC.decode(m)
        assert decoded is not None, f"not a DBC frame: {m}"
        out.append(decoded)
    return out


def of_type(frames: Sequence[can.Message], frame_type: type[Frame]) -> list[Any]:
    """The decoded frames of one type, in log order."""
    out = []
    for m in frames:
        if m.arbitration_id == ID[frame_type]:
            decoded = CODEC.decode(m)
            assert decoded is not None and decoded.ok, f"bad {frame_type.__name__}: {m}"
            out.append(decoded.frame)
    return out


def first_unsafe_cycle(y_la_desired_true_m: NDArray[np.float64]) -> int:
    """The first cycle whose true desired path (SimTruth) is outside +-y_L."""
    unsafe = np.abs(y_la_desired_true_m) > HIGHWAY.safe_limit_m
    assert unsafe.any(), "the driver's path must leave the safe region in this scenario"
    return int(np.argmax(unsafe))


def lockstep(run: NodeRun) -> BusRun:
    """Per-cycle series of the nodes' frames (``tests.bus_scenarios.decode_run``)."""
    return decode_run(CODEC, run.gateway, run.vehicle, run.node_frames())


@dataclass
class Series:
    """A lock-step log read by each sender's own order, so a late frame cannot shift it.

    The vehicle sends one SimTruth and one ActuatorStatus per cycle, and the gateway one
    GatewayCorrection per SimSync it gets, then one last zero when it stops: the k-th of each
    belongs to cycle k (of the gateway's first cycle, for ``correction``).
    """

    correction: list[GatewayCorrection]  #: the answers, in order, without the last words
    last_words: list[Frame]  #: the gateway's frames after its last answer
    truth: list[SimTruth]
    actuator: list[ActuatorStatus]
    #: (cycle of the answer it went out with, status): a cycle's status comes right before
    #: its answer (``GatewayNode.on_sync_stream``); cycle -1: a hello before the first sync
    statuses: list[tuple[int, GatewayStatus]]

    @property
    def correction_rad(self) -> NDArray[np.float64]:
        return np.array([c.delta_correction_rad for c in self.correction])

    @property
    def y_cg_m(self) -> NDArray[np.float64]:
        return np.array([t.y_cg_m for t in self.truth])

    @property
    def y_la_desired_true_m(self) -> NDArray[np.float64]:
        return np.array([t.y_la_desired_true_m for t in self.truth])


def series(frames: Sequence[can.Message], cycles: int) -> Series:
    """:class:`Series` of one gateway's ``cycles`` answers, from the nodes' frames only."""
    corrections: list[GatewayCorrection] = []
    last_words: list[Frame] = []
    statuses: list[tuple[int, GatewayStatus]] = []
    synced = False
    for decoded in decoded_frames(frames):
        assert decoded.ok, f"bad frame among the nodes' frames: {decoded}"
        frame = decoded.frame
        if isinstance(frame, SimSync):
            synced = True
        elif isinstance(frame, GatewayCorrection):
            if len(corrections) < cycles:
                corrections.append(frame)
            else:
                last_words.append(frame)
        elif isinstance(frame, GatewayStatus):
            if last_words:  # the status OFF after the last zero correction
                last_words.append(frame)
            else:  # with the answer that follows it
                statuses.append((len(corrections) if synced else -1, frame))
    return Series(
        corrections, last_words, of_type(frames, SimTruth), of_type(frames, ActuatorStatus),
        statuses,
    )  # fmt: skip


def check_on_road_and_zero_while_safe(
    correction_rad: NDArray[np.float64],
    y_cg_m: NDArray[np.float64],
    y_la_desired_true_m: NDArray[np.float64],
) -> int:
    """On the road throughout; exactly 0.0 correction before the driver's path is unsafe,
    then an intervention. Returns the first unsafe cycle."""
    assert y_cg_m.size > 0
    max_y = float(np.max(np.abs(y_cg_m)))
    assert max_y < HIGHWAY.road_border_m, f"left the road: max |y_cg| {max_y:.3f} m"
    first_unsafe = first_unsafe_cycle(y_la_desired_true_m)
    assert np.all(correction_rad[:first_unsafe] == 0.0)
    assert np.any(correction_rad[first_unsafe:] != 0.0), "the gateway never intervened"
    return first_unsafe


# --- the runs ------------------------------------------------------------------------------


class References(dict[str, Reference]):
    """The offline loop with the CAN quantisation per scenario (what a lock-step run must give
    bit for bit): those ``rda hil`` computed on the host for this code
    (:mod:`tests.hil.references`), else computed here on first use, so a worker that runs only
    fig9's tests never pays for fig10's."""

    def __missing__(self, scenario: str) -> Reference:
        value = compute_reference(scenario)
        self[scenario] = value
        return value


@pytest.fixture(scope="module")
def reference(vcan_required: str, hil_out: Path) -> References:
    precomputed, note = load_references(hil_out)
    print(f"references: {note}")
    references = References()
    references.update(precomputed)
    return references


@pytest.fixture(scope="module")
def fig10_run(vcan_required: str, hil_out: Path) -> NodeRun:
    return run_nodes(hil_out, vcan_required, "fig10", "fig10")


@pytest.fixture(scope="module")
def fig9_run(vcan_required: str, hil_out: Path) -> NodeRun:
    return run_nodes(hil_out, vcan_required, "fig9", "fig9")


def group(name: str) -> pytest.MarkDecorator:
    """The tests of one run (``hil_run``): with pytest-xdist they stay on one worker
    (``tests/hil/conftest.py`` puts each run in a lane), so the run's module fixture is made
    once, on that worker's own channel."""
    return pytest.mark.hil_run(name)


@pytest.fixture(params=[pytest.param(s, marks=group(s)) for s in ("fig10", "fig9")])
def clean_run(request: pytest.FixtureRequest) -> NodeRun:
    run: NodeRun = request.getfixturevalue(f"{request.param}_run")
    return run


# --- 1. end to end ---------------------------------------------------------------------------


def test_two_processes_on_vcan0_keep_the_car_on_the_road(
    clean_run: NodeRun, reference: References
) -> None:
    """fig10 and fig9, gateway and vehicle as two processes on vcan0, decoded from candump.

    Expected: both exit 0; the log holds all 1500 cycles, one correction per SimSync and the
    gateway's last words (zero correction, status OFF); SimTruth's y_cg stays inside the road
    border (5.35 m); the correction is exactly 0.0 until SimTruth's desired path first leaves
    y_L = 3.75 m, then the gateway intervenes; and the corrections are the offline loop's with
    CAN quantisation, bit for bit (the processes change nothing), and so is GWC_Active: off
    while the gateway arms (INIT, STANDBY), then on for good, within 50 cycles. The reference is
    the one ``rda hil`` computed on the host for this code (:mod:`tests.hil.references`), so the
    nodes in the guest reproduce the loop computed on another CPU.
    """
    bus_run = lockstep(clean_run)
    check_lockstep_complete(bus_run, STEPS)
    first_unsafe = check_on_road_and_zero_while_safe(
        bus_run.correction_rad, bus_run.y_cg_m, bus_run.y_la_desired_true_m
    )
    expected = reference[clean_run.scenario]
    np.testing.assert_array_equal(bus_run.correction_rad, expected.correction_rad)
    # inactive while the gateway arms (INIT, STANDBY), then active for good
    np.testing.assert_array_equal(bus_run.correction_active, expected.active)
    first_active = int(np.argmax(bus_run.correction_active))
    assert 0 < first_active < 50 and bus_run.correction_active[first_active:].all()
    assert clean_run.gateway["mode_cycles"]["DEGRADED"] == 0
    print(f"{clean_run.name}: first unsafe at cycle {first_unsafe}, max |y_cg| "
          f"{np.max(np.abs(bus_run.y_cg_m)):.3f} m")  # fmt: skip


# --- 3. kernel receive filters ---------------------------------------------------------------


def check_gateway_reads_only_its_ids(run: NodeRun) -> None:
    gateway, vehicle = run.gateway, run.vehicle
    assert gateway["unknown_received"] == 0
    assert set(gateway["received"]) == {t.__name__ for t in GATEWAY_READS}
    injected = Counter(m.arbitration_id for m in run.injected)
    for frame_type in GATEWAY_READS:
        name = frame_type.__name__
        expected = vehicle["sent"][name] + injected[ID[frame_type]]
        assert gateway["received"][name] == expected, name


@group("fig10")
def test_kernel_filters_give_the_gateway_only_its_inputs(fig10_run: NodeRun) -> None:
    """The nodes' sockets filter in the kernel, so the gateway never reads a frame it does
    not need, although SimTruth (1500 frames), its own outputs and the test's markers flow.

    Expected: while the run goes, the kernel's receive lists (/proc/net/can) hold exactly
    one single-ID, 11-bit filter per ID the gateway (0x110, 0x120, 0x130, 0x140, 0x500) and the
    vehicle (0x100, 0x300) read, more than before the nodes started, and no node socket
    receives everything (rcvlist_all holds only the sockets it held before: candump's). The
    gateway's stats: unknown_received 0, and received counts equal, ID by ID, to what the
    vehicle sent.
    """
    run = fig10_run
    added = Counter(run.filters_during) - Counter(run.filters_before)
    ids = sorted(can_id for can_id, _ in added.elements())
    assert ids == sorted([*gateway_receive_ids(CODEC), *vehicle_receive_ids(CODEC)]), added
    assert all(mask & 0x7FF == 0x7FF for _, mask in added), added
    assert run.receive_all_during == run.receive_all_before
    check_gateway_reads_only_its_ids(run)
    logged = Counter(m.arbitration_id for m in run.frames)
    assert logged[ID[SimTruth]] == STEPS


# --- 4. injection with can-utils -------------------------------------------------------------


def e2e_frame(frame: Frame, counter: int) -> can.Message:
    """``frame`` with a valid CRC for ``counter``, as a node of the project would send it."""
    msg = CODEC.encode(frame, counter % COUNTER_MODULO)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=msg.data)


def with_bad_crc(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[0] ^= 0xFF
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data)


def counter_of(monitor: BusMonitor, frame_type: type[Frame]) -> int:
    msg = monitor.last(ID[frame_type])
    assert msg is not None, f"no {frame_type.__name__} seen yet"
    decoded = CODEC.decode(msg)
    assert decoded is not None and decoded.counter is not None
    return decoded.counter


def correcting(monitor: BusMonitor, at_least_rad: float = 0.0) -> bool:
    """The gateway's latest correction is active and larger than ``at_least_rad`` (and not 0)."""
    frame = monitor_frame(monitor, GatewayCorrection)
    if not isinstance(frame, GatewayCorrection) or not frame.active:
        return False
    size = abs(frame.delta_correction_rad)
    return size > 0.0 and size >= at_least_rad


def all_answered(monitor: BusMonitor) -> bool:
    """The gateway has answered every SimSync so far (one correction each, in lock step)."""
    return monitor.count(ID[GatewayCorrection]) >= monitor.count(ID[SimSync])


def inject_during_fig10(r: Running) -> None:
    """Three injections at three points of a fig10 run (the tests state what must follow)."""
    # A, in the safe phase: garbage on three of the gateway's inputs
    r.monitor.wait_until(lambda m: r.cycle() >= 100 or not r.vehicle.alive(), "cycle 100")
    r.vehicle.pause()
    r.barrier("garbage")
    r.notes["garbage_after_cycle"] = r.cycle()
    speed_counter = counter_of(r.monitor, VehicleSpeed)
    short = e2e_frame(SteeringAngle(1.0 * RAD_PER_DEG), 0)
    r.inject(can.Message(arbitration_id=ID[SteeringAngle], is_extended_id=False,
                         data=bytes(short.data[:7])))  # fmt: skip  # DLC 7
    r.inject(with_bad_crc(e2e_frame(CameraLane(2.0, 20.0), 0)))
    r.inject(e2e_frame(VehicleSpeed(27.5), speed_counter + 5))  # CRC right, counter +5
    r.vehicle.resume()

    # B, while the gateway corrects: spoofed corrections on its own output ID. The gateway
    # is let answer the vehicle's last SimSync first, so that answer is the last real counter.
    r.monitor.wait_until(lambda m: correcting(m) or not r.vehicle.alive(), "a correction")
    r.vehicle.pause()
    r.monitor.wait_until(lambda m: all_answered(m) or not r.gateway.alive(), "the answer")
    r.barrier("spoof")
    r.notes["spoof_after_cycle"] = r.cycle()
    counter = counter_of(r.monitor, GatewayCorrection)
    r.inject(with_bad_crc(e2e_frame(GatewayCorrection(SPOOF_RAD, True), counter + 1)))
    r.inject(e2e_frame(GatewayCorrection(SPOOF_RAD, True), counter + 6))  # CRC right, jump
    r.vehicle.resume()

    # C, later: a full-rate stream of foreign frames while the lock step goes on
    start = r.notes["spoof_after_cycle"] + 50
    r.monitor.wait_until(lambda m: r.cycle() >= start or not r.vehicle.alive(), "flood")
    r.notes["flood_after_cycle"] = r.cycle()
    cangen(r.channel, "-g", "0", "-I", f"{FLOOD_ID:03X}", "-L", "8", "-D", "i",
           "-n", str(FLOOD_FRAMES))  # fmt: skip
    r.notes["flood_done_cycle"] = r.cycle()


@pytest.fixture(scope="module")
def injected_run(vcan_required: str, hil_out: Path) -> NodeRun:
    return run_nodes(hil_out, vcan_required, "fig10-injected", "fig10", during=inject_during_fig10)


@group("injected")
def test_garbage_on_the_inputs_is_counted_and_flagged_and_changes_nothing(
    injected_run: NodeRun, reference: References
) -> None:
    """``cansend`` with the vehicle frozen at cycle >= 100 (safe phase): SteeringAngle with DLC
    7, CameraLane with a bad CRC, VehicleSpeed with a right CRC but its counter 5 ahead.

    Expected: the gateway counts exactly one LENGTH_ERROR (SteeringAngle), one CRC_ERROR
    (CameraLane) and two WRONG_SEQUENCE (VehicleSpeed: the jump, then the next real frame,
    after which it is in step again), and nothing else; it latches none of them, so it never
    goes DEGRADED and its corrections until the spoofing (test below) are bit for bit the
    offline reference's; in the log, the E2E fault bit is set in the 1-3 GatewayStatus frames
    right after the garbage and in no other; the gateway runs all 1500 cycles and exits 0;
    the car stays on the road, with exactly 0.0 correction while the driver's path is safe.
    """
    run = injected_run
    e2e: dict[str, dict[str, int]] = run.gateway["e2e"]
    sent: dict[str, int] = run.vehicle["sent"]
    expected_errors: dict[str, dict[str, int]] = {
        "SteeringAngle": {"length_error": 1},
        "CameraLane": {"crc_error": 1},
        "VehicleSpeed": {"wrong_sequence": 2},
        "ActuatorStatus": {},
        "SimSync": {},
    }
    for name, errors in expected_errors.items():
        failed = {k: n for k, n in e2e[name].items() if k not in ("ok", "invalid_data") and n}
        assert failed == errors, f"{name}: {e2e[name]}"
        missed = 1 if name == "VehicleSpeed" else 0  # the real frame right after the jump
        assert e2e[name]["ok"] == sent[name] - missed, f"{name}: {e2e[name]}"
    assert run.gateway["cycles"] == STEPS
    assert run.gateway["mode_cycles"]["DEGRADED"] == 0

    got = series(run.node_frames(), STEPS)
    spoofed_at = run.notes["spoof_after_cycle"]
    expected = reference["fig10"].correction_rad
    np.testing.assert_array_equal(got.correction_rad[:spoofed_at], expected[:spoofed_at])
    check_on_road_and_zero_while_safe(got.correction_rad, got.y_cg_m, got.y_la_desired_true_m)

    garbage_at = run.notes["garbage_after_cycle"]
    flagged = [k for k, status in got.statuses if Faults.E2E_ERROR in status.faults]
    assert 1 <= len(flagged) <= 3, f"statuses with the E2E bit at cycles {flagged}"
    assert all(garbage_at <= k <= garbage_at + 30 for k in flagged), (garbage_at, flagged)


@group("injected")
def test_spoofed_corrections_are_never_applied(injected_run: NodeRun) -> None:
    """``cansend`` on the gateway's own output ID 0x100 while the real gateway is correcting,
    with the vehicle frozen: a 2 deg correction with a bad CRC, and one with a right CRC but
    its counter 5 past the real gateway's.

    Expected: SecOC drops both before E2E sees them (the right-CRC spoof has no valid MAC):
    the vehicle's SecOC counts two failures, its E2E counts nothing but OK, and neither spoof
    is taken for an answer, so no command is missing and nothing is stale (before SecOC the
    right-CRC spoof was taken for the cycle's answer, though not a usable one). In the log, every
    ActuatorStatus's applied angle is exactly (same 0.001 deg scale) the real correction of
    the cycle before, or of the cycle before that, or the previous applied value: the real
    answer the vehicle did not wait for can come in late and be taken for the next cycle's
    (a GatewayCorrection carries no cycle number), so the loop may run a cycle behind for a
    while. 2 deg never appears, and the applied angle is exactly 0.0 while the driver's path
    is safe.
    """
    run = injected_run
    vehicle = run.vehicle
    e2e = vehicle["e2e"]["GatewayCorrection"]
    errors = {k: n for k, n in e2e.items() if k != "ok" and n}
    assert errors == {}, e2e
    secoc = vehicle["secoc"]
    assert sum(n for k, n in secoc.items() if k != "ok") == 2, secoc
    assert secoc["ok"] == e2e["ok"]  # every genuine correction was accepted
    assert vehicle["cycles"] == STEPS and vehicle["sync_timeouts"] == 0
    missing = vehicle["commands_missing"]
    assert missing == 0 and vehicle["commands_applied"] == STEPS
    assert 0 < vehicle["inactive_corrections"] < 50  # the arming cycles release the wheel
    assert vehicle["stale_corrections"] == 0

    got = series(run.node_frames(), STEPS)
    assert len(got.actuator) == STEPS
    assert not any(a.rate_limited or a.saturated for a in got.actuator)
    applied = np.array([a.delta_applied_rad for a in got.actuator])
    assert np.max(np.abs(applied)) < SPOOF_RAD / 2
    commanded = got.correction_rad
    # ActuatorStatus(k) shows the step with cycle k-1's command, which reached the wheel after
    # the actuator's own latency (vehicle_sim/sensors.py): applied[k] = commanded[k-1-L]
    L = round(DEFAULT_CHAIN.actuator_latency_s / DT_S)
    follows = applied[2 + L :] == commanded[1 : -1 - L]
    lags = applied[2 + L :] == commanded[: -2 - L]
    holds = applied[2 + L :] == applied[1 + L : -1]
    real = follows | lags | holds
    assert np.all(real), 2 + np.flatnonzero(~real)
    print(f"commands missing {missing}; cycles applied late or held: {np.count_nonzero(~follows)}")
    assert np.all(applied[:2] == 0.0)
    first_unsafe = first_unsafe_cycle(got.y_la_desired_true_m)
    assert np.all(applied[: first_unsafe + 1] == 0.0)
    assert run.notes["spoof_after_cycle"] >= first_unsafe  # it came while correcting


@group("injected")
def test_a_flood_of_foreign_frames_never_reaches_the_gateway(injected_run: NodeRun) -> None:
    """``cangen vcan0 -g 0 -I 111 -L 8 -n 20000``: 20,000 frames at full rate on 0x111, an ID
    not in the DBC next to the gateway's SteeringAngle input 0x110, while the lock step runs.

    Expected: all 20,000 are in candump's log, inside the run (between its first and last
    SimSync); the run completes (1500 cycles, no sync timeout, both nodes exit 0); and the
    gateway's kernel filter means it never sees one: unknown_received 0, and on each input ID
    it received exactly what the vehicle sent plus the garbage frames the test sent there.
    """
    run = injected_run
    flood = [i for i, m in enumerate(run.frames) if m.arbitration_id == FLOOD_ID]
    assert len(flood) == FLOOD_FRAMES
    syncs = [i for i, m in enumerate(run.frames) if m.arbitration_id == ID[SimSync]]
    assert syncs[0] < flood[0] and flood[-1] < syncs[-1], "the flood was not during the run"
    among = sum(1 for i in syncs if flood[0] < i < flood[-1])
    print(f"{among} SimSync frames among the flood's; notes {run.notes}")
    assert run.vehicle["cycles"] == STEPS and run.vehicle["sync_timeouts"] == 0
    assert run.gateway["cycles"] == STEPS
    check_gateway_reads_only_its_ids(run)


# --- 4b. a recorded drive replayed with canplayer -------------------------------------------


def replay_recorded_corrections(recording: Path) -> Callable[[Running], None]:
    """``during``: play ``recording`` (GatewayCorrection frames only) onto vcan0 with
    can-utils' canplayer, 5 ms apart, while the run goes on."""

    def play(r: Running) -> None:
        r.monitor.wait_until(lambda m: r.cycle() >= 50 or not r.vehicle.alive(), "cycle 50")
        out = subprocess.run(
            [can_tool("canplayer"), "-I", str(recording), "-t", "-g", "5"],
            capture_output=True, text=True, timeout=HANG_S,
        )  # fmt: skip
        r.notes["canplayer_exit"] = out.returncode
        r.notes["canplayer_stderr"] = out.stderr.strip()[-200:]

    return play


@pytest.fixture(scope="module")
def replayed_run(vcan_required: str, hil_out: Path, fig10_run: NodeRun) -> NodeRun:
    """A safe driver (gentle-weave); the car and the gateway resume their SecOC freshness
    (the gateway from 100000, the actuator having accepted up to 99999) as after an earlier
    drive; meanwhile canplayer replays the corrections of the fig10 drive recorded above."""
    lines = [ln for ln in fig10_run.log_path.read_text().splitlines() if " 100#" in ln]
    recording = hil_out / "candump" / "fig10-corrections.log"
    recording.write_text("\n".join(lines) + "\n")
    return run_nodes(
        hil_out, vcan_required, "gentle-weave-replayed", "gentle-weave",
        during=replay_recorded_corrections(recording), freshness_seed=100000,
        actuator_seed=99999,
    )  # fmt: skip


@group("fig10")
def test_a_recorded_drive_replayed_with_canplayer_is_refused(
    replayed_run: NodeRun, fig10_run: NodeRun
) -> None:
    """Expected: canplayer sent every recorded correction (they carried fig10's non-zero
    angles, with valid CRCs, counters and MACs of their own drive); the actuator accepted every
    correction of this drive and none of the recording (each is refused by SecOC as replayed,
    stale or with a MAC that does not fit the freshness it would stand for), so the applied
    angle of this safe drive is exactly 0.0 throughout; the run completes."""
    run = replayed_run
    assert run.notes["canplayer_exit"] == 0, run.notes
    recorded = of_type(fig10_run.frames, GatewayCorrection)
    assert any(c.delta_correction_rad != 0.0 for c in recorded)
    vehicle = run.vehicle
    secoc = vehicle["secoc"]
    genuine = run.gateway["sent"]["GatewayCorrection"]
    assert vehicle["received"]["GatewayCorrection"] == sum(secoc.values())
    assert secoc["ok"] in (genuine - 1, genuine)  # the last words may come after the car stops
    replayed = sum(1 for m in run.frames if m.arbitration_id == ID[GatewayCorrection]) - genuine
    assert replayed >= len(recorded) - 1, (replayed, len(recorded))
    # every correction the actuator read that was not this drive's was refused (the actuator
    # reads only while it runs: frames played while it waits for an answer can queue past its
    # socket buffer, and those after its last cycle are never read)
    rejected = sum(n for k, n in secoc.items() if k != "ok")
    assert rejected == vehicle["received"]["GatewayCorrection"] - secoc["ok"] > 100, secoc
    cycles = vehicle["steps_planned"]
    assert vehicle["cycles"] == cycles and vehicle["sync_timeouts"] == 0
    applied = [a.delta_applied_rad for a in of_type(run.frames, ActuatorStatus)]
    assert len(applied) == cycles and set(applied) == {0.0}


# --- 5. the gateway killed and restarted -----------------------------------------------------

RESTART_SYNC_TIMEOUT_S = 1.0
ACTUATOR = ActuatorConfig()  # its timeout and rate; the latency is the chain's
#: kill the gateway once it commands this much (fig9 peaks near 1 deg), so the actuator has a
#: real correction to drop, over a rate-limited ramp
KILL_AT_RAD = 0.25 * RAD_PER_DEG  # fig9's correction peaks at ~0.43 deg with the lead-lag


def kill_and_restart_gateway(r: Running) -> None:
    """SIGKILL the gateway while it corrects (>= 0.25 deg); let the actuator time out by itself;
    freeze the vehicle while a new gateway starts (a minute of imports in the guest); go on.

    Freezing makes the number of cycles without a gateway independent of how long the new
    one takes to start: without it, every second of imports would be another second of
    simulated driving without a correction (one cycle per --sync-timeout).
    """
    r.monitor.wait_until(lambda m: correcting(m, KILL_AT_RAD) or not r.vehicle.alive(), "0.25 deg")
    r.notes["kill_exit_status"] = r.gateway.kill()
    r.barrier("killed")
    r.notes["killed_after_cycle"] = r.cycle()

    def timed_out(m: BusMonitor) -> bool:
        status = monitor_frame(m, ActuatorStatus)
        return isinstance(status, ActuatorStatus) and status.state is ActuatorState.TIMEOUT_ZERO

    r.monitor.wait_until(lambda m: timed_out(m) or not r.vehicle.alive(), "TIMEOUT_ZERO")
    r.vehicle.pause()
    r.barrier("paused")
    r.notes["paused_after_cycle"] = r.cycle()
    statuses = r.monitor.count(ID[GatewayStatus])
    started = time.monotonic()
    # the same freshness file: the new gateway resumes above every SecOC freshness value the
    # old one sent, so the actuator accepts it (a gateway starting at 0 would be refused)
    gateway = r.nodes.start_planned(
        "gateway-restarted", "gateway", NodePlan(clock="sync"),
        "--freshness-file", str(r.state / FRESHNESS),
    )  # fmt: skip
    r.monitor.wait_until(
        lambda m: m.count(ID[GatewayStatus]) > statuses or not gateway.alive(),
        "the new gateway's hello",
    )
    assert gateway.alive(), gateway.tail()
    r.notes["restart_s"] = time.monotonic() - started
    r.gateway = gateway
    r.vehicle.resume()


@pytest.fixture(scope="module")
def restart_run(vcan_required: str, hil_out: Path) -> NodeRun:
    return run_nodes(
        hil_out, vcan_required, "fig9-restart", "fig9",
        vehicle_args=["--sync-timeout", str(RESTART_SYNC_TIMEOUT_S),
                      "--actuator-timeout", str(ACTUATOR.timeout_s)],
        during=kill_and_restart_gateway,
    )  # fmt: skip


def sync_cycles(frames: Sequence[can.Message]) -> list[int]:
    return [f.cycle for f in of_type(frames, SimSync)]


@group("restart")
def test_killed_gateway_actuator_zeroes_and_a_restarted_gateway_takes_over(
    restart_run: NodeRun,
) -> None:
    """fig9, vehicle --sync-timeout 1 s: the gateway is SIGKILLed while it corrects; once the
    actuator reports TIMEOUT_ZERO the vehicle is frozen, a new gateway process starts, and the
    vehicle goes on when the new gateway says hello.

    Expected, from the log, in simulated time: the killed gateway sends nothing more (no last
    words); within the actuator timeout (50 ms) plus two cycles of its last correction, the
    ActuatorStatus frames show TIMEOUT_ZERO, and applied exactly 0.0 within that plus the
    rate-limit ramp; they stay TIMEOUT_ZERO at 0.0 until the new gateway's first correction
    (it arms first, INIT and STANDBY, answering with GWC_Active = 0: a release, so the
    actuator is IDLE at 0.0 at most two cycles later, one if the vehicle's E2E check did not
    refuse the new gateway's first frame for its alive counter starting again at 0); then its
    corrections steer again (ACTIVE), and it never times out again; the car
    stays on the road all along (so it ends on it); the correction was exactly 0.0 while the
    driver's path was safe; the vehicle runs all 1500 cycles; the new gateway stops with its
    last words; and both surviving nodes exit 0.

    The bound is exact, not a tolerance: the actuator times out on the 6th period without a
    command (> 50 ms), and an ActuatorStatus reports the step of the cycle before. Zero
    follows after |applied| / (40 deg/s) more, the rate limit.
    """
    run = restart_run
    assert run.notes["kill_exit_status"] == -9
    assert run.vehicle["cycles"] == STEPS and run.vehicle["sync_timeouts"] > 0
    killed_at, paused_at = run.marker_index("killed"), run.marker_index("paused")
    before, after = run.frames[:killed_at], run.frames[paused_at:]
    nodes_before = [m for m in before if CODEC.frame_type(m.arbitration_id) is not None]
    nodes_after = [m for m in after if CODEC.frame_type(m.arbitration_id) is not None]
    gateway_ids = {ID[GatewayCorrection], ID[GatewayStatus]}
    assert not any(m.arbitration_id in gateway_ids for m in run.frames[killed_at:paused_at])

    # the old gateway answered SimSync(0), (1), ... until it was killed; no last words
    old = series(nodes_before, len(of_type(nodes_before, GatewayCorrection)))
    assert old.last_words == [] and old.correction[-1].active
    last_old = len(old.correction) - 1  # the cycle of its last correction
    assert old.correction[-1].delta_correction_rad != 0.0
    # the new one answered every SimSync after the freeze, in order, then said its last words
    new_syncs = sync_cycles(nodes_after)
    new = series(nodes_after, len(new_syncs))
    assert len(new.correction) == len(new_syncs) == STEPS - new_syncs[0]
    assert GatewayCorrection(0.0, False) in new.last_words
    assert any(isinstance(f, GatewayStatus) and f.mode is GatewayMode.OFF for f in new.last_words)

    whole = series([m for m in run.frames if CODEC.frame_type(m.arbitration_id)], 0)
    states = [a.state for a in whole.actuator]
    applied = np.array([a.delta_applied_rad for a in whole.actuator])
    assert len(states) == STEPS and len(whole.truth) == STEPS
    first_timeout = states.index(ActuatorState.TIMEOUT_ZERO)
    assert first_timeout > last_old
    assert (first_timeout - last_old) * DT_S <= ACTUATOR.timeout_s + 2 * DT_S + 1e-9
    ramp_s = abs(applied[last_old + 1]) / ACTUATOR.max_rate_rad_s
    first_zero = next(k for k in range(first_timeout, STEPS) if applied[k] == 0.0)
    # + the actuator's own latency (vehicle_sim/sensors.py): the zero target leaves its pipe late
    bound_s = ACTUATOR.timeout_s + DEFAULT_CHAIN.actuator_latency_s + ramp_s + 2 * DT_S
    assert (first_zero - last_old) * DT_S <= bound_s + 1e-9

    # ActuatorStatus(k) shows the step with cycle k-1's command; the new gateway's first
    # correction may be refused (WRONG_SEQUENCE: its alive counter starts again at 0, and the
    # vehicle resynchronises on it), so the actuator may wait one more cycle. The new gateway
    # answers while it arms with GWC_Active = 0, which releases the wheel: IDLE, not a timeout
    first_new = new_syncs[0]
    first_active = first_new + next(i for i, c in enumerate(new.correction) if c.active)
    gap = slice(first_timeout, first_new + 1)
    assert all(s is ActuatorState.TIMEOUT_ZERO for s in states[gap]), states[gap]
    assert np.all(applied[first_zero : first_active + 1] == 0.0)
    resumed = states[first_new + 2 :]
    assert resumed[0] is ActuatorState.IDLE, states[first_new:]
    assert ActuatorState.TIMEOUT_ZERO not in resumed and ActuatorState.ACTIVE in resumed
    assert np.count_nonzero(new.correction_rad) > 100

    y_cg = whole.y_cg_m
    assert np.max(np.abs(y_cg)) < HIGHWAY.road_border_m, f"max |y_cg| {np.max(np.abs(y_cg))}"
    first_unsafe = first_unsafe_cycle(whole.y_la_desired_true_m)
    assert last_old > first_unsafe and np.all(old.correction_rad[:first_unsafe] == 0.0)
    run.notes.update(last_old_cycle=last_old, first_timeout=first_timeout,
                     first_zero=first_zero, first_new_active=first_active,
                     max_abs_y_cg_m=float(np.max(np.abs(y_cg))))  # fmt: skip
    print(f"restart: {run.notes}")
