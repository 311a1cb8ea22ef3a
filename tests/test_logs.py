"""Building a run's trace from a log: which correction frames become rows."""

from __future__ import annotations

import can
import pytest

from dbc.codec import (
    Codec,
    Faults,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
    SimTruth,
)
from dbc.e2e import Counter
from rda.logs import decode_log
from rda_base.errors import LogError
from tests.wire_util import CORRECTION_HALF_LSB_RAD

CODEC = Codec.default()
LSB_RAD = 2 * CORRECTION_HALF_LSB_RAD  # GWC_CorrectionAngle's resolution


def frame(f: object, counter: Counter, t: float) -> can.Message:
    msg = CODEC.encode(f, counter.next())  # type: ignore[arg-type]
    msg.timestamp = t
    return msg


def test_lockstep_rows_are_the_first_answer_to_each_sync() -> None:
    cs, cc, ct = Counter(), Counter(), Counter()
    frames = []
    for k in range(5):
        frames.append(frame(SimTruth(0.1 * k, 0.0), ct, k))
        frames.append(frame(SimSync(k), cs, k + 0.1))
        frames.append(frame(GatewayCorrection(0.001 * k, True), cc, k + 0.2))
    frames.append(frame(GatewayCorrection(0.0, False), cc, 9.0))  # shutdown: not a row
    trace, stats = decode_log(frames, CODEC)
    assert list(trace.t_s) == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])
    assert list(trace.delta_correction_rad) == pytest.approx(
        [0.001 * k for k in range(5)], abs=LSB_RAD
    )
    assert list(trace.y_cg_m) == pytest.approx([0.1 * k for k in range(5)])
    assert stats.frames == 16 and not stats.e2e_errors


def test_wall_clock_rows_only_while_the_car_publishes() -> None:
    ct, cc, cst = Counter(), Counter(), Counter()
    frames = [frame(GatewayCorrection(0.0, False), cc, 0.5)]  # before the car: dropped
    for i in range(10):
        t = 1.0 + 0.1 * i
        frames.append(frame(SimTruth(1.0, 0.0), ct, t))
        frames.append(frame(GatewayCorrection(0.002, True), cc, t + 0.01))
    frames.append(frame(GatewayCorrection(0.0, False), cc, 5.0))  # after the car: dropped
    frames.append(frame(GatewayStatus(GatewayMode.OFF, Faults(0), 0, 0.0), cst, 5.1))
    trace, _ = decode_log(frames, CODEC)
    assert len(trace.t_s) == 9  # the last correction comes after the last SimTruth
    assert list(trace.delta_correction_rad) == pytest.approx([0.002] * 9, abs=LSB_RAD)


def test_bad_crc_frames_are_counted_not_used() -> None:
    cs, cc = Counter(), Counter()
    good = frame(GatewayCorrection(0.003, True), cc, 0.2)
    bad = frame(GatewayCorrection(0.004, True), cc, 0.3)
    bad.data[0] ^= 0xFF
    frames = [frame(SimSync(0), cs, 0.1), good, frame(SimSync(1), cs, 0.25), bad]
    trace, stats = decode_log(frames, CODEC)
    assert list(trace.delta_correction_rad) == pytest.approx([0.003], abs=LSB_RAD)
    assert stats.e2e_errors[CODEC.frame_id(GatewayCorrection)] == 1


def test_a_log_without_corrections_is_a_usage_error() -> None:
    with pytest.raises(LogError, match="no GatewayCorrection"):
        decode_log([frame(SimSync(0), Counter(), 0.0)], CODEC)


def test_the_gateway_modes_are_read_from_its_status_frames() -> None:
    """Each change of (mode, reason) once, at the time of the cycle it came with."""
    from dbc.codec import ModeReason

    cs, cc, cg = Counter(), Counter(), Counter()
    seen = [
        (GatewayMode.INIT, ModeReason.STARTING),
        (GatewayMode.INIT, ModeReason.STARTING),
        (GatewayMode.STANDBY, ModeReason.ARMING),
        (GatewayMode.ACTIVE, ModeReason.NONE),
        (GatewayMode.DEGRADED, ModeReason.CAMERA_MISSING),
    ]
    frames = []
    for k, (mode, reason) in enumerate(seen):
        frames.append(frame(SimSync(10 * k), cs, k))
        frames.append(frame(GatewayCorrection(0.0, False), cc, k + 0.1))
        frames.append(frame(GatewayStatus(mode, Faults.NONE, 0, 0.0, reason), cg, k + 0.2))
    _, stats = decode_log(frames, CODEC)
    assert stats.modes == [
        (0.0, "INIT", "STARTING"),
        (0.2, "STANDBY", "ARMING"),
        (0.3, "ACTIVE", "NONE"),
        (0.4, "DEGRADED", "CAMERA_MISSING"),
    ]
