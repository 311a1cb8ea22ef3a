"""The gateway node: input latches and timeouts, modes, E2E rejection, frames out, shutdown.

Time is a FakeClock or explicit node times; no test depends on how fast the machine is.
"""

from __future__ import annotations

import itertools
import json
import math
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    ModeReason,
    SimSync,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.e2e import Counter, E2EStatus
from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import load_bank
from gateway.deadlines import DeadlineMonitor
from gateway.inputs import TIMEOUT_CYCLES, GatewayInputs
from gateway.limits import clamp, max_rate_rad_s
from gateway.modes import DEFAULT_MODE_CONFIG
from gateway.node import GatewayNode, gateway_receive_ids
from rda import cli
from rda_base.units import RAD_PER_DEG
from tests.wire_util import CORRECTION_HALF_LSB_RAD
from timing.clock import FakeClock

PERIOD_S = 0.01
CODEC = Codec.default()
BANK = load_bank()


def law(method: Method = Method.PROPOSED) -> ControlLaw:
    return ControlLaw(BANK, LawConfig(method=method))


class Sender:
    """Encodes frames as the vehicle's nodes would, one alive counter per message."""

    def __init__(self) -> None:
        self.counters: dict[type[Frame], Counter] = {}

    def __call__(self, frame: Frame, counter: int | None = None) -> can.Message:
        c = self.counters.setdefault(type(frame), Counter())
        return CODEC.encode(frame, c.next() if counter is None else counter)


def inputs_at(y_la_m: float = 0.5, dd_rad: float = 0.1 * RAD_PER_DEG) -> list[Frame]:
    return [
        SteeringAngle(dd_rad),
        CameraLane(y_la_m, 45.0),
        VehicleSpeed(25.0),
        ActuatorStatus(0.0, ActuatorState.IDLE),
    ]


def feed(node: GatewayNode, send: Sender, t_s: float, frames: list[Frame] | None = None) -> None:
    for frame in inputs_at() if frames is None else frames:
        node.on_frame(send(frame), t_s)


def decode(msg: can.Message) -> Frame:
    decoded = CODEC.decode(msg)
    assert decoded is not None and decoded.ok and decoded.frame is not None
    return decoded.frame


def with_crc_flipped(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[0] ^= 0xFF
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)


# --- gateway.inputs: CAN in -> state ----------------------------------------------------------


def test_inputs_latch_the_value_and_its_receive_time() -> None:
    inputs = GatewayInputs(CODEC)
    send = Sender()
    clock = FakeClock(start_s=100.0)
    frame = SteeringAngle(0.25 * RAD_PER_DEG)
    assert inputs.update(CODEC.decode(send(frame)), clock.monotonic()) is E2EStatus.OK  # type: ignore[arg-type]
    assert inputs.steering is not None
    assert inputs.steering.delta_driver_rad == pytest.approx(0.25 * RAD_PER_DEG, abs=1e-9)
    clock.advance(0.02)
    assert inputs.ages(clock.monotonic())[SteeringAngle] == pytest.approx(0.02)
    assert inputs.ages(clock.monotonic())[CameraLane] == math.inf  # never received


def test_timeouts_are_three_dbc_cycle_times() -> None:
    inputs = GatewayInputs(CODEC)
    send = Sender()
    for frame in inputs_at():
        inputs.update(CODEC.decode(send(frame)), 0.0)  # type: ignore[arg-type]
    assert TIMEOUT_CYCLES == 3.0
    for frame_type in (SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus):
        timeout_s = TIMEOUT_CYCLES * CODEC.cycle_time_s(frame_type)
        assert inputs.states[frame_type].timeout_s == pytest.approx(timeout_s)
        assert inputs.fresh(timeout_s * 0.999)[frame_type]
        assert not inputs.fresh(timeout_s * 1.001)[frame_type]
    assert inputs.faults(0.0) == Faults.NONE
    # 40 ms: SteeringAngle (30 ms) and ActuatorStatus (30 ms) are stale, the others are not.
    assert inputs.faults(0.040) == Faults.STEERING_TIMEOUT | Faults.ACTUATOR_TIMEOUT
    assert inputs.faults(1.0) == (
        Faults.STEERING_TIMEOUT
        | Faults.CAMERA_TIMEOUT
        | Faults.SPEED_TIMEOUT
        | Faults.ACTUATOR_TIMEOUT
    )


def test_a_frame_flagged_invalid_makes_the_input_unusable_at_once() -> None:
    inputs = GatewayInputs(CODEC)
    send = Sender()
    inputs.update(CODEC.decode(send(CameraLane(0.3, 45.0))), 0.0)  # type: ignore[arg-type]
    assert inputs.fresh(0.0)[CameraLane]
    inputs.update(CODEC.decode(send(CameraLane(9.9, 45.0, valid=False))), 0.01)  # type: ignore[arg-type]
    assert not inputs.fresh(0.01)[CameraLane]
    assert inputs.faults(0.01) & Faults.CAMERA_TIMEOUT
    assert inputs.camera is not None and inputs.camera.y_la_m == pytest.approx(0.3)  # kept
    inputs.update(CODEC.decode(send(CameraLane(1.0, 45.0, quality=0))), 0.02)  # type: ignore[arg-type]
    assert not inputs.fresh(0.02)[CameraLane]  # quality NONE is no lane either
    inputs.update(CODEC.decode(send(CameraLane(0.4, 45.0))), 0.03)  # type: ignore[arg-type]
    assert inputs.fresh(0.03)[CameraLane]
    assert inputs.counts()["CameraLane"]["invalid_data"] == 2


@pytest.mark.parametrize(
    ("make_bad", "status"),
    [
        (with_crc_flipped, "crc_error"),
        (
            lambda m: can.Message(
                arbitration_id=m.arbitration_id, data=m.data[:6], is_extended_id=False
            ),
            "length_error",
        ),
        (
            lambda m: can.Message(
                arbitration_id=m.arbitration_id, data=m.data, dlc=7, is_extended_id=False
            ),
            "length_error",
        ),
    ],
    ids=["bad-crc", "short", "wrong-dlc"],
)
def test_corrupt_frames_are_rejected_and_counted(make_bad: Any, status: str) -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    node.on_frame(send(SteeringAngle(0.1 * RAD_PER_DEG)), 0.0)
    bad = make_bad(send(SteeringAngle(3.0 * RAD_PER_DEG)))
    node.on_frame(bad, 0.01)  # never raises
    assert node.inputs.steering is not None
    assert node.inputs.steering.delta_driver_rad == pytest.approx(0.1 * RAD_PER_DEG, abs=1e-8)
    assert node.inputs.states[SteeringAngle].received_s == 0.0
    counts = node.stats()["e2e"]["SteeringAngle"]
    assert counts["ok"] == 1 and counts[status] == 1
    assert node.inputs.faults(0.01) & Faults.E2E_ERROR
    assert node.received["SteeringAngle"] == 2


def test_repeated_and_jumped_counters_are_not_latched() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    node.on_frame(send(VehicleSpeed(25.0), counter=4), 0.0)
    node.on_frame(send(VehicleSpeed(30.0), counter=4), 0.02)  # repeated: stale data
    node.on_frame(send(VehicleSpeed(31.0), counter=7), 0.04)  # jumped: frames were lost
    assert node.inputs.speed == VehicleSpeed(25.0)
    node.on_frame(send(VehicleSpeed(32.0), counter=8), 0.06)  # the receiver resynchronised
    assert node.inputs.speed == VehicleSpeed(32.0)
    counts = node.stats()["e2e"]["VehicleSpeed"]
    assert (counts["ok"], counts["repeated"], counts["wrong_sequence"]) == (2, 1, 1)


def test_unknown_and_foreign_frames_are_ignored() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    assert (
        node.on_frame(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
        is None
    )
    assert (
        node.on_frame(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=True)) is None
    )
    assert node.unknown_received == 2
    node.on_frame(CODEC.encode(SimTruth(1.0, 2.0), 0))  # known, but nothing the gateway uses
    assert node.inputs.faults(0.0) & Faults.STEERING_TIMEOUT


# --- GatewayNode.cycle: state -> frames out ---------------------------------------------------


def arm(node: GatewayNode, send: Sender, frames: list[Frame], t0_s: float = 0.0) -> float:
    """Feed ``frames`` every cycle until the node is ACTIVE; the time of its next cycle."""
    t_s = t0_s
    for _ in range(DEFAULT_MODE_CONFIG.arm_cycles + 10):
        feed(node, send, t_s, frames)
        node.cycle(t_s)
        t_s += PERIOD_S
        if node.mode is GatewayMode.ACTIVE:
            return t_s
    raise AssertionError(f"never armed: {node.mode.name} ({node.reason.name})")


def correcting(node: GatewayNode, send: Sender, frames: list[Frame], cycles: int) -> float:
    """Arm the node on ``frames``, then run ``cycles`` ACTIVE cycles; the next cycle's time."""
    t_s = arm(node, send, frames)
    for _ in range(cycles):
        feed(node, send, t_s, frames)
        node.cycle(t_s)
        t_s += PERIOD_S
    return t_s


def test_cycle_feeds_the_law_exactly_the_latched_values_and_limits_its_request() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    reference = law()
    send = Sender()
    frames = inputs_at(y_la_m=3.9, dd_rad=0.2 * RAD_PER_DEG)  # beyond y_L: the law acts
    frames[3] = ActuatorStatus(0.05 * RAD_PER_DEG, ActuatorState.ACTIVE)
    t0_s = arm(node, send, frames)
    assert node.last_correction_rad == 0.0  # the entering cycle sends no request of its own
    assert not node.law.state.any() and not node.law.estimator_state.any()  # and resets the law
    previous = 0.0
    limited = 0
    for k in range(30):
        t_s = t0_s + k * PERIOD_S
        feed(node, send, t_s, frames)
        out = node.cycle(t_s)
        latched = [decode(CODEC.encode(f, 0)) for f in frames]
        steering, camera, speed, actuator = latched
        assert isinstance(camera, CameraLane) and isinstance(steering, SteeringAngle)
        assert isinstance(speed, VehicleSpeed) and isinstance(actuator, ActuatorStatus)
        want = reference.step(
            camera.y_la_m, steering.delta_driver_rad, actuator.delta_applied_rad, speed.speed_mps
        )
        assert isinstance(want, float)
        assert node.ecu.last is not None and node.ecu.last.request_rad == want
        sent = clamp(want, previous, speed.speed_mps, PERIOD_S).command_rad
        assert node.last_correction_rad == sent
        if sent != want:
            reference.limit_to(sent)  # the same anti-windup as the gateway's law
            limited += 1
        previous = sent
        correction = decode(out[0])
        assert isinstance(correction, GatewayCorrection) and correction.active
        assert correction.delta_correction_rad == pytest.approx(sent, abs=CORRECTION_HALF_LSB_RAD)
    assert node.mode is GatewayMode.ACTIVE
    assert limited > 0  # the rate limit held the onset back: the test saw the limiter work


def test_start_up_goes_init_standby_active_with_exactly_zero() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    modes: list[GatewayMode] = []
    reasons: list[ModeReason] = []
    for k in range(40):
        feed(node, send, k * PERIOD_S)
        out = node.cycle(k * PERIOD_S)
        correction = decode(out[0])
        assert isinstance(correction, GatewayCorrection)
        assert correction.delta_correction_rad == 0.0  # a safe driver: exactly zero
        assert correction.active is (node.mode is GatewayMode.ACTIVE)
        modes.append(node.mode)
        reasons.append(node.reason)
        if k == 0:
            status = decode(out[1])
            assert isinstance(status, GatewayStatus)
            assert status.mode is GatewayMode.INIT and status.reason is ModeReason.STARTING
    # the E2E state machines need four receptions each (NODATA, then 3 OK in INIT)
    first_standby = modes.index(GatewayMode.STANDBY)
    assert modes[:first_standby] == [GatewayMode.INIT] * 3
    first_active = modes.index(GatewayMode.ACTIVE)
    assert first_active == first_standby + DEFAULT_MODE_CONFIG.arm_cycles - 1
    assert set(modes[first_standby:first_active]) == {GatewayMode.STANDBY}
    assert set(reasons[first_standby:first_active]) == {ModeReason.ARMING}
    assert set(modes[first_active:]) == {GatewayMode.ACTIVE}
    assert set(reasons[first_active:]) == {ModeReason.NONE}


def test_lost_camera_fades_out_at_the_rate_limit_and_re_entry_resets_the_law() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    active = inputs_at(y_la_m=3.9)
    t_s = correcting(node, send, active, 40)
    assert node.mode is GatewayMode.ACTIVE and node.law.state.any()
    before = node.last_correction_rad
    assert abs(before) > 0.0
    # The camera stops; everything else keeps coming.
    step_max = max_rate_rad_s(25.0) * PERIOD_S
    outputs = [before]
    seen: list[tuple[GatewayMode, ModeReason]] = []
    for _ in range(60):
        feed(node, send, t_s, [f for f in active if not isinstance(f, CameraLane)])
        correction = decode(node.cycle(t_s)[0])
        assert isinstance(correction, GatewayCorrection)
        outputs.append(node.last_correction_rad)
        seen.append((node.mode, node.reason))
        if node.mode is GatewayMode.DEGRADED:
            assert node.reason is ModeReason.CAMERA_MISSING
            assert correction.active is (node.last_correction_rad != 0.0)  # active while fading
        t_s += PERIOD_S
    assert (GatewayMode.DEGRADED, ModeReason.CAMERA_MISSING) in seen
    steps = [abs(b - a) for a, b in itertools.pairwise(outputs)]
    assert max(steps) <= step_max + 1e-15  # faded, never a jump
    assert outputs[-1] == 0.0
    status = decode(node.status_frame(t_s))
    assert isinstance(status, GatewayStatus)
    assert status.mode is GatewayMode.DEGRADED and status.faults == Faults.CAMERA_TIMEOUT
    assert status.reason is ModeReason.CAMERA_MISSING
    # The camera returns: STANDBY, then ACTIVE after arm_cycles, with the law reset on entry.
    arm(node, send, active, t_s)
    assert not node.law.state.any() and not node.law.estimator_state.any()
    assert node.last_correction_rad == 0.0


def test_no_inputs_at_all_is_init_with_every_timeout() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    out = node.cycle(0.0)
    assert decode(out[0]) == GatewayCorrection(0.0, False)
    status = decode(out[1])
    assert isinstance(status, GatewayStatus) and status.mode is GatewayMode.INIT
    assert status.reason is ModeReason.STARTING
    assert status.faults == (
        Faults.CAMERA_TIMEOUT
        | Faults.STEERING_TIMEOUT
        | Faults.SPEED_TIMEOUT
        | Faults.ACTUATOR_TIMEOUT
    )


def test_inputs_that_never_come_latch_fault_after_the_init_timeout() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    no_camera = [f for f in inputs_at() if not isinstance(f, CameraLane)]
    for k in range(DEFAULT_MODE_CONFIG.init_timeout_cycles + 5):
        feed(node, send, k * PERIOD_S, no_camera)
        node.cycle(k * PERIOD_S)
    assert node.mode is GatewayMode.FAULT and node.reason is ModeReason.INIT_TIMEOUT
    feed(node, send, 10.0)  # the camera now comes: FAULT stays latched
    node.cycle(10.0)
    assert node.mode is GatewayMode.FAULT


def test_a_speed_outside_the_certified_range_is_passive() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    t_s = arm(node, send, inputs_at())
    fast = [VehicleSpeed(40.0) if isinstance(f, VehicleSpeed) else f for f in inputs_at()]
    feed(node, send, t_s, fast)
    out = node.cycle(t_s)
    assert node.mode is GatewayMode.PASSIVE and node.reason is ModeReason.SPEED_NOT_CERTIFIED
    assert decode(out[0]) == GatewayCorrection(0.0, False)


def test_correction_every_cycle_status_every_tenth_and_on_a_change() -> None:
    """GatewayStatus every 10th cycle, and in between at once when the mode or its reason
    changes (the DBC's CyclicAndSpontanWithDelay), never within 2 cycles of the last one."""
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    statuses: dict[int, GatewayStatus] = {}
    steps: list[tuple[GatewayMode, ModeReason]] = []
    for k in range(45):
        feed(node, send, k * PERIOD_S)
        frames = [decode(m) for m in node.cycle(k * PERIOD_S)]
        assert isinstance(frames[0], GatewayCorrection) and len(frames) in (1, 2), k
        if len(frames) == 2:
            assert isinstance(frames[1], GatewayStatus)
            statuses[k] = frames[1]
        steps.append((node.mode, node.reason))
    assert node.cycles == 45
    assert {0, 10, 20, 30, 40} <= set(statuses)  # the cyclic ones
    spontaneous = sorted(set(statuses) - {0, 10, 20, 30, 40})
    assert spontaneous, "start-up changes the mode: INIT > STANDBY > ACTIVE"
    ks = sorted(statuses)
    for k in spontaneous:
        before = ks[ks.index(k) - 1]
        assert k - before >= 2  # GenMsgDelayTime
        assert (statuses[k].mode, statuses[k].reason) != (
            statuses[before].mode, statuses[before].reason
        )
        assert (statuses[k].mode, statuses[k].reason) == steps[k]  # what the cycle decided
    # every change of the cycle's (mode, reason) is on the bus within the gap
    for k in range(1, 45):
        if steps[k] != steps[k - 1]:
            assert any(k <= j <= k + 2 and (s.mode, s.reason) == steps[j]
                       for j, s in statuses.items() if j < 45), k  # fmt: skip
    assert node.stats()["spontaneous_statuses"] == len(spontaneous)


def test_status_reports_e2e_errors_and_overruns_since_the_last_status() -> None:
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    feed(node, send, 0.0)
    node.on_frame(with_crc_flipped(send(SteeringAngle(0.0))), 0.0)
    node.overruns = 3
    first = decode(node.status_frame(0.5))  # 0.5 s later: inputs stale, error window over
    assert isinstance(first, GatewayStatus)
    assert first.faults & Faults.E2E_ERROR and first.faults & Faults.OVERRUN
    assert first.overrun_count == 3
    second = decode(node.status_frame(0.5))
    assert isinstance(second, GatewayStatus)
    assert not second.faults & (Faults.E2E_ERROR | Faults.OVERRUN)
    assert second.overrun_count == 3


def test_method_none_never_corrects() -> None:
    node = GatewayNode(None, CODEC, law(Method.NONE), FakeClock())
    send = Sender()
    t_s = arm(node, send, inputs_at(y_la_m=10.0))
    for k in range(5):
        feed(node, send, t_s + k * PERIOD_S, inputs_at(y_la_m=10.0))
        assert decode(node.cycle(t_s + k * PERIOD_S)[0]) == GatewayCorrection(0.0, True)
    assert node.mode is GatewayMode.ACTIVE


def test_receive_ids_are_the_inputs_and_simsync() -> None:
    assert sorted(gateway_receive_ids(CODEC)) == sorted(
        CODEC.frame_id(t)
        for t in (SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus, SimSync)
    )


# --- the loops, on python-can's in-process virtual bus ----------------------------------------


@pytest.fixture
def channel() -> dict[str, str]:
    return {"interface": "virtual", "channel": f"gw-{uuid.uuid4().hex[:12]}"}


@pytest.fixture
def buses(channel: dict[str, str]) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(the gateway's filtered bus, a test bus that sees everything)."""
    gateway_bus = open_bus(channel, receive_ids=gateway_receive_ids(CODEC))
    test_bus = open_bus(channel)
    try:
        yield gateway_bus, test_bus
    finally:
        shutdown_bus(gateway_bus)
        shutdown_bus(test_bus)


def drain(bus: can.BusABC) -> list[Frame]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(decode(msg))
    return out


def test_receive_filter_keeps_out_what_the_gateway_does_not_read(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    gateway_bus, test_bus = buses
    test_bus.send(CODEC.encode(SimTruth(1.0, 1.0), 0))
    test_bus.send(CODEC.encode(GatewayCorrection(0.0, True), 0))
    test_bus.send(CODEC.encode(SteeringAngle(0.0), 0))
    msg = gateway_bus.recv(timeout=5.0)
    assert msg is not None and msg.arbitration_id == CODEC.frame_id(SteeringAngle)
    assert gateway_bus.recv(timeout=0.0) is None


def test_wall_mode_runs_on_deadlines_and_shuts_down_with_zero_and_off(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    gateway_bus, test_bus = buses
    clock = FakeClock()
    node = GatewayNode(gateway_bus, CODEC, law(), clock, duration_s=0.1)
    node.run(threading.Event())
    assert clock.wake_times == pytest.approx([k * PERIOD_S for k in range(1, 11)])
    frames = drain(test_bus)
    corrections = [f for f in frames if isinstance(f, GatewayCorrection)]
    statuses = [f for f in frames if isinstance(f, GatewayStatus)]
    assert len(corrections) == 10 + 1 and node.cycles == 10
    assert corrections[-1] == GatewayCorrection(0.0, False)
    assert statuses[-1].mode is GatewayMode.OFF
    # no inputs: INIT, STARTING at cycle 0, then naming the input it waits for (at once)
    assert [(s.mode, s.reason) for s in statuses[:-1]] == [
        (GatewayMode.INIT, ModeReason.STARTING), (GatewayMode.INIT, ModeReason.CAMERA_MISSING)
    ]  # fmt: skip
    assert node.stats()["sent"] == {"GatewayCorrection": 11, "GatewayStatus": 3}


def test_wall_mode_counts_overruns_and_never_bursts(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    gateway_bus, test_bus = buses
    clock = FakeClock(work_s=lambda: 0.025)  # every cycle takes 2.5 periods
    node = GatewayNode(gateway_bus, CODEC, law(), clock, duration_s=0.3)
    node.run(threading.Event())
    # Wake at 10 ms, work until 35 ms: the 20 and 30 ms deadlines are gone, the next cycle
    # sleeps to 40 ms (skipping, not bursting), works until 65 ms, and so on: cycles at 0, 35,
    # 65, ..., 275 ms, each but the first losing two deadlines; the wake at 280 ms ends at 305.
    assert node.cycles == 10
    assert node.overruns == 9 * 2
    assert clock.wake_times == pytest.approx([0.01 + 0.03 * k for k in range(10)])
    statuses = [f for f in drain(test_bus) if isinstance(f, GatewayStatus)]
    assert statuses[-1].mode is GatewayMode.OFF and statuses[-1].overrun_count == 18
    assert statuses[-1].faults & Faults.OVERRUN


def test_wall_mode_overrunning_for_good_is_an_internal_fault(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """Every cycle skipping two deadlines (as above) is two in three of the grid lost: after
    the eleventh such wait more than 20 of the last 100 cycles are skipped, and from the next
    cycle on the deadline supervision keeps the mode machine in FAULT (INTERNAL_FAULT) while
    the overload lasts, and GatewayStatus says so."""
    gateway_bus, test_bus = buses
    clock = FakeClock(work_s=lambda: 0.025)
    node = GatewayNode(gateway_bus, CODEC, law(), clock, duration_s=0.6)
    node.run(threading.Event())
    statuses = [f for f in drain(test_bus) if isinstance(f, GatewayStatus)]
    modes = [(s.mode, s.reason) for s in statuses[:-1]]
    assert (GatewayMode.FAULT, ModeReason.INTERNAL_FAULT) in modes
    first = modes.index((GatewayMode.FAULT, ModeReason.INTERNAL_FAULT))
    assert set(modes[first:]) == {(GatewayMode.FAULT, ModeReason.INTERNAL_FAULT)}
    assert node.cycles == 20  # at 0, 35, 65, ..., 575 ms
    assert node.mode_cycles[GatewayMode.FAULT] == node.cycles - 12
    assert node.stats()["deadlines"] == {
        "max_missed": 20, "window_cycles": 100, "fault_cycles": node.cycles - 12,
        "stalled_cycles": 0,
    }  # fmt: skip
    assert statuses[-1].mode is GatewayMode.OFF


def test_a_gateway_on_time_has_no_deadline_fault(buses: tuple[can.BusABC, can.BusABC]) -> None:
    gateway_bus, _ = buses
    clock = FakeClock(work_s=lambda: 0.009)  # 90 % of the period: late never
    node = GatewayNode(gateway_bus, CODEC, law(), clock, duration_s=2.0)
    node.run(threading.Event())
    assert node.overruns == 0 and node.stats()["deadlines"]["fault_cycles"] == 0
    assert node.mode_cycles[GatewayMode.FAULT] == 0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.004, 0.012, 0.025, 0.06, 0.3]), min_size=1, max_size=60))
def test_wall_mode_is_in_fault_exactly_while_the_supervision_says_so(works: list[float]) -> None:
    """Cycles of random lengths on the fake clock, no inputs (INIT, never its 3 s timeout):
    the cycles run in FAULT are exactly those run while the supervision reported its fault,
    and every FAULT on the bus names INTERNAL_FAULT."""
    work = itertools.cycle(works)
    channel = f"rda-{uuid.uuid4().hex[:8]}"
    gateway_bus = can.Bus(interface="virtual", channel=channel)
    test_bus = can.Bus(interface="virtual", channel=channel)
    try:
        node = GatewayNode(
            gateway_bus, CODEC, law(), FakeClock(work_s=lambda: next(work)), duration_s=2.5
        )
        node.run(threading.Event())
        statuses = [f for f in drain(test_bus) if isinstance(f, GatewayStatus)]
    finally:
        gateway_bus.shutdown()
        test_bus.shutdown()
    assert node.cycles < DEFAULT_MODE_CONFIG.init_timeout_cycles
    assert node.mode_cycles[GatewayMode.FAULT] == node.stats()["deadlines"]["fault_cycles"]
    faults = [s.reason for s in statuses if s.mode is GatewayMode.FAULT]
    assert set(faults) <= {ModeReason.INTERNAL_FAULT}
    if node.overruns <= DeadlineMonitor().max_missed:
        assert node.mode_cycles[GatewayMode.FAULT] == 0


def test_a_deadline_fault_fades_an_active_correction_out_then_the_gateway_restarts() -> None:
    """ACTIVE and correcting, then one stall of 25 cycles: the next cycle is FAULT, and the
    correction fades at the rate limit (never a jump to zero), GWC_Active held until it is 0.
    On time again, once the stall has left the window (80 waits on, when 20 of its cycles are
    left in it), the gateway restarts: INIT, STANDBY, and ACTIVE again with the law reset."""
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    frames = inputs_at(y_la_m=6.0)
    t_s = correcting(node, send, frames, 60)
    before = node.last_correction_rad
    assert node.mode is GatewayMode.ACTIVE and abs(before) > 0.5 * RAD_PER_DEG
    node.deadlines.record(25)
    outputs = [before]
    modes = []
    for _ in range(200):
        feed(node, send, t_s, frames)
        faulted = node.deadlines.faulted
        (correction, *_) = [decode(m) for m in node.cycle(t_s)]
        assert isinstance(correction, GatewayCorrection)
        if faulted:
            assert node.mode is GatewayMode.FAULT and node.reason is ModeReason.INTERNAL_FAULT
            assert correction.active is (node.last_correction_rad != 0.0)
        outputs.append(node.last_correction_rad)
        modes.append(node.mode)
        node.deadlines.record(0)  # on time again
        t_s += PERIOD_S
    steps = [abs(b - a) for a, b in itertools.pairwise(outputs)]
    assert max(steps) <= max_rate_rad_s(25.0) * PERIOD_S * (1 + 1e-9)
    faulted_cycles = modes.index(GatewayMode.INIT)
    assert faulted_cycles == 80 and set(modes[:faulted_cycles]) == {GatewayMode.FAULT}
    assert outputs[faulted_cycles] == 0.0  # faded out long before
    assert modes[faulted_cycles + 1] is GatewayMode.STANDBY and modes[-1] is GatewayMode.ACTIVE
    assert node.stats()["deadlines"]["fault_cycles"] == faulted_cycles


def lockstep(
    node: GatewayNode, send: Sender, cycles: range, frames_at: Any
) -> dict[int, tuple[GatewayMode, ModeReason, float] | None]:
    """Drive ``node`` in lock step without a bus: each cycle ``frames_at(k)`` and
    ``SimSync(k)``, as the car sends them; per cycle its mode, reason and correction, or None
    when it did not answer."""
    pending: list[can.Message] = []
    out: dict[int, tuple[GatewayMode, ModeReason, float] | None] = {}
    for k in cycles:
        for frame in frames_at(k):
            assert node.on_sync_stream(send(frame), pending) is None
        answer = node.on_sync_stream(send(SimSync(k)), pending)
        out[k] = None if answer is None else (node.mode, node.reason, node.last_correction_rad)
    return out


def test_a_lock_step_stall_skips_its_cycles_and_is_the_deadline_fault_of_a_wall_stall() -> None:
    """Stalled over cycles 100..124 (25 cycles) while ACTIVE and correcting: no answer in the
    stall, the frames sent in it kept and latched when it goes on, at that cycle's time; the
    camera's backlog, read at once, is no jump (its frames are a camera cycle apart however
    they arrive). The supervision then sees 25 of 100 cycles skipped: FAULT from the cycle it
    goes on for 80 cycles, as ``test_a_deadline_fault_fades_...`` has it on the wall clock."""
    node = GatewayNode(
        None, CODEC, law(), FakeClock(), clock_mode="sync", stalls=[(1.0, 1.25)]
    )
    send = Sender()

    def frames_at(k: int) -> list[Frame]:  # y_la 6.0 and 6.2 in turn: 0.2 m between frames
        return inputs_at(y_la_m=6.0 + 0.2 * (k % 2))

    out = lockstep(node, send, range(300), frames_at)
    assert [k for k, a in out.items() if a is None] == list(range(100, 125))
    assert out[99] is not None and out[99][0] is GatewayMode.ACTIVE and out[99][2] != 0.0
    assert out[125] is not None and out[125][:2] == (GatewayMode.FAULT, ModeReason.INTERNAL_FAULT)
    faulted = [k for k, a in out.items() if a is not None and a[0] is GatewayMode.FAULT]
    assert faulted == list(range(125, 205))
    assert out[205] is not None and out[205][0] is GatewayMode.INIT
    assert out[299] is not None and out[299][0] is GatewayMode.ACTIVE
    assert node.inputs.states[CameraLane].counts[E2EStatus.OK] == 300  # none lost
    assert node.inputs.states[CameraLane].implausible == 0
    stats = node.stats()
    assert stats["deadlines"]["stalled_cycles"] == 25 and stats["deadlines"]["fault_cycles"] == 80
    assert stats["cycles"] == 300 - 25


def test_the_backlog_is_latched_at_the_time_the_stall_ends() -> None:
    """Stalled over cycles 10..14: nothing latched in them; at cycle 15 every frame of the
    stall, in order (none is a counter jump), and the latest one is the value."""
    node = GatewayNode(None, CODEC, law(), FakeClock(), clock_mode="sync", stalls=[(0.1, 0.15)])
    state = node.inputs.states[VehicleSpeed]
    latched_before: dict[int, float] = {}

    def frames_at(k: int) -> list[Frame]:
        latched_before[k] = state.received_s
        return [VehicleSpeed(20.0 + 0.1 * k)]

    lockstep(node, Sender(), range(16), frames_at)
    assert latched_before[10] == latched_before[15] == pytest.approx(0.09)
    assert state.received_s == pytest.approx(0.15)
    assert isinstance(state.value, VehicleSpeed)
    assert state.value.speed_mps == pytest.approx(21.5, abs=0.01)
    assert state.counts[E2EStatus.OK] == 16


def _with_actuator(k: int, state: ActuatorState, applied_rad: float) -> list[Frame]:
    """Cycle ``k``'s inputs, y_la 6.0 and 6.2 in turn (a camera that moves is no frozen one),
    with the actuator's report."""
    return [*inputs_at(y_la_m=6.0 + 0.2 * (k % 2))[:3], ActuatorStatus(applied_rad, state)]


def test_after_a_stall_the_gateway_starts_from_the_wheel_the_actuator_reports() -> None:
    """ACTIVE at about 1 deg, stalled 25 cycles; the actuator times out and reports
    TIMEOUT_ZERO at 0.0 in the stall. FAULT then releases at once (0.0, GWC_Active 0) instead
    of taking the wheel back up to its last output to fade it (docs/safety.md H17)."""
    node = GatewayNode(None, CODEC, law(), FakeClock(), clock_mode="sync", stalls=[(1.0, 1.25)])
    applied = [0.0]

    def frames_at(k: int) -> list[Frame]:
        if 100 <= k <= 125:  # no commands since cycle 99 (cycle k reports period k - 1)
            return _with_actuator(k, ActuatorState.TIMEOUT_ZERO, 0.0)
        state = ActuatorState.ACTIVE if node.last_correction_rad else ActuatorState.IDLE
        applied[0] = node.last_correction_rad
        return _with_actuator(k, state, applied[0])

    out = lockstep(node, Sender(), range(126), frames_at)
    before, after = out[99], out[125]
    assert before is not None and before[0] is GatewayMode.ACTIVE and abs(before[2]) > 0.005
    assert after is not None and after[:2] == (GatewayMode.FAULT, ModeReason.INTERNAL_FAULT)
    assert after[2] == 0.0 and node.ecu.last is not None and node.ecu.last.active is False


def test_a_gap_in_real_time_is_measured_and_the_wheel_is_taken_up_at_the_rate_limit() -> None:
    """On the clock of the cycles (the wall loop, a replay): ACTIVE at about 1 deg, then the
    next cycle 0.3 s later, the actuator having let go meanwhile (TIMEOUT_ZERO at 0.0). Still
    ACTIVE (nobody told the supervision), the output starts from the wheel: one rate step
    from 0.0, not the last output again at the actuator's 40 deg/s."""
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    t_s = correcting(node, send, _with_actuator(0, ActuatorState.IDLE, 0.0), 60)
    before = node.last_correction_rad
    assert node.mode is GatewayMode.ACTIVE and abs(before) > 0.5 * RAD_PER_DEG
    t_s += 0.3 - PERIOD_S
    feed(node, send, t_s, _with_actuator(0, ActuatorState.TIMEOUT_ZERO, 0.0))
    node.cycle(t_s)
    assert node.mode is GatewayMode.ACTIVE
    assert 0.0 < abs(node.last_correction_rad) <= max_rate_rad_s(25.0) * PERIOD_S * (1 + 1e-9)


def test_without_a_gap_a_timeout_report_cuts_nothing() -> None:
    """The same report while the gateway's commands never stopped (an actuator's false
    TIMEOUT_ZERO) changes nothing: the output moves on from the last one, within the rate
    limit, as it does when the actuator reports ACTIVE."""
    runs = {}
    for state in (ActuatorState.ACTIVE, ActuatorState.TIMEOUT_ZERO):
        node = GatewayNode(None, CODEC, law(), FakeClock(), clock_mode="sync")

        def frames_at(
            k: int, node: GatewayNode = node, state: ActuatorState = state
        ) -> list[Frame]:
            if k < 100:
                s = ActuatorState.ACTIVE if node.last_correction_rad else ActuatorState.IDLE
                return _with_actuator(k, s, node.last_correction_rad)
            return _with_actuator(k, state, 0.0)

        runs[state] = lockstep(node, Sender(), range(110), frames_at)
    assert runs[ActuatorState.ACTIVE] == runs[ActuatorState.TIMEOUT_ZERO]


def test_a_stall_of_200_ms_is_no_deadline_fault() -> None:
    """20 cycles skipped of 100 is within the bound: the gateway goes on ACTIVE."""
    node = GatewayNode(None, CODEC, law(), FakeClock(), clock_mode="sync", stalls=[(1.0, 1.2)])
    out = lockstep(node, Sender(), range(200), lambda k: inputs_at(y_la_m=6.0))
    assert sum(a is None for a in out.values()) == 20
    modes = {a[0] for k, a in out.items() if a is not None and k >= 100}
    assert modes == {GatewayMode.ACTIVE}
    assert node.stats()["deadlines"] == {
        "max_missed": 20, "window_cycles": 100, "fault_cycles": 0, "stalled_cycles": 20
    }  # fmt: skip


def test_stalls_are_for_lock_step_only() -> None:
    with pytest.raises(ValueError, match="lock step"):
        GatewayNode(None, CODEC, law(), FakeClock(), stalls=[(1.0, 1.2)])
    with pytest.raises(ValueError, match="START < END"):
        GatewayNode(None, CODEC, law(), FakeClock(), clock_mode="sync", stalls=[(1.0, 1.0)])


def test_wall_mode_drains_the_bus_and_latches_at_the_clock_time(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    gateway_bus, test_bus = buses
    send = Sender()
    for frame in inputs_at():
        test_bus.send(send(frame))
    clock = FakeClock(start_s=7.0)
    node = GatewayNode(gateway_bus, CODEC, law(), clock, duration_s=0.02)
    node.run(threading.Event())
    assert node.mode_cycles[GatewayMode.INIT] == 2  # one frame each: E2E state machines INIT
    assert node.inputs.states[CameraLane].received_s == 7.0


def test_sync_mode_one_cycle_per_simsync_at_simulation_time(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    gateway_bus, test_bus = buses
    node = GatewayNode(gateway_bus, CODEC, law(), FakeClock(), clock_mode="sync", duration_s=0.05)
    thread = threading.Thread(target=node.run, args=(threading.Event(),))
    thread.start()
    hello = test_bus.recv(timeout=30.0)  # the gateway says it is there before any sync
    assert hello is not None and isinstance(decode(hello), GatewayStatus)
    send = Sender()
    answers: list[Frame] = []
    for k in range(5):
        for frame in inputs_at():
            test_bus.send(send(frame))
        if k == 2:  # a corrupted sync is no sync
            test_bus.send(with_crc_flipped(send(SimSync(k))))
        test_bus.send(send(SimSync(k)))
        while True:
            msg = test_bus.recv(timeout=30.0)
            assert msg is not None, f"no answer to SimSync({k})"
            frame = decode(msg)
            if isinstance(frame, GatewayCorrection):
                answers.append(frame)
                break
    thread.join(timeout=30.0)
    assert not thread.is_alive()  # duration 0.05 s = 5 cycles of simulation time
    assert answers == [GatewayCorrection(0.0, False)] * 5  # arming: no command yet
    assert node.mode_cycles[GatewayMode.INIT] == 3  # four receptions make an input VALID
    assert node.mode_cycles[GatewayMode.STANDBY] == 2
    assert node.inputs.states[SteeringAngle].received_s == pytest.approx(4 * PERIOD_S)
    assert node.stats()["e2e"]["SimSync"]["crc_error"] == 1
    last = drain(test_bus)
    assert last[-2:][0] == GatewayCorrection(0.0, False)
    assert isinstance(last[-1], GatewayStatus) and last[-1].mode is GatewayMode.OFF


def test_stop_event_ends_sync_mode_with_zero_and_off(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    gateway_bus, test_bus = buses
    node = GatewayNode(gateway_bus, CODEC, law(), FakeClock(), clock_mode="sync")
    stop = threading.Event()
    stop.set()
    node.run(stop)
    frames = drain(test_bus)
    assert frames == [
        GatewayCorrection(0.0, False),
        GatewayStatus(
            GatewayMode.OFF,
            frames[-1].faults,
            0,
            0.0,
            ModeReason.DISABLED,  # type: ignore[union-attr]
        ),
    ]


def test_stopped_while_correcting_in_wall_mode_it_fades_out_before_it_releases(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """SIGINT/SIGTERM (the stop event) mid-correction: the gateway keeps cycling, switched
    off, and ramps its correction to zero at the rate limit with GWC_Active 1, and only then
    sends the release and its OFF status; never a jump of the command."""
    gateway_bus, test_bus = buses
    clock = FakeClock()
    node = GatewayNode(gateway_bus, CODEC, law(), clock)
    t_s = correcting(node, Sender(), inputs_at(y_la_m=6.0), 60)
    before = node.last_correction_rad
    assert node.mode is GatewayMode.ACTIVE and abs(before) > 0.5 * RAD_PER_DEG
    clock.advance(t_s)  # the node's clock where the cycles were
    stop = threading.Event()
    stop.set()
    node.run(stop)
    corrections = [f for f in drain(test_bus) if isinstance(f, GatewayCorrection)]
    *fading, release = corrections
    # within the rate limit at the car's speed (the inputs go stale after the stop, nothing is
    # fed: the fade then runs at the strictest rate, slower still), plus the wire's rounding
    step_max = max_rate_rad_s(25.0) * PERIOD_S + 2 * CORRECTION_HALF_LSB_RAD
    outputs = [before] + [f.delta_correction_rad for f in fading]
    steps = [abs(b - a) for a, b in itertools.pairwise(outputs)]
    assert len(fading) == node.fade_cycles > 10
    assert max(steps) <= step_max
    assert all(f.active for f in fading[:-1]) and fading[-1] == GatewayCorrection(0.0, False)
    assert release == GatewayCorrection(0.0, False)
    assert node.mode is GatewayMode.OFF


def test_the_stop_fade_is_bounded_in_time(buses: tuple[can.BusABC, can.BusABC]) -> None:
    gateway_bus, test_bus = buses
    clock = FakeClock()
    node = GatewayNode(gateway_bus, CODEC, law(), clock, stop_fade_s=0.05)
    clock.advance(correcting(node, Sender(), inputs_at(y_la_m=6.0), 60))
    stop = threading.Event()
    stop.set()
    node.run(stop)
    corrections = [f for f in drain(test_bus) if isinstance(f, GatewayCorrection)]
    assert node.fade_cycles == 5 and len(corrections) == 6
    assert corrections[-2].delta_correction_rad != 0.0  # cut short, still fading
    assert corrections[-1] == GatewayCorrection(0.0, False)


class LostBus(can.BusABC):
    """A bus whose other end is gone, as a remote bus behaves when its hub died."""

    def __init__(self, error: BaseException) -> None:
        super().__init__(channel="lost")
        self.error = error

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise self.error


@pytest.mark.parametrize("clock_mode", ["wall", "sync"])
def test_a_lost_bus_is_state_not_an_exception(clock_mode: str) -> None:
    from can_remote.websocket import WebsocketClosed

    bus = LostBus(WebsocketClosed(1006, "hub gone"))
    try:
        node = GatewayNode(bus, CODEC, law(), FakeClock(), clock_mode=clock_mode)  # type: ignore[arg-type]
        node.run(threading.Event())
    finally:
        bus.shutdown()
    assert node.bus_lost is not None
    assert node.stats()["bus_lost"] == node.bus_lost


# --- the command line -------------------------------------------------------------------------


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["-i", "nosuchbus", "-c", "x"], "nosuchbus"),
        (["-i", "remote"], "needs a channel"),
        (["-i", "virtual", "-c", "x", "--controller", "/nonexistent/bank.json"], "does not exist"),
        (["-i", "virtual", "-c", "x", "--duration", "0"], "--duration"),
    ],
)
def test_startup_failures_are_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    argv: list[str],
    needle: str,
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))  # no python-can config file of the user's
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    if argv[1] == "nosuchbus":  # argparse's choices would reject it before us: use the env
        monkeypatch.setenv("CAN_INTERFACE", "nosuchbus")
        argv = argv[2:]
    assert cli.main(["gateway", *argv]) == 2
    assert needle in one_error_line(capsys)


def test_bad_controller_file_is_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    bad = tmp_path / "bank.json"
    bad.write_text("{not json")
    argv = ["gateway", "-i", "virtual", "-c", "x", "--controller", str(bad)]
    assert cli.main(argv) == 2
    assert str(bad) in one_error_line(capsys)


def test_cli_runs_and_writes_stats(tmp_path: Path) -> None:
    stats_path = tmp_path / "gw.json"
    channel = f"gw-{uuid.uuid4().hex[:12]}"
    argv = ["gateway", "-i", "virtual", "-c", channel, "--duration", "0.05"]
    assert cli.main([*argv, "--stats-json", str(stats_path)]) == 0
    stats = json.loads(stats_path.read_text())
    assert stats["node"] == "gateway" and stats["clock"] == "wall"
    assert stats["sent"]["GatewayCorrection"] == stats["cycles"] + 1
    assert stats["frame_ids"]["GatewayCorrection"] == CODEC.frame_id(GatewayCorrection)


def test_python_m_gateway_has_the_same_options() -> None:
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "gateway", "--help"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    for option in ("--clock", "--method", "--controller", "--stats-json", "--duration",
                   "--interface", "--channel", "--bitrate", "--debug"):  # fmt: skip
        assert option in out.stdout


def test_a_jump_far_ahead_in_time_costs_one_cycle() -> None:
    """The fuzz benchmark's finding: a SimSync cycle 2^32 - 1 put the node 4e7 s ahead, and the
    inputs' E2E state machines were fed one NONEWDATA per missed message cycle (10^9 of them).
    Now a jump is a bounded amount of work, and the inputs are MISSING after it."""
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    arm(node, send, inputs_at())
    node.cycle(4.0e7)
    assert node.mode is GatewayMode.DEGRADED and node.reason is ModeReason.CAMERA_MISSING


def test_a_frame_stamped_before_the_latched_one_is_state_not_an_exception() -> None:
    """A log whose timestamps go backwards (a merged candump, a replay) must not make the
    plausibility check raise: the jump bound then allows no time at all."""
    node = GatewayNode(None, CODEC, law(), FakeClock())
    send = Sender()
    feed(node, send, 1.0)
    node.on_frame(send(CameraLane(0.5, 45.0)), 0.5)  # the same value: plausible
    node.on_frame(send(CameraLane(2.5, 45.0)), 0.4)  # 2 m in no time: a jump
    assert node.inputs.states[CameraLane].implausible == 1
