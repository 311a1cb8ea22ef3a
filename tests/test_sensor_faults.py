"""The car's fault injection (vehicle_sim/faults.py) and the attacker's frames (rda/attacker.py),
frame by frame: what each fault puts on the wire, and what a receiver makes of it."""

from __future__ import annotations

import can
import pytest

from dbc.codec import (
    CameraLane,
    Codec,
    Decoded,
    Frame,
    GatewayCorrection,
    SimSync,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.e2e import Counter, E2EReceiver, E2EStatus
from dbc.secoc import Authenticator, SecOCReceiver, SecOCSender, VerifyStatus
from rda.attacker import Attacker
from rda.faults import parse_faults
from rda_base.units import RAD_PER_DEG
from vehicle_sim.faults import SensorFaults, parse_sensor_fault

CODEC = Codec.default()


def faults(*specs: str) -> SensorFaults:
    return SensorFaults([parse_sensor_fault(s) for s in specs], CODEC)


def frames() -> list[Frame]:
    return [SteeringAngle(0.01, True), CameraLane(1.5, 45.0, 3, True), VehicleSpeed(25.0, True)]


def wire(f: SensorFaults, t_s: float, counter: int = 0) -> list[can.Message]:
    out = f.on_frames(frames(), t_s)
    return f.on_messages([CODEC.encode(x, counter) for x in out], t_s)


def decoded(msgs: list[can.Message], frame_type: type) -> list[Decoded]:
    return [d for m in msgs if (d := CODEC.decode(m)) is not None and d.frame_type is frame_type]


def test_outside_its_window_a_fault_changes_nothing() -> None:
    f = faults("camera-dropout@1.0-1.5", "crc-burst@1-2:id=SteeringAngle")
    clean = [CODEC.encode(x, 0) for x in frames()]
    for t_s in (0.0, 0.99, 2.0):
        assert [m.data for m in wire(f, t_s)] == [m.data for m in clean]


def test_dropout_and_losses_send_nothing_or_invalid() -> None:
    assert decoded(wire(faults("camera-dropout@0-1"), 0.5), CameraLane) == []
    assert decoded(wire(faults("speed-loss@0-1"), 0.5), VehicleSpeed) == []
    [d] = decoded(wire(faults("steering-loss@0-1:how=invalid"), 0.5), SteeringAngle)
    assert d.ok and isinstance(d.frame, SteeringAngle) and d.frame.valid is False


def test_frozen_camera_holds_the_value_at_start() -> None:
    f = faults("camera-frozen@0-1")
    first = f.on_frames(frames(), 0.0)
    later = f.on_frames([CameraLane(2.5, 45.0, 3, True)], 0.04)
    assert next(x for x in first if isinstance(x, CameraLane)).y_la_m == 1.5
    assert later[0].y_la_m == 1.5  # type: ignore[union-attr]


def test_crc_burst_fails_e2e_and_counter_jump_is_wrong_sequence() -> None:
    [d] = decoded(wire(faults("crc-burst@0-1:id=SteeringAngle"), 0.5), SteeringAngle)
    assert not d.crc_ok
    f = faults("counter-jump@0.5-1:id=VehicleSpeed,by=5")
    rx = E2EReceiver()
    statuses = []
    for k, t_s in enumerate((0.0, 0.02, 0.5, 0.52, 1.0)):
        [d] = decoded(wire(f, t_s, counter=k), VehicleSpeed)
        statuses.append(rx.check(d))
    ok, jump = E2EStatus.OK, E2EStatus.WRONG_SEQUENCE
    assert statuses == [ok, ok, jump, ok, jump]  # the jump, and the jump back at END


def test_nan_sends_the_not_available_pattern_flagged_valid() -> None:
    [cam] = decoded(wire(faults("nan@0-1:id=CameraLane"), 0.5), CameraLane)
    assert cam.ok and isinstance(cam.frame, CameraLane) and cam.frame.valid
    assert cam.frame.y_la_m == pytest.approx(-32.768)  # signed 16 bit: raw 0x8000
    [speed] = decoded(wire(faults("nan@0-1:id=VehicleSpeed"), 0.5), VehicleSpeed)
    assert speed.ok and isinstance(speed.frame, VehicleSpeed)
    assert speed.frame.speed_mps == pytest.approx(655.35)  # unsigned 16 bit: raw 0xFFFF


def test_out_of_range_and_quality() -> None:
    [s] = decoded(wire(faults("out-of-range@0-1:id=SteeringAngle,value=20"), 0.5), SteeringAngle)
    assert isinstance(s.frame, SteeringAngle)
    assert s.frame.delta_driver_rad == pytest.approx(20 * RAD_PER_DEG, abs=1e-5)
    [c] = decoded(wire(faults("camera-quality@0-1:q=1"), 0.5), CameraLane)
    assert isinstance(c.frame, CameraLane) and c.frame.quality == 1


def _sync(k: int, counter: Counter) -> can.Message:
    return CODEC.encode(SimSync(k), counter.next())


def test_the_attackers_forgery_passes_e2e_but_never_secoc() -> None:
    key = bytes(range(16))
    sender, receiver = SecOCSender(Authenticator(key)), SecOCReceiver(Authenticator(key))
    plan = parse_faults(["spoof@0.02-1:angle=3"])
    attacker = Attacker(plan.attacker, CODEC, 0.01)
    counters, sync_counter = Counter(), Counter()
    for k in range(5):
        forged = attacker.on_message(_sync(k, sync_counter))
        genuine = CODEC.encode(GatewayCorrection(0.0, True, k), counters.next())
        genuine.data = sender.secure(genuine.data[:4])
        for msg in forged:  # before the gateway's answer: it must be refused
            d = CODEC.decode(msg)
            assert d is not None and d.ok and isinstance(d.frame, GatewayCorrection)
            assert d.frame.sync_cycle == k and d.frame.delta_correction_rad == pytest.approx(
                3 * RAD_PER_DEG, abs=1e-4
            )
            # the counter and the freshness byte the genuine answer of cycle k carries
            assert msg.data[1] & 0x0F == k and msg.data[4] == k
            assert receiver.verify(bytes(msg.data)) is VerifyStatus.AUTH_FAILED
        assert len(forged) == (1 if k >= 2 else 0)
        assert receiver.verify(bytes(genuine.data)) is VerifyStatus.OK
        attacker.on_message(genuine)  # it learns the counter and freshness from the bus
    assert attacker.sent == {"spoof@0.02-1:angle=3": 3}


def test_replay_sends_recorded_frames_byte_for_byte() -> None:
    plan = parse_faults(["replay@0.03-1:from=0.01"])
    attacker = Attacker(plan.attacker, CODEC, 0.01)
    sync_counter, recorded, replayed = Counter(), [], []
    for k in range(6):
        replayed += attacker.on_message(_sync(k, sync_counter))
        genuine = CODEC.encode(GatewayCorrection(0.001 * k, True, k), k % 16)
        recorded.append(bytes(genuine.data))
        attacker.on_message(genuine)
    assert [bytes(m.data) for m in replayed] == recorded[1:4]  # from cycle 1, one per sync


def test_flood_frames_are_foreign_or_the_asked_id() -> None:
    for spec, check in (
        ("flood@0-1:id=foreign,n=50", lambda fid: CODEC.frame_type(fid) is None),
        ("flood@0-1:id=0x000,n=5", lambda fid: fid == 0),
    ):
        attacker = Attacker(parse_faults([spec]).attacker, CODEC, 0.01)
        out = attacker.on_message(_sync(0, Counter()))
        assert out and all(check(m.arbitration_id) and m.dlc <= 8 for m in out)
