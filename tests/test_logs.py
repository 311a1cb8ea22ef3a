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


def test_a_new_reason_in_the_same_mode_is_a_change() -> None:
    """DEGRADED for the camera, then for the speed: two changes, though the mode is one."""
    from dbc.codec import ModeReason

    cs, cc, cg = Counter(), Counter(), Counter()
    seen = [
        (GatewayMode.DEGRADED, ModeReason.CAMERA_MISSING),
        (GatewayMode.DEGRADED, ModeReason.SPEED_MISSING),
        (GatewayMode.DEGRADED, ModeReason.SPEED_MISSING),
    ]
    frames = []
    for k, (mode, reason) in enumerate(seen):
        frames.append(frame(SimSync(k), cs, k))
        frames.append(frame(GatewayCorrection(0.0, False), cc, k + 0.1))
        frames.append(frame(GatewayStatus(mode, Faults.NONE, 0, 0.0, reason), cg, k + 0.2))
    _, stats = decode_log(frames, CODEC)
    assert stats.modes == [(0.0, "DEGRADED", "CAMERA_MISSING"), (0.01, "DEGRADED", "SPEED_MISSING")]


def test_a_wall_clock_log_of_a_real_car_starts_at_its_first_frame() -> None:
    """No simulator on the bus (no SimTruth): the time is the frames' from the log's first
    frame, and the gateway's zero correction as it stops (its status then says OFF) is not a
    row of the drive."""
    from dbc.codec import ModeReason

    cc, cst = Counter(), Counter()
    frames = [frame(GatewayStatus(GatewayMode.ACTIVE, Faults.NONE, 0, 0.0), cst, 10.0)]
    frames += [frame(GatewayCorrection(0.002, True), cc, 10.05 + 0.01 * i) for i in range(5)]
    frames.append(frame(GatewayCorrection(0.0, False), cc, 10.2))  # its last words
    off = GatewayStatus(GatewayMode.OFF, Faults.NONE, 0, 0.0, ModeReason.DISABLED)
    frames.append(frame(off, cst, 10.21))
    trace, stats = decode_log(frames, CODEC)
    assert list(trace.t_s) == pytest.approx([0.05, 0.06, 0.07, 0.08, 0.09])
    assert list(trace.delta_correction_rad) == pytest.approx([0.002] * 5, abs=LSB_RAD)
    assert stats.modes == [(0.0, "ACTIVE", "NONE"), (pytest.approx(0.21), "OFF", "DISABLED")]


def test_another_run_starts_where_the_time_or_the_cycle_goes_back() -> None:
    """``cat a.log b.log``: the time going back by more than a second, or a SimSync cycle
    below the last one. A frame stamped a little before the one before it (a hub stamps as
    it receives, from several senders) and a SimSync logged twice are still one run."""
    from rda.logs import another_run_starts

    cc = Counter()
    stamps = [5.0, 5.0005, 5.0003, 5.01, 3.0, 3.01]  # 0.2 ms back: jitter; 2 s back: a run
    frames = [frame(GatewayCorrection(0.0, False), cc, t) for t in stamps]
    assert another_run_starts(frames, CODEC) == [4]
    cs = Counter()
    cycles = [0, 1, 1, 2, 3, 0, 1]  # cycle 1 twice: one run; back to 0: another
    frames = [frame(SimSync(k), cs, 0.001 * i) for i, k in enumerate(cycles)]
    assert another_run_starts(frames, CODEC) == [5]
