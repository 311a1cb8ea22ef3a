"""End to end: the gateway and the vehicle nodes together on a bus.

The scenario checks live in :mod:`tests.bus_scenarios` and take a bus factory, so the HIL tier
reruns them on SocketCAN ``vcan0``. Here they run on python-can's in-process ``virtual`` bus and
through a python-can-remote hub (both nodes in threads of this process), and then as two
``rda`` processes through the hub, as ``rda run`` will start them.

Nothing here depends on how fast the machine is: the lock step orders every frame, and the
timeouts only bound how long a broken test hangs.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path

import can
import pytest

from busnode.bus import open_bus, shutdown_bus
from dbc.codec import Codec, GatewayCorrection, GatewayMode, GatewayStatus, ModeReason, SimSync
from gateway.control_law import ControlLaw, LawConfig
from gateway.controller import load_bank
from gateway.node import GatewayNode, gateway_receive_ids
from rda.remote_hub import RemoteHub
from tests.bus_scenarios import (
    BusFactory,
    check_chain_reproduces_offline,
    check_fig10_reproduces_offline,
    check_lockstep_complete,
    run_lockstep,
)
from timing.clock import MonotonicClock
from vehicle_model.params import NOMINAL
from vehicle_sim.node import VehicleNode, vehicle_receive_ids
from vehicle_sim.scenarios import get_scenario
from vehicle_sim.sensors import SensorChain
from vehicle_sim.simulator import VehicleSimulator

CODEC = Codec.default()
HANG_S = 300.0  # only bounds a hang


@pytest.fixture(scope="module")
def hub() -> Iterator[RemoteHub]:
    with RemoteHub() as running:
        yield running


@pytest.fixture(params=["virtual", "remote"])
def bus_factory(request: pytest.FixtureRequest) -> BusFactory:
    """New buses on one fresh channel of the transport under test."""
    if request.param == "virtual":
        kwargs = {"interface": "virtual", "channel": f"loop-{uuid.uuid4().hex[:12]}"}
    else:  # a fresh hub per test would cost a second; the module's hub is idle between tests
        kwargs = request.getfixturevalue("hub").bus_kwargs

    def factory(receive_ids: Sequence[int] | None) -> can.BusABC:
        return open_bus(kwargs, receive_ids=receive_ids)

    return factory


def test_fig10_on_the_bus_reproduces_the_offline_run(bus_factory: BusFactory) -> None:
    check_fig10_reproduces_offline(bus_factory)


def test_another_camera_chain_on_the_bus_reproduces_the_offline_run(
    bus_factory: BusFactory,
) -> None:
    chain = SensorChain(camera_latency_s=0.05, camera_noise_m=0.05, camera_seed=7)
    check_chain_reproduces_offline(bus_factory, chain)


def test_method_none_leaves_the_road_with_zero_correction(bus_factory: BusFactory) -> None:
    run = run_lockstep(bus_factory, "fig9", "none", duration_s=4.0)
    check_lockstep_complete(run, 400)
    assert (run.correction_rad == 0.0).all()
    modes = run.gateway["mode_cycles"]
    assert modes["INIT"] + modes["STANDBY"] + modes["ACTIVE"] == 400  # never a fault
    assert modes["ACTIVE"] > 300  # armed within the first 0.5 s, and exactly zero throughout


def test_wall_clock_nodes_run_side_by_side() -> None:
    """Both nodes in real time: a smoke test of the wall loops (no timing is asserted)."""
    channel = {"interface": "virtual", "channel": f"wall-{uuid.uuid4().hex[:12]}"}
    gateway_bus = open_bus(channel, receive_ids=gateway_receive_ids(CODEC))
    vehicle_bus = open_bus(channel, receive_ids=vehicle_receive_ids(CODEC))
    try:
        bank = load_bank()
        gateway = GatewayNode(gateway_bus, CODEC, ControlLaw(bank, LawConfig()), MonotonicClock())
        sim = VehicleSimulator(get_scenario("fig9"), NOMINAL, bank.dt_s)
        vehicle = VehicleNode(
            vehicle_bus, CODEC, sim, MonotonicClock(), clock_mode="wall", duration_s=0.5
        )
        stop = threading.Event()
        thread = threading.Thread(target=gateway.run, args=(stop,))
        thread.start()
        vehicle.run(stop)
        stop.set()
        thread.join(timeout=HANG_S)
    finally:
        shutdown_bus(gateway_bus)
        shutdown_bus(vehicle_bus)
    assert not thread.is_alive()
    assert vehicle.cycles == 50 and gateway.cycles > 0
    assert vehicle.received.get("GatewayCorrection", 0) > 0
    assert gateway.received["SteeringAngle"] > 0
    assert gateway.bus_lost is None and vehicle.bus_lost is None
    assert gateway.mode is GatewayMode.OFF


# --- two processes through the remote hub ---------------------------------------------------


def rda(*args: str) -> list[str]:
    return [sys.executable, "-m", "rda.cli", *args]


def node_process(argv: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen[str]) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err


def test_two_processes_in_lock_step_through_the_hub(tmp_path: Path) -> None:
    gateway_stats, vehicle_stats = tmp_path / "gateway.json", tmp_path / "vehicle.json"
    with RemoteHub() as hub:
        bus = ["--interface", "remote", "--channel", hub.url]
        gateway = node_process(
            rda("gateway", "--clock", "sync", "--duration", "3", "--stats-json",
                str(gateway_stats), *bus)
        )  # fmt: skip
        vehicle = node_process(
            rda("vehicle", "--clock", "sync", "--scenario", "fig9", "--duration", "3",
                "--stats-json", str(vehicle_stats), *bus)
        )  # fmt: skip
        vehicle_status, vehicle_err = finish(vehicle)
        gateway_status, gateway_err = finish(gateway)
    for err in (vehicle_err, gateway_err):
        assert "Traceback" not in err and "not properly shut down" not in err, err
    assert vehicle_status == 0, vehicle_err
    assert gateway_status == 0, gateway_err
    g, v = json.loads(gateway_stats.read_text()), json.loads(vehicle_stats.read_text())
    assert v["sent"]["SimSync"] == 300 and v["cycles"] == 300
    assert g["cycles"] == v["sent"]["SimSync"]  # one cycle, one correction per sync ...
    assert g["sent"]["GatewayCorrection"] == v["sent"]["SimSync"] + 1  # ... + the last zero
    assert v["sync_timeouts"] == 0 and v["commands_applied"] == 300
    # the arming cycles' answers release the wheel (GWC_Active 0)
    assert v["inactive_corrections"] == g["mode_cycles"]["INIT"] + g["mode_cycles"]["STANDBY"]
    assert g["received"]["SimSync"] == 300 and g["mode_cycles"]["DEGRADED"] == 0
    assert g["e2e"]["SteeringAngle"]["ok"] == 300


def test_sigterm_stops_the_gateway_with_its_last_words() -> None:
    with RemoteHub() as hub:
        listener = open_bus(hub.bus_kwargs)
        try:
            gateway = node_process(
                rda("gateway", "--clock", "sync", "--interface", "remote", "--channel", hub.url)
            )
            hello = listener.recv(timeout=HANG_S)  # it is up: it says so until the first sync
            assert hello is not None and CODEC.decode(hello) is not None
            gateway.send_signal(signal.SIGTERM)
            status, err = finish(gateway)
            frames: list[object] = []
            while not frames or getattr(frames[-1], "mode", None) is not GatewayMode.OFF:
                msg = listener.recv(timeout=HANG_S)
                assert msg is not None, f"no status with mode OFF after {frames}"
                decoded = CODEC.decode(msg)
                assert decoded is not None and decoded.ok
                frames.append(decoded.frame)
        finally:
            shutdown_bus(listener)
    assert status == 0, err
    assert "Traceback" not in err and "not properly shut down" not in err, err
    assert frames[-2] == GatewayCorrection(0.0, False)
    last = frames[-1]
    assert isinstance(last, GatewayStatus) and last.mode is GatewayMode.OFF


def test_a_lost_hub_is_reported_and_exits_1_without_traceback() -> None:
    hub = RemoteHub()
    hub.start()
    try:
        listener = open_bus(hub.bus_kwargs)
        try:
            gateway = node_process(
                rda("gateway", "--clock", "sync", "--interface", "remote", "--channel", hub.url)
            )
            assert listener.recv(timeout=HANG_S) is not None  # the gateway is up
        finally:
            shutdown_bus(listener)
        hub.stop()
        status, err = finish(gateway)
    finally:
        hub.stop()
    assert status == 1, err
    assert "Traceback" not in err and "not properly shut down" not in err, err
    assert "CAN bus lost" in err


def lockstep_sequence(log: Path, codec: Codec) -> list[tuple[int, object]]:
    """A lock-step log from SimSync(0) on, as (ID, decoded frame): what two runs of the same
    plan must share (the bytes of GatewayStatus differ with the number of hellos before it,
    which is wall-clock time: each advances its alive counter)."""
    from rda.logs import read_log

    frames = read_log(log)
    sync_id = codec.frame_id(SimSync)
    start = next(i for i, m in enumerate(frames) if m.arbitration_id == sync_id)
    out: list[tuple[int, object]] = []
    for m in frames[start:]:
        decoded = codec.decode(m)
        assert decoded is not None and decoded.ok, m
        out.append((m.arbitration_id, decoded.frame))
    return out


def test_two_runs_of_one_plan_over_the_hub_log_the_same_frames_in_the_same_order(
    tmp_path: Path,
) -> None:
    """Two processes through the hub, as ``rda run --transport remote`` runs them, twice.

    Expected: the two logs hold the same frames in the same order, every cycle's gateway
    frames before the car's next ones. The gateway sends its answer (GatewayCorrection) last:
    it releases the car's next period, so a GatewayStatus sent after it raced the car's next
    frames through the hub, and landed a cycle late in about one log in two (then a fault's
    reaction time, read from the log, moved by 10 ms between two runs of one plan)."""
    from rda.orchestrate import RunConfig, run
    from rda.wiring import NodePlan

    codec = Codec.default()
    plan = NodePlan(scenario="fig9", duration_s=6.0, inject=("camera-dropout@4.0-4.3",))
    logs = [tmp_path / f"{i}.log" for i in range(2)]
    for log in logs:
        result = run(RunConfig(plan, "remote", log_path=log))
        assert result.vehicle_stats["sync_timeouts"] == 0
    first, second = (lockstep_sequence(log, codec) for log in logs)
    assert len(first) > 600 * 5
    assert first == second
    status_id, correction_id = codec.frame_id(GatewayStatus), codec.frame_id(GatewayCorrection)
    statuses = [i for i, (fid, _) in enumerate(first) if fid == status_id]
    assert len(statuses) > 60  # 10 Hz, and the spontaneous ones on the dropout's mode changes
    # each cycle's status right before its answer; the run's last words end the log
    assert all(first[i + 1][0] == correction_id for i in statuses[:-1])
    assert statuses[-1] == len(first) - 1


def test_the_one_thread_run_in_process_logs_what_two_processes_over_the_hub_log(
    tmp_path: Path,
) -> None:
    """``rda run --transport virtual`` in lock step runs the gateway and the logger in the
    car's thread, whenever the car waits (rda.inprocess); ``remote`` runs two processes
    through the hub. Expected: the same frames in the same order from SimSync(0) on, with a
    camera dropout's mode changes and spontaneous statuses in it; every frame each node sent
    in the log; and the gateway's counts as the process's."""
    from rda.orchestrate import RunConfig, run
    from rda.wiring import NodePlan

    codec = Codec.default()
    plan = NodePlan(scenario="fig9", duration_s=6.0, inject=("camera-dropout@4.0-4.3",))
    results = {
        transport: run(RunConfig(plan, transport, log_path=tmp_path / f"{transport}.log"))
        for transport in ("virtual", "remote")
    }
    virtual, remote = (
        lockstep_sequence(tmp_path / f"{t}.log", codec) for t in ("virtual", "remote")
    )
    assert len(virtual) > 600 * 5
    assert virtual == remote
    one = results["virtual"]
    assert one.vehicle_stats["sync_timeouts"] == 0
    sent = sum(one.gateway_stats["sent"].values()) + sum(one.vehicle_stats["sent"].values())
    assert one.frames_logged == sent
    g_one, g_two = (results[t].gateway_stats for t in ("virtual", "remote"))
    for key in ("cycles", "mode_cycles", "spontaneous_statuses", "max_abs_correction_rad"):
        assert g_one[key] == g_two[key], key


def test_a_gateway_stall_is_the_same_in_one_process_and_in_two_over_the_hub(
    tmp_path: Path,
) -> None:
    """``--inject gateway-stall@6.0-6.3`` on fig10, told to both nodes (the two processes get
    it on their command lines). Expected in both transports: the same frames in the same
    order, no answer over the stall's 30 cycles and no wait for one (no sync timeout), and
    then the deadline supervision's FAULT for 80 cycles and the restart to ACTIVE."""
    from rda.orchestrate import RunConfig, run
    from rda.wiring import NodePlan

    codec = Codec.default()
    plan = NodePlan(scenario="fig10", duration_s=8.0, gateway_stalls=((6.0, 6.3),))
    results = {
        transport: run(RunConfig(plan, transport, log_path=tmp_path / f"{transport}.log"))
        for transport in ("virtual", "remote")
    }
    virtual, remote = (
        lockstep_sequence(tmp_path / f"{t}.log", codec) for t in ("virtual", "remote")
    )
    assert virtual == remote
    for result in results.values():
        g, v = result.gateway_stats, result.vehicle_stats
        assert g["deadlines"]["stalled_cycles"] == v["stalled_cycles"] == 30
        assert g["deadlines"]["fault_cycles"] == 80
        assert v["sync_timeouts"] == 0 and v["commands_missing"] == 30
        assert g["cycles"] == 800 - 30
        assert g["mode_cycles"]["FAULT"] == 80 and g["mode_cycles"]["ACTIVE"] > 0
    correction_id = codec.frame_id(GatewayCorrection)
    answers = sum(fid == correction_id for fid, _ in virtual)
    assert answers == 800 - 30 + 1  # and the last words


def test_a_gateway_stopped_in_real_time_faults_lets_go_and_comes_back(tmp_path: Path) -> None:
    """Both nodes as processes in real time on the hub (fig2: the gateway corrects at its
    authority). While it corrects, the gateway process is stopped (SIGSTOP) for 0.5 s and
    continued. Expected, whatever the machine's timing: its deadline supervision takes it to
    FAULT (INTERNAL_FAULT) and later through INIT back to ACTIVE; and after the stall, until
    INIT, neither its corrections nor the actuator's applied angle are ever more than one rate
    step from zero (the actuator let go during the stall: docs/safety.md H17), where the
    gateway used to take the wheel back up to its last output and fade it from there."""
    import os
    import time

    from dbc.codec import ActuatorStatus
    from gateway.limits import max_rate_rad_s
    from tests.wire_util import CORRECTION_HALF_LSB_RAD

    gateway_stats = tmp_path / "gateway.json"
    seen: list[tuple[float, object]] = []
    with RemoteHub() as hub:
        channel = {"interface": "remote", "channel": hub.url}
        bus = ["--interface", "remote", "--channel", hub.url]
        monitor = open_bus(channel)
        done = threading.Event()

        def record() -> None:
            while not done.is_set():
                msg = monitor.recv(timeout=0.1)
                decoded = CODEC.decode(msg) if msg is not None else None
                if decoded is not None and decoded.ok and decoded.frame is not None:
                    seen.append((time.monotonic(), decoded.frame))

        recorder = threading.Thread(target=record, name="monitor")
        recorder.start()
        try:
            gateway = node_process(
                rda("gateway", "--clock", "wall", "--stats-json", str(gateway_stats), *bus)
            )
            vehicle = node_process(
                rda("vehicle", "--clock", "wall", "--scenario", "fig2", "--duration", "5", *bus)
            )
            deadline = time.monotonic() + HANG_S
            while not any(
                isinstance(f, GatewayCorrection) and f.active and f.delta_correction_rad != 0.0
                for _, f in seen[-50:]
            ):
                assert time.monotonic() < deadline and vehicle.poll() is None, "never corrected"
                time.sleep(0.02)
            time.sleep(0.3)
            os.kill(gateway.pid, signal.SIGSTOP)
            time.sleep(0.5)
            os.kill(gateway.pid, signal.SIGCONT)
            vehicle_status, vehicle_err = finish(vehicle)
            gateway.send_signal(signal.SIGTERM)
            gateway_status, gateway_err = finish(gateway)
        finally:
            done.set()
            recorder.join(timeout=HANG_S)
            shutdown_bus(monitor)
    assert vehicle_status == 0, vehicle_err
    assert gateway_status == 0 and "Traceback" not in gateway_err, gateway_err
    assert json.loads(gateway_stats.read_text())["deadlines"]["fault_cycles"] > 0
    statuses = [(t, (f.mode, f.reason)) for t, f in seen if isinstance(f, GatewayStatus)]
    fault_t = next(t for t, s in statuses if s == (GatewayMode.FAULT, ModeReason.INTERNAL_FAULT))
    init_t = next(t for t, (m, _) in statuses if m is GatewayMode.INIT and t > fault_t)
    assert any(m is GatewayMode.ACTIVE and t > init_t for t, (m, _) in statuses)
    corrections = [(t, f) for t, f in seen if isinstance(f, GatewayCorrection)]
    gaps = [(b[0] - a[0], b[0]) for a, b in itertools.pairwise(corrections)]
    gap_s, resumed_t = max(gaps)
    assert gap_s > 0.3  # the stall, as the bus saw it
    step_rad = max_rate_rad_s(25.0) * 0.01 + 2 * CORRECTION_HALF_LSB_RAD
    after = [f for t, f in seen if resumed_t <= t < init_t]
    assert any(isinstance(f, GatewayCorrection) for f in after)
    for f in after:
        if isinstance(f, GatewayCorrection):
            assert abs(f.delta_correction_rad) <= step_rad, f
        elif isinstance(f, ActuatorStatus):
            assert abs(f.delta_applied_rad) <= step_rad, f
