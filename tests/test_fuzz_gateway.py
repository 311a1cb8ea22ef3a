"""Fuzzing the gateway's input path with hypothesis (a bounded number; the benchmark-style
``benchmarks/fuzz_gateway.py --frames 100000`` runs the volume).

Frames on every ID and at random: any DLC 0..8, extended IDs, remote and error frames, CAN FD
frames up to 64 bytes, and sequences of E2E-valid input frames (right CRC, next counter) with
arbitrary raw signal values (out of range, the not-available patterns, undefined enums). Into
``on_frame`` + ``cycle`` and into the lock-step ``on_sync_stream``. The gateway must raise
nothing, send exactly one correction per cycle and a status on every 10th, E2E- and SecOC-good,
with a finite angle inside the output bound.

Every output is checked against the gateway's own limits (:class:`rda.fuzz.GatewayHarness`):
its hard caps (+-5 deg, 40 deg/s) and the speed-scheduled authority and rate of
gateway/limits.py at the speed it used.
"""

from __future__ import annotations

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.codec import (
    FRAME_TYPES,
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Codec,
    Frame,
    SteeringAngle,
    VehicleSpeed,
)
from gateway.inputs import INPUT_TYPES
from rda.fuzz import FrameSource, GatewayHarness, OutputBound

CODEC = Codec.default()
KNOWN_IDS = [CODEC.frame_id(t) for t in FRAME_TYPES]
INPUT_IDS = [CODEC.frame_id(t) for t in INPUT_TYPES]
FUZZ = settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)

ids = st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF))
classic = st.builds(
    lambda fid, data: can.Message(arbitration_id=fid, data=data, is_extended_id=False),
    ids, st.binary(max_size=8),
)  # fmt: skip
extended = st.builds(
    lambda fid, data: can.Message(arbitration_id=fid, data=data, is_extended_id=True),
    st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, (1 << 29) - 1)), st.binary(max_size=8),
)  # fmt: skip
remote = st.builds(
    lambda fid, dlc: can.Message(
        arbitration_id=fid, is_remote_frame=True, dlc=dlc, is_extended_id=False
    ),
    ids, st.integers(0, 8),
)  # fmt: skip
error = st.builds(
    lambda fid, data: can.Message(arbitration_id=fid, is_error_frame=True, data=data),
    ids, st.binary(max_size=8),
)  # fmt: skip
fd = st.builds(
    lambda fid, data: can.Message(arbitration_id=fid, data=data, is_fd=True, is_extended_id=False),
    ids, st.one_of(st.binary(max_size=64), st.binary(min_size=64, max_size=64)),
)  # fmt: skip
garbage = st.one_of(classic, extended, remote, error, fd)
#: ("valid", id, payload): made E2E-valid with the next counter when it is pushed
valid = st.tuples(st.just("valid"), st.sampled_from(INPUT_IDS), st.binary(min_size=8, max_size=8))
#: one step: a frame, a valid frame, or a cycle
steps = st.lists(st.one_of(garbage, valid, valid, st.just("cycle")), min_size=1, max_size=120)


def _frame(step: object, source: FrameSource) -> can.Message:
    if isinstance(step, tuple):
        _, fid, payload = step
        return source.e2e_valid(fid, bytearray(payload))
    assert isinstance(step, can.Message)
    return step


@FUZZ
@given(steps)
def test_on_frame_and_cycle(sequence: list[object]) -> None:
    harness = GatewayHarness.build(CODEC)
    source = FrameSource(CODEC)
    t_s = 0.0
    for step in [*sequence, "cycle"]:
        if step == "cycle":
            harness.cycle(t_s)
            t_s += 0.01
        else:
            harness.push(_frame(step, source), t_s)
    assert harness.findings == []


@FUZZ
@given(steps, st.integers(0, 3))
def test_sync_stream(sequence: list[object], restart_every: int) -> None:
    harness = GatewayHarness.build(CODEC)
    source = FrameSource(CODEC)
    cycles = 0
    for step in sequence:
        if step == "cycle":
            cycles += 1
            if restart_every and cycles % (restart_every * 7) == 0:
                source.sync_cycle = -1  # the next sync is cycle 0: a new run
            harness.sync(source.sync())
        else:
            harness.sync(_frame(step, source))
    assert harness.findings == []


def test_fuzz_source_runs_clean_within_the_limits() -> None:
    """A few thousand frames of the benchmark's source, both paths (fast, repeatable)."""
    harness = GatewayHarness.build(CODEC)
    source = FrameSource(CODEC, seed=3)
    for i in range(4000):
        harness.push(source.next(), i * 0.0025)
        if i % 4 == 3:
            harness.cycle(i * 0.0025)
    assert harness.cycles == 1000 and harness.findings == []


def _inputs(y_la_m: float, counter: int = 0) -> list[can.Message]:
    frames: list[Frame] = [
        SteeringAngle(0.0, True),
        CameraLane(y_la_m, 45.0, 3, True),
        VehicleSpeed(25.0, True),
        ActuatorStatus(0.0, ActuatorState.IDLE),
    ]
    return [CODEC.encode(f, counter % 15) for f in frames]


def test_output_within_the_actuator_authority() -> None:
    """The example hypothesis found before the limits were wired, shrunk by hand: one E2E-valid
    camera frame claiming the lane is 30 m away (flagged valid, quality high) made the gateway
    step to the wire's 5.12 deg in one cycle. Now a camera beyond 30 m is refused, the
    gateway never arms on it, and nothing moves."""
    harness = GatewayHarness.build(CODEC)
    assert harness.bound == OutputBound()  # the actuator's +-5 deg and 40 deg/s
    for k in range(40):
        for msg in _inputs(31.0, counter=k):
            harness.push(msg, k * 0.01)
        harness.cycle(k * 0.01)
    assert harness.findings == [] and harness.last_rad == 0.0
    assert harness.node.mode.name == "INIT"  # the camera is IMPLAUSIBLE: never armed


def test_a_lane_far_off_gets_at_most_the_limits() -> None:
    """A lane far off but plausible (10 m, held): the law asks for more than the rate limit
    gives, and the output climbs at the rate limit."""
    harness = GatewayHarness.build(CODEC)
    for k in range(120):
        for msg in _inputs(10.0, counter=k):
            harness.push(msg, k * 0.01)
        harness.cycle(k * 0.01)
    last = harness.node.ecu.last
    assert last is not None and last.mode.name == "ACTIVE" and last.limited
    assert harness.findings == [] and harness.last_rad != 0.0


def test_the_harness_catches_an_output_beyond_the_rate_limit() -> None:
    """The checker can fail: an output moved by more than the rate limit is reported."""
    harness = GatewayHarness.build(CODEC, strict=False)
    for k in range(30):
        for msg in _inputs(3.9, counter=k):
            harness.push(msg, k * 0.01)
        harness.cycle(k * 0.01)
    harness._last_own_rad = 0.01  # as if the gateway had been at 0.57 deg
    harness.node.cycle(0.3)
    harness._check_scheduled()
    assert [f.what.split(" ")[0] for f in harness.findings] == ["delta_C"]


def test_harness_catches_a_wrong_frame_count() -> None:
    """The checker can fail (a mutation check of the oracle)."""
    harness = GatewayHarness.build(CODEC)
    with pytest.raises(AssertionError, match="sent IDs"):
        harness.check([], expect_status=False)
