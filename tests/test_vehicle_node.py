"""The vehicle node: the frame schedule, what it accepts as a command, and the actuator's guard.

A scripted gateway answers each SimSync on python-can's in-process virtual bus; the lock-step
protocol orders everything, so no test depends on how fast the machine is.
"""

from __future__ import annotations

import json
import math
import threading
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from busnode.bus import open_bus, shutdown_bus
from dbc.codec import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Codec,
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
from dbc.e2e import Counter
from rda import cli
from rda_base.units import RAD_PER_DEG
from tests.wire_util import CORRECTION_HALF_LSB_RAD, Signer, genuine
from timing.clock import FakeClock, MonotonicClock
from vehicle_model.params import NOMINAL
from vehicle_sim.actuator import ActuatorConfig
from vehicle_sim.node import VehicleNode, vehicle_receive_ids
from vehicle_sim.scenarios import get_scenario
from vehicle_sim.simulator import VehicleSimulator

PERIOD_S = 0.01
CODEC = Codec.default()
HANG_S = 60.0  # only bounds a hang

Answer = Callable[[int], list[can.Message]]


def decode(msg: can.Message) -> Frame:
    decoded = CODEC.decode(msg)
    assert decoded is not None and decoded.ok and decoded.frame is not None
    return decoded.frame


def simulator(scenario: str = "fig9", actuator: ActuatorConfig | None = None) -> VehicleSimulator:
    return VehicleSimulator(get_scenario(scenario), NOMINAL, PERIOD_S, actuator=actuator)


class ScriptedGateway:
    """Answers every SimSync(k) with ``answer(k)``, on its own bus, in a thread."""

    def __init__(self, bus: can.BusABC, answer: Answer) -> None:
        self.bus = bus
        self.answer = answer
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="scripted-gateway")

    def __enter__(self) -> ScriptedGateway:
        self.bus.send(CODEC.encode(GatewayStatus(GatewayMode.STANDBY, Faults(0), 0, 0.0), 0))
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=HANG_S)

    def _run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            frame = decode(msg)
            if isinstance(frame, SimSync):
                for reply in self.answer(frame.cycle):
                    self.bus.send(reply)


def corrections(values: Callable[[int], tuple[float, bool] | None]) -> Answer:
    """An answer function sending GatewayCorrection(*values(k)) with a proper alive counter,
    signed as the genuine gateway signs it (SecOC)."""
    counter = Counter()
    signer = Signer()

    def answer(k: int) -> list[can.Message]:
        value = values(k)
        if value is None:
            return []
        return [signer.sign(CODEC.encode(GatewayCorrection(*value, sync_cycle=k), counter.next()))]

    return answer


@pytest.fixture
def channel() -> dict[str, str]:
    return {"interface": "virtual", "channel": f"veh-{uuid.uuid4().hex[:12]}"}


@pytest.fixture
def buses(channel: dict[str, str]) -> Iterator[tuple[can.BusABC, can.BusABC, can.BusABC]]:
    """(the vehicle's filtered bus, the scripted gateway's bus, a logger bus)."""
    opened = [
        open_bus(channel, receive_ids=vehicle_receive_ids(CODEC)),
        open_bus(channel, receive_ids=[CODEC.frame_id(SimSync)]),
        open_bus(channel),
    ]
    try:
        yield opened[0], opened[1], opened[2]
    finally:
        for bus in opened:
            shutdown_bus(bus)


def logged(bus: can.BusABC) -> list[Frame]:
    """The good frames on the bus so far (forged ones are left out)."""
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        decoded = CODEC.decode(msg)
        if decoded is not None and decoded.ok and decoded.frame is not None:
            out.append(decoded.frame)
    return out


def run_sync(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
    answer: Answer,
    sim: VehicleSimulator,
    duration_s: float,
    sync_timeout_s: float = HANG_S,
) -> tuple[VehicleNode, list[Frame]]:
    vehicle_bus, gateway_bus, log_bus = buses
    node = VehicleNode(
        vehicle_bus,
        CODEC,
        sim,
        MonotonicClock(),
        clock_mode="sync",
        duration_s=duration_s,
        sync_timeout_s=sync_timeout_s,
        gateway_wait_s=HANG_S,
    )
    with ScriptedGateway(gateway_bus, answer):
        node.run(threading.Event())
    return node, logged(log_bus)


def truncated(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:7], is_extended_id=False)


def by_cycle(frames: list[Frame]) -> list[list[Frame]]:
    """The vehicle's frames grouped per cycle: each group ends with its SimSync."""
    groups: list[list[Frame]] = [[]]
    for frame in frames:
        if isinstance(frame, GatewayCorrection | GatewayStatus):
            continue
        groups[-1].append(frame)
        if isinstance(frame, SimSync):
            groups.append([])
    assert groups[-1] == []
    return groups[:-1]


# --- the frame schedule -------------------------------------------------------------------


def test_frame_schedule_over_one_second_matches_the_dbc_cycle_times(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    node, frames = run_sync(buses, corrections(lambda k: (0.0, True)), simulator(), 1.0)
    groups = by_cycle(frames)
    assert len(groups) == 100
    for k, group in enumerate(groups):
        assert isinstance(group[-1], SimSync) and group[-1].cycle == k  # SimSync last
        assert [type(f) for f in group[:-1]].count(SimSync) == 0
    for frame_type in (SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus, SimTruth):
        cycles = [k for k, g in enumerate(groups) if any(type(f) is frame_type for f in g)]
        every = round(CODEC.cycle_time_s(frame_type) / PERIOD_S)
        assert cycles == list(range(0, 100, every)), frame_type.__name__
        assert all(sum(type(f) is frame_type for f in g) <= 1 for g in groups)
    assert node.stats()["sent"] == {
        "SteeringAngle": 100,
        "CameraLane": 25,
        "VehicleSpeed": 50,
        "ActuatorStatus": 100,
        "SimTruth": 100,
        "SimSync": 100,
    }
    assert node.sync_timeouts == 0 and node.commands_applied == 100


def test_frames_carry_the_measurements(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    reference = simulator("fig10")
    expected = []
    for _ in range(8):
        m = reference.measure()
        expected.append((m, reference.car.y_cg_m, reference.shadow.y_la_m))
        reference.advance(0.0)
    _, frames = run_sync(buses, corrections(lambda k: (0.0, True)), simulator("fig10"), 0.08)
    for (m, y_cg, y_true), group in zip(expected, by_cycle(frames), strict=True):
        kinds = {type(f): f for f in group}
        steering, truth = kinds[SteeringAngle], kinds[SimTruth]
        assert isinstance(steering, SteeringAngle) and isinstance(truth, SimTruth)
        lsb_rad = 0.0005 * RAD_PER_DEG
        assert steering.delta_driver_rad == pytest.approx(m.delta_driver_rad, abs=lsb_rad)
        assert truth.y_cg_m == pytest.approx(y_cg, abs=0.0005)
        assert truth.y_la_desired_true_m == pytest.approx(y_true, abs=0.0005)
        if m.camera_new:
            camera = kinds[CameraLane]
            assert isinstance(camera, CameraLane)
            assert camera.y_la_m == pytest.approx(m.y_la_m, abs=0.0005)
            assert camera.look_ahead_m == pytest.approx(NOMINAL.x_la)


# --- what counts as a command -------------------------------------------------------------


def test_a_spoofed_correction_with_a_bad_crc_is_ignored(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    good = corrections(lambda k: (0.5 * RAD_PER_DEG, True))

    def spoof_then_answer(k: int) -> list[can.Message]:
        spoof = CODEC.encode(GatewayCorrection(4.0 * RAD_PER_DEG, True), (k + 3) % 16)
        data = bytearray(spoof.data)
        data[0] ^= 0x5A  # a forger without the Data ID cannot make the CRC
        forged = can.Message(arbitration_id=spoof.arbitration_id, data=data, is_extended_id=False)
        return [forged, *good(k)]

    sim = simulator()
    node, frames = run_sync(buses, spoof_then_answer, sim, 0.3)
    applied = [f.delta_applied_rad for f in frames if isinstance(f, ActuatorStatus)]
    # never the spoof's 4 deg
    assert max(applied) == pytest.approx(0.5 * RAD_PER_DEG, abs=CORRECTION_HALF_LSB_RAD)
    assert sim.actuator.output.delta_applied_rad == pytest.approx(0.5 * RAD_PER_DEG, abs=1e-6)
    secoc = node.stats()["secoc"]
    assert secoc["ok"] == 30 and sum(secoc.values()) == 60  # SecOC drops every spoof
    assert node.sync_timeouts == 0 and node.commands_applied == 30


def test_a_forged_correction_with_a_valid_crc_and_counter_is_ignored(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    """What E2E alone let through: an attacker who read the DBC's Data IDs computes a valid CRC,
    uses the next alive counter and the right sync cycle, and sends first. Without the key
    its MAC fails: the actuator applies only the genuine answers."""
    good = corrections(lambda k: (0.5 * RAD_PER_DEG, True))
    forger = Counter(start=0)

    def forge_then_answer(k: int) -> list[can.Message]:
        frame = GatewayCorrection(4.0 * RAD_PER_DEG, True, sync_cycle=k)
        data = bytearray(CODEC.encode(frame, forger.next()).data)
        data[4] = k & 0xFF  # even the right freshness: the MAC is what it cannot make
        return [can.Message(arbitration_id=0x100, data=data, is_extended_id=False), *good(k)]

    sim = simulator()
    node, frames = run_sync(buses, forge_then_answer, sim, 0.3)
    applied = [f.delta_applied_rad for f in frames if isinstance(f, ActuatorStatus)]
    assert max(applied) == pytest.approx(0.5 * RAD_PER_DEG, abs=CORRECTION_HALF_LSB_RAD)
    stats = node.stats()
    assert stats["secoc"]["auth_failed"] == 30 and stats["secoc"]["ok"] == 30
    assert node.sync_timeouts == 0 and node.commands_applied == 30
    # and rda vehicle's last line says so: a gateway of one's own whose every frame fails a
    # check showed only "sync timeouts 60, commands applied 0", the reason in --stats-json
    from vehicle_sim.cli import refused_corrections

    assert refused_corrections(stats) == ", corrections refused: SecOC auth_failed 30"
    stats["e2e"]["GatewayCorrection"]["crc_error"] = 2
    assert refused_corrections(stats) == (
        ", corrections refused: E2E crc_error 2, SecOC auth_failed 30"
    )


def test_on_frame_accepts_only_e2e_good_active_corrections(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    node = VehicleNode(buses[0], CODEC, simulator(), FakeClock())
    signer = Signer()
    plain = CODEC.encode(GatewayCorrection(0.2 * RAD_PER_DEG, True), 0)
    ok = signer.sign(plain)
    answered, command = node.on_frame(ok)
    assert answered is True
    assert command == pytest.approx(0.2 * RAD_PER_DEG, abs=CORRECTION_HALF_LSB_RAD)
    for msg, answer in [
        (ok, (False, None)),  # the same frame again: a replay, dropped by SecOC
        (signer.sign(plain), (False, None)),  # authentic, but a repeated counter: not an answer
        (genuine(CODEC, GatewayCorrection(0.3 * RAD_PER_DEG, True), 5, signer), (True, None)),
        # GWC_Active 0: an answer that releases the wheel (a command of zero)
        (genuine(CODEC, GatewayCorrection(0.3 * RAD_PER_DEG, False), 6, signer), (True, 0.0)),
        (truncated(ok), (False, None)),  # wrong length: not an answer
    ]:
        assert node.on_frame(msg) == answer
    counts = node.stats()["e2e"]["GatewayCorrection"]
    assert counts["ok"] == 2 and counts["repeated"] == 1 and counts["wrong_sequence"] == 1
    secoc = node.stats()["secoc"]
    assert secoc["ok"] == 4 and secoc["replayed"] == 1 and secoc["length_error"] == 1
    assert node.inactive_corrections == 1


def test_a_late_answer_to_an_earlier_cycle_is_not_taken_for_this_one(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    """Lock step: a correction answering SimSync 6 that arrives while cycle 7 waits (after a
    timeout, say) is stale; only the answer to 7 counts. The cycle travels modulo 256."""
    node = VehicleNode(buses[0], CODEC, simulator(), FakeClock())
    signer = Signer()
    late = genuine(CODEC, GatewayCorrection(0.2 * RAD_PER_DEG, True, sync_cycle=6), 0, signer)
    right = genuine(CODEC, GatewayCorrection(0.3 * RAD_PER_DEG, True, sync_cycle=7), 1, signer)
    assert node.on_frame(late, expect_cycle=7) == (False, None)
    answered, command = node.on_frame(right, expect_cycle=7)
    assert answered is True
    assert command == pytest.approx(0.3 * RAD_PER_DEG, abs=CORRECTION_HALF_LSB_RAD)
    assert node.stale_corrections == 1
    wrapped = genuine(CODEC, GatewayCorrection(0.1 * RAD_PER_DEG, True, sync_cycle=263), 2, signer)
    assert CODEC.decode(wrapped).frame.sync_cycle == 7  # type: ignore[union-attr]
    assert node.on_frame(wrapped, expect_cycle=263)[0] is True


# --- the actuator guards itself -----------------------------------------------------------


def test_commands_stopping_time_the_actuator_out_to_zero(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    config = ActuatorConfig()
    stop_after = 20
    answer = corrections(lambda k: (1.0 * RAD_PER_DEG, True) if k < stop_after else None)
    node, frames = run_sync(buses, answer, simulator(actuator=config), 0.6, sync_timeout_s=0.01)
    status = [f for f in frames if isinstance(f, ActuatorStatus)]  # one per cycle
    assert status[stop_after].state is ActuatorState.ACTIVE
    lsb_rad = 0.0005 * RAD_PER_DEG
    assert status[stop_after].delta_applied_rad == pytest.approx(1.0 * RAD_PER_DEG, abs=lsb_rad)
    # ActuatorStatus k reports the actuator after k steps: the first None comes at step 20.
    periods_to_timeout = math.floor(config.timeout_s / PERIOD_S + 1e-9) + 1
    timed_out = stop_after + periods_to_timeout
    for k in range(stop_after, timed_out):
        assert status[k].state is ActuatorState.ACTIVE, k  # holds the last command meanwhile
    ramp = math.ceil(1.0 * RAD_PER_DEG / (config.max_rate_rad_s * PERIOD_S))
    for k in range(timed_out + 1, len(status)):
        assert status[k].state is ActuatorState.TIMEOUT_ZERO, k
    for k in range(timed_out + ramp + 1, len(status)):
        assert status[k].delta_applied_rad == 0.0, k
    assert node.commands_applied == stop_after and node.sync_timeouts == 60 - stop_after


def test_an_inactive_correction_releases_the_wheel_without_a_timeout(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    """GWC_Active = 0 (the gateway arming, or faded out) is a command to ramp to zero, at the
    actuator's own rate: the actuator is ACTIVE while it ramps, then IDLE; never TIMEOUT_ZERO,
    which means the commands stopped coming."""
    config = ActuatorConfig()
    stop_after = 20
    answer = corrections(lambda k: (1.0 * RAD_PER_DEG, True) if k < stop_after else (0.0, False))
    node, frames = run_sync(buses, answer, simulator(actuator=config), 0.6)
    status = [f for f in frames if isinstance(f, ActuatorStatus)]
    assert ActuatorState.TIMEOUT_ZERO not in {s.state for s in status}
    ramp = math.ceil(1.0 * RAD_PER_DEG / (config.max_rate_rad_s * PERIOD_S))
    released = stop_after + 1 + config.latency_periods + ramp + 1
    assert all(
        s.state is ActuatorState.IDLE and s.delta_applied_rad == 0.0 for s in status[released:]
    )
    assert node.inactive_corrections == 60 - stop_after
    assert node.commands_applied == 60 and node.commands_missing == 0


def test_a_silent_gateway_is_a_sync_timeout_and_no_command(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    answer = corrections(lambda k: (1.0 * RAD_PER_DEG, True) if k < 3 else None)
    sim = simulator()
    node, _ = run_sync(buses, answer, sim, 0.12, sync_timeout_s=0.01)
    assert node.sync_timeouts == 12 - 3
    assert node.commands_missing == 12 - 3
    assert sim.actuator.output.mode.name == "TIMEOUT_ZERO"


def test_wall_mode_without_a_gateway_sends_and_times_out(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    vehicle_bus, _, log_bus = buses
    clock = FakeClock()
    sim = simulator()
    node = VehicleNode(vehicle_bus, CODEC, sim, clock, clock_mode="wall", duration_s=0.1)
    node.run(threading.Event())
    assert clock.wake_times == pytest.approx([k * PERIOD_S for k in range(1, 11)])
    kinds = [type(f) for f in logged(log_bus)]
    assert SimSync not in kinds  # no sync frames in real time
    assert kinds.count(SteeringAngle) == 10 and kinds.count(CameraLane) == 3
    assert node.commands_missing == 10
    assert sim.actuator.output.mode.name == "TIMEOUT_ZERO"


def test_sync_mode_without_a_gateway_fails_cleanly(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    node = VehicleNode(
        buses[0], CODEC, simulator(), FakeClock(), clock_mode="sync", gateway_wait_s=0.05
    )
    node.run(threading.Event())
    assert node.failure is not None and "no gateway" in node.failure
    assert node.cycles == 0


def test_receive_ids_are_the_gateways_frames() -> None:
    assert vehicle_receive_ids(CODEC) == [
        CODEC.frame_id(GatewayCorrection),
        CODEC.frame_id(GatewayStatus),
    ]


# --- the command line ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--param", "bogus=1"], "bogus"),
        (["--param", "m=heavy"], "NAME=VALUE"),
        (["--param", "m=-5"], "not physical"),
        (["--scenario", "nope"], "nope"),
        (["--sync-timeout", "0"], "--sync-timeout"),
        (["--actuator-latency-periods", "-1"], "latency"),
        # not finite, or without a bound: tracebacks, and 24 GB of latency FIFO
        (["--duration", "inf"], "--duration in (0, 1e+07] s"),
        (["--duration", "1e300"], "--duration in (0, 1e+07] s"),  # a 300-digit cycle count
        (["--sync-timeout", "inf"], "--sync-timeout > 0 s and finite"),
        (["--gateway-wait", "inf"], "--gateway-wait >= 0 s and finite"),
        (["--actuator-latency-periods", "1000000000"], "in 0..10 (0..100 ms)"),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    assert cli.main(["vehicle", "-i", "virtual", "-c", "x", *argv]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and needle in err[0], err


def test_cli_sync_without_gateway_exits_1(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    stats_path = tmp_path / "v.json"
    argv = ["vehicle", "-i", "virtual", "-c", f"v-{uuid.uuid4().hex[:8]}", "--clock", "sync"]
    argv += ["--gateway-wait", "0.05", "--stats-json", str(stats_path)]
    assert cli.main(argv) == 1
    assert "no gateway answered" in capsys.readouterr().err
    assert json.loads(stats_path.read_text())["failure"]
    # not waiting for a hello first (--gateway-wait 0): still no answer at all, still 1
    argv = ["vehicle", "-i", "virtual", "-c", f"v-{uuid.uuid4().hex[:8]}", "--clock", "sync"]
    argv += ["--gateway-wait", "0", "--duration", "0.1", "--sync-timeout", "0.005"]
    assert cli.main(argv) == 1
    assert "no gateway answered any of the 10 SimSyncs" in capsys.readouterr().err


def test_cli_wall_run_with_overrides(tmp_path: Path) -> None:
    stats_path = tmp_path / "v.json"
    argv = ["vehicle", "-i", "virtual", "-c", f"v-{uuid.uuid4().hex[:8]}", "--duration", "0.05"]
    argv += ["--param", "u=30", "--plant", "nonlinear", "--actuator-timeout", "0.02"]
    assert cli.main([*argv, "--stats-json", str(stats_path)]) == 0
    stats = json.loads(stats_path.read_text())
    assert stats["cycles"] == 5 and stats["sent"]["VehicleSpeed"] == 3


def test_python_m_vehicle_sim_has_the_same_options() -> None:
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "vehicle_sim", "--help"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    for option in ("--scenario", "--param", "--plant", "--clock", "--duration", "--sync-timeout",
                   "--actuator-latency-periods", "--actuator-timeout", "--stats-json",
                   "--interface", "--debug"):  # fmt: skip
        assert option in out.stdout
