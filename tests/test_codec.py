"""The wire contract and the shared codec: round trips, E2E faults, DBC contents."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

from dbc.codec import (
    FRAME_TYPES,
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
    SteeringAngle,
    VehicleSpeed,
    load_database,
)
from dbc.frames import SimTruth
from dbc.secoc import DEVELOPMENT_KEY, Authenticator, SecOCReceiver, VerifyStatus
from rda_base.errors import DbcError
from rda_base.units import RAD_PER_DEG

DBC_PATH = Path(__file__).resolve().parents[1] / "dbc" / "rda.dbc"

# Half an LSB of each physical field, in the dataclass' SI unit.
HALF_LSB = {
    "delta_driver_rad": 0.0005 * RAD_PER_DEG,
    "delta_applied_rad": 0.0005 * RAD_PER_DEG,
    "delta_correction_rad": 0.0025 * RAD_PER_DEG,  # 0.005 deg: the SecOC layout
    "y_la_m": 0.0005,
    "y_la_desired_est_m": 0.0005,
    "look_ahead_m": 0.05,
    "speed_mps": 0.005,
    "y_cg_m": 0.0005,
    "y_la_desired_true_m": 0.0005,
}
MAX_ANGLE_RAD = 32.767 * RAD_PER_DEG
MIN_ANGLE_RAD = -32.768 * RAD_PER_DEG

# (name, cycle time in ms) the nodes are built for.
CYCLE_TIMES_MS = {
    "SteeringAngle": 10,
    "CameraLane": 40,
    "VehicleSpeed": 20,
    "ActuatorStatus": 10,
    "GatewayCorrection": 10,
    "GatewayStatus": 100,
    "SimSync": 10,
    "SimTruth": 10,
}

ROUND_TRIP: list[Frame] = [
    SteeringAngle(0.0),
    SteeringAngle(0.0523, valid=True),
    SteeringAngle(-0.31, valid=False),
    SteeringAngle(MAX_ANGLE_RAD),
    SteeringAngle(MIN_ANGLE_RAD),
    SteeringAngle(1e-5),
    CameraLane(0.0, 0.0, 0, valid=False),
    CameraLane(0.4567, 18.3, 3, True),
    CameraLane(-1.2345, 25.0, 2, True),
    CameraLane(32.767, 100.0, 1, True),
    CameraLane(-32.768, 0.1, 3, True),
    VehicleSpeed(0.0),
    VehicleSpeed(27.78),
    VehicleSpeed(100.0, valid=False),
    VehicleSpeed(13.337),
    *(ActuatorStatus(0.0123, state) for state in ActuatorState),
    ActuatorStatus(MAX_ANGLE_RAD, ActuatorState.ACTIVE, saturated=True, rate_limited=False),
    ActuatorStatus(MIN_ANGLE_RAD, ActuatorState.ACTIVE, saturated=False, rate_limited=True),
    GatewayCorrection(0.0, False),
    GatewayCorrection(-0.0201, True),
    GatewayCorrection(5.115 * RAD_PER_DEG, True),  # the secured layout: 11 bits, +-5.12 deg
    GatewayCorrection(-5.12 * RAD_PER_DEG, True),
    *(GatewayStatus(mode, Faults.NONE, 0, 0.0) for mode in GatewayMode),
    *(GatewayStatus(GatewayMode.DEGRADED, flag, 7, -0.25) for flag in Faults),
    GatewayStatus(GatewayMode.FAULT, Faults(0b11111111), 65535, 56.0),  # fig9's desired path
    GatewayStatus(GatewayMode.ACTIVE, Faults.E2E_ERROR | Faults.OVERRUN, 1, -32.768),
    SimSync(0),
    SimSync(1),
    SimSync(2**32 - 1),
    SimTruth(0.0, 0.0),
    SimTruth(-0.4321, 3.9876),
    SimTruth(299.999, -299.999),  # a car that left the road far behind: still in range
    SimTruth(8388.607, -8388.608),
]


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return load_database()


@pytest.fixture(scope="module")
def codec(db: cantools.database.can.Database) -> Codec:
    return Codec(db)


def assert_frames_close(actual: Frame | None, expected: Frame) -> None:
    assert type(actual) is type(expected)
    for field in fields(expected):
        got, want = getattr(actual, field.name), getattr(expected, field.name)
        if field.name in HALF_LSB:
            np.testing.assert_allclose(got, want, rtol=0, atol=HALF_LSB[field.name] * (1 + 1e-9))
        else:
            assert got == want, field.name
            assert type(got) is type(want), field.name


def corrupt(
    msg: can.Message,
    data: bytes | bytearray,
    arbitration_id: int | None = None,
    dlc: int | None = None,
) -> can.Message:
    """A copy of ``msg`` with other data, ID or DLC, as a faulty sender would put it on the bus."""
    return can.Message(
        arbitration_id=msg.arbitration_id if arbitration_id is None else arbitration_id,
        data=data,
        dlc=dlc,
        is_extended_id=False,
    )


# --- round trip ------------------------------------------------------------------------------


@pytest.mark.parametrize("frame", ROUND_TRIP, ids=repr)
@pytest.mark.parametrize("counter", [0, 9, 15])
def test_round_trip(codec: Codec, frame: Frame, counter: int) -> None:
    msg = codec.encode(frame, counter)
    assert msg.arbitration_id == codec.frame_id(type(frame))
    assert not msg.is_extended_id
    assert msg.dlc == 8 and len(msg.data) == 8
    decoded = codec.decode(msg)
    assert decoded is not None
    assert decoded.ok and decoded.crc_ok and decoded.length_ok
    assert decoded.counter == counter
    assert decoded.frame_type is type(frame)
    assert_frames_close(decoded.frame, frame)


def test_every_frame_type_is_covered() -> None:
    assert {type(frame) for frame in ROUND_TRIP} == set(FRAME_TYPES)


@pytest.mark.parametrize(
    ("frame", "expected"),
    [
        (SteeringAngle(math.radians(45.0)), SteeringAngle(MAX_ANGLE_RAD)),
        (SteeringAngle(math.radians(-90.0)), SteeringAngle(MIN_ANGLE_RAD)),
        (CameraLane(50.0, 150.0, 7), CameraLane(32.767, 100.0, 3)),
        (CameraLane(-50.0, -1.0, -1), CameraLane(-32.768, 0.0, 0)),
        (VehicleSpeed(-1.0), VehicleSpeed(0.0)),
        (VehicleSpeed(150.0), VehicleSpeed(100.0)),
        (
            GatewayStatus(GatewayMode.ACTIVE, Faults.NONE, 70000, 600.0),  # 20 bits: +-524 m
            GatewayStatus(GatewayMode.ACTIVE, Faults.NONE, 65535, 524.287),
        ),
        (SimSync(2**32 + 5), SimSync(5)),
        (SimTruth(1e4, -1e4), SimTruth(8388.607, -8388.608)),
    ],
    ids=repr,
)
def test_out_of_range_values_saturate_or_wrap(codec: Codec, frame: Frame, expected: Frame) -> None:
    decoded = codec.decode(codec.encode(frame, 0))
    assert decoded is not None and decoded.ok
    assert_frames_close(decoded.frame, expected)


def test_encode_rejects_programming_errors(codec: Codec) -> None:
    with pytest.raises(ValueError, match="finite"):
        codec.encode(SteeringAngle(math.nan), 0)
    with pytest.raises(ValueError, match="finite"):
        codec.encode(VehicleSpeed(math.inf), 0)
    with pytest.raises(ValueError, match="counter"):
        codec.encode(SteeringAngle(0.0), 16)
    with pytest.raises(ValueError, match="counter"):
        codec.encode(SteeringAngle(0.0), -1)
    with pytest.raises(TypeError, match="SteeringAngle"):
        codec.encode("not a frame", 0)  # type: ignore[arg-type]


# --- cantools reads what we write ------------------------------------------------------------


def cantools_decode(db: cantools.database.can.Database, msg: can.Message) -> Mapping[str, Any]:
    """cantools' own reading of a frame, VAL_ names included."""
    signals = db.decode_message(msg.arbitration_id, bytes(msg.data))
    assert isinstance(signals, Mapping)
    return signals


def test_cantools_decodes_encoded_frames(codec: Codec, db: cantools.database.can.Database) -> None:
    msg = codec.encode(SteeringAngle(math.radians(-12.345), valid=True), 5)
    signals = cantools_decode(db, msg)
    assert signals["SAS_FrontWheelAngle"] == pytest.approx(-12.345, abs=5e-4)
    assert signals["SAS_AngleValid"] == 1
    assert signals["SAS_Counter"] == 5
    assert signals["SAS_CRC"] == msg.data[0]

    msg = codec.encode(CameraLane(-0.75, 22.5, 2, True), 15)
    signals = cantools_decode(db, msg)
    assert signals["CAM_LaneOffsetLA"] == pytest.approx(-0.75, abs=5e-4)
    assert signals["CAM_LookAheadDist"] == pytest.approx(22.5, abs=0.05)
    assert str(signals["CAM_Quality"]) == "MEDIUM"

    msg = codec.encode(VehicleSpeed(31.25), 2)
    assert cantools_decode(db, msg)["VCU_Speed"] == pytest.approx(31.25, abs=0.005)

    msg = codec.encode(ActuatorStatus(0.0, ActuatorState.TIMEOUT_ZERO), 0)
    assert str(cantools_decode(db, msg)["EPS_State"]) == "TIMEOUT_ZERO"

    msg = codec.encode(GatewayCorrection(math.radians(1.5), True), 11)
    signals = cantools_decode(db, msg)
    assert signals["GWC_CorrectionAngle"] == pytest.approx(1.5, abs=5e-4)
    assert signals["GWC_Active"] == 1

    msg = codec.encode(GatewayStatus(GatewayMode.DEGRADED, Faults.CAMERA_TIMEOUT, 3, 0.5), 1)
    signals = cantools_decode(db, msg)
    assert str(signals["GWS_Mode"]) == "DEGRADED"
    assert signals["GWS_FltCameraTimeout"] == 1
    assert signals["GWS_FltOverrun"] == 0
    assert signals["GWS_OverrunCount"] == 3
    assert signals["GWS_LaneOffsetDesEst"] == pytest.approx(0.5)

    assert cantools_decode(db, codec.encode(SimSync(4242), 3))["SYNC_Cycle"] == 4242

    signals = cantools_decode(db, codec.encode(SimTruth(-123.456, 0.789), 6))
    assert signals["TRU_LateralOffsetCG"] == pytest.approx(-123.456, abs=5e-4)
    assert signals["TRU_LaneOffsetLADesired"] == pytest.approx(0.789, abs=5e-4)


@pytest.mark.parametrize("frame", ROUND_TRIP[::3], ids=repr)
def test_crc_agrees_with_cantools_profile2(codec: Codec, frame: Frame) -> None:
    for counter in range(16):
        msg = codec.encode(frame, counter)
        assert msg.data[1] & 0x0F == counter
        data_id = codec.data_ids(type(frame))[counter]
        # a SecOC-secured frame's E2E covers its authentic PDU, bytes 0..3
        covered = bytes(msg.data[:4] if codec.secured(type(frame)) else msg.data)
        assert check_profile2_crc(covered, data_id) is True


# --- faults on the bus are data, not exceptions ----------------------------------------------


def test_every_single_bit_flip_fails_the_crc(codec: Codec) -> None:
    msg = codec.encode(CameraLane(1.5, 20.0, 3, True), 4)
    for bit in range(64):
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        decoded = codec.decode(corrupt(msg, data))
        assert decoded is not None
        assert decoded.length_ok
        assert not decoded.crc_ok, bit
        assert not decoded.ok


@pytest.mark.parametrize("length", [0, 1, 2, 7])
def test_wrong_length_is_flagged_without_exception(codec: Codec, length: int) -> None:
    msg = codec.encode(VehicleSpeed(20.0), 3)
    decoded = codec.decode(corrupt(msg, msg.data[:length]))
    assert decoded is not None
    assert decoded.frame_type is VehicleSpeed
    assert decoded.frame is None
    assert not decoded.length_ok and not decoded.crc_ok and not decoded.ok
    assert decoded.counter == (3 if length >= 2 else None)


def test_dlc_disagreeing_with_data_is_a_length_error(codec: Codec) -> None:
    msg = codec.encode(VehicleSpeed(20.0), 3)
    decoded = codec.decode(corrupt(msg, msg.data, dlc=6))
    assert decoded is not None and not decoded.length_ok


def test_remote_frame_is_a_length_error(codec: Codec) -> None:
    frame_id = codec.frame_id(SteeringAngle)
    rtr = can.Message(arbitration_id=frame_id, is_extended_id=False, is_remote_frame=True, dlc=8)
    decoded = codec.decode(rtr)
    assert decoded is not None and not decoded.length_ok and decoded.frame is None


def test_unknown_ids_return_none(codec: Codec) -> None:
    known = {codec.frame_id(t) for t in FRAME_TYPES}
    for frame_id in (0x000, 0x123, 0x7FF):
        assert frame_id not in known
        assert (
            codec.decode(can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=False))
            is None
        )
    frame_id = codec.frame_id(SteeringAngle)
    extended = can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=True)
    assert codec.decode(extended) is None
    assert codec.decode(can.Message(is_error_frame=True, is_extended_id=False)) is None


def test_undefined_enum_code_is_flagged(codec: Codec, db: cantools.database.can.Database) -> None:
    message = db.get_message_by_name("GatewayStatus")
    signals = {signal.name: 0 for signal in message.signals}
    signals["GWS_Mode"] = 7  # 3-bit field, only 0..6 defined
    payload = apply_profile2_crc(
        message.encode(signals, strict=False), codec.data_ids(GatewayStatus)[0]
    )
    assert payload is not None
    decoded = codec.decode(
        can.Message(arbitration_id=message.frame_id, data=payload, is_extended_id=False)
    )
    assert decoded is not None
    assert decoded.crc_ok and decoded.length_ok
    assert decoded.frame is None and not decoded.ok


def test_data_id_differs_per_message(codec: Codec) -> None:
    """A valid payload replayed under another message's ID fails that message's CRC."""
    all_ids = [data_id for t in FRAME_TYPES for data_id in codec.data_ids(t)]
    assert len(set(all_ids)) == len(all_ids) == 16 * len(FRAME_TYPES)
    for frame in ROUND_TRIP:
        for counter in (0, 7, 15):
            msg = codec.encode(frame, counter)
            for other in FRAME_TYPES:
                if other is type(frame):
                    continue
                replay = corrupt(msg, msg.data, arbitration_id=codec.frame_id(other))
                decoded = codec.decode(replay)
                assert decoded is not None and decoded.frame_type is other
                if codec.secured(other):  # a 4-byte E2E CRC, then the MAC catches it
                    receiver = SecOCReceiver(Authenticator(DEVELOPMENT_KEY))
                    assert receiver.verify(bytes(replay.data)) is not VerifyStatus.OK
                else:
                    assert not decoded.crc_ok, (frame, other)


def test_decode_accepts_bytes_and_bytearray(codec: Codec) -> None:
    msg = codec.encode(GatewayCorrection(0.01, True), 2)
    for data in (bytes(msg.data), bytearray(msg.data)):
        decoded = codec.decode(corrupt(msg, data))
        assert decoded is not None and decoded.ok


# --- the DBC itself --------------------------------------------------------------------------


def test_cycle_times_come_from_gen_msg_cycle_time(
    codec: Codec, db: cantools.database.can.Database
) -> None:
    for frame_type in FRAME_TYPES:
        message = db.get_message_by_frame_id(codec.frame_id(frame_type))
        assert message.name == frame_type.__name__
        assert message.dbc is not None
        cycle_ms = message.dbc.attributes["GenMsgCycleTime"].value
        assert cycle_ms == CYCLE_TIMES_MS[message.name]
        assert codec.cycle_time_s(frame_type) == pytest.approx(cycle_ms / 1000.0)


def test_sim_sync_runs_at_the_gateway_period(codec: Codec) -> None:
    assert codec.cycle_time_s(SimSync) == codec.cycle_time_s(GatewayCorrection)


def test_ids_are_unique_standard_and_mapped_back(codec: Codec) -> None:
    ids = [codec.frame_id(t) for t in FRAME_TYPES]
    assert len(set(ids)) == len(ids)
    assert all(0 <= i <= 0x7FF for i in ids)
    assert all(codec.frame_type(codec.frame_id(t)) is t for t in FRAME_TYPES)
    assert codec.frame_type(0x7FF) is None


def test_bus_is_classic_can_at_500_kbit(codec: Codec, db: cantools.database.can.Database) -> None:
    assert codec.bitrate_bps == 500_000
    for message in db.messages:
        assert message.length == 8
        assert not message.is_extended_frame and not message.is_fd


def test_every_message_and_signal_is_commented(db: cantools.database.can.Database) -> None:
    for message in db.messages:
        assert message.comment, message.name
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name}"


def test_nodes(db: cantools.database.can.Database) -> None:
    names = {node.name for node in db.nodes}
    assert names == {"SAS", "CAMERA", "VCU", "EPS_ACTUATOR", "SIM", "GATEWAY"}
    senders = {m.name: m.senders for m in db.messages}
    assert senders["GatewayCorrection"] == ["GATEWAY"]
    assert senders["GatewayStatus"] == ["GATEWAY"]
    assert senders["SimSync"] == ["SIM"]
    assert senders["SimTruth"] == ["SIM"]
    truth = db.get_message_by_name("SimTruth")
    assert all(not signal.receivers for signal in truth.signals)  # no node uses truth


def test_cantools_dump_exits_zero() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "GatewayCorrection" in result.stdout


def test_default_database_is_the_packaged_file() -> None:
    assert {m.name for m in load_database().messages} == {
        m.name for m in load_database(DBC_PATH).messages
    }
    assert (
        Codec.default().frame_id(SteeringAngle)
        == load_database(DBC_PATH).get_message_by_name("SteeringAngle").frame_id
    )


# --- configuration errors are DbcError -----------------------------------------------------


def test_corrupt_dbc_is_a_usage_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_text(DBC_PATH.read_text().replace("BO_ 272 SteeringAngle: 8 SAS", "BO_ 272 ?!"))
    with pytest.raises(DbcError, match=re.escape(str(bad))) as info:
        load_database(bad)
    assert "\n" not in str(info.value)


def test_overlapping_signals_are_a_usage_error(tmp_path: Path) -> None:
    bad = tmp_path / "overlap.dbc"
    bad.write_text(DBC_PATH.read_text().replace("SAS_Counter : 8|4@1+", "SAS_Counter : 6|4@1+"))
    with pytest.raises(DbcError, match=re.escape(str(bad))):
        load_database(bad)


def test_missing_dbc_is_a_usage_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.dbc"
    with pytest.raises(DbcError, match=re.escape(str(missing))):
        load_database(missing)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('BO_ 1280 "70 71', 'BO_ 1280 "70 71 72', "E2EDataIDList"),
        ("BO_ 1280 SimSync:", "BO_ 1280 SimSyncRenamed:", "SimSync"),
        ("SYNC_Counter : 8|4@1+", "SYNC_Counter : 48|4@1+", "SYNC_Counter"),
        ('1 "ACTIVE" 2 "TIMEOUT_ZERO"', '1 "ON" 2 "TIMEOUT_ZERO"', "ActuatorState"),
        ('BA_ "GenMsgCycleTime" BO_ 320 40;', "", "GenMsgCycleTime"),
    ],
)
def test_dbc_not_matching_the_codec_is_a_usage_error(
    tmp_path: Path, old: str, new: str, match: str
) -> None:
    text = DBC_PATH.read_text()
    assert old in text
    path = tmp_path / "edited.dbc"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(DbcError, match=match):
        Codec(load_database(path))
