"""gateway/plausibility.py: each check, at its boundaries."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.frames import ActuatorState, ActuatorStatus, CameraLane, SteeringAngle, VehicleSpeed
from gateway.plausibility import (
    CERTIFIED_SPEED_MPS,
    DEFAULT_PLAUSIBILITY,
    Failures,
    InputStatus,
    PlausibilityConfig,
    PlausibilityError,
    check_actuator,
    check_camera,
    check_speed,
    check_steering,
    input_status,
    max_y_la_jump_m,
    speed_certified,
)
from vehicle_model.params import NOMINAL, TABLE1_RANGES

DEG = math.pi / 180.0
NONFINITE = [math.nan, math.inf, -math.inf]


def camera(y_la_m: float = 1.0, look_ahead_m: float = 45.0, quality: int = 3) -> CameraLane:
    return CameraLane(y_la_m, look_ahead_m, quality, True)


# --- steering ----------------------------------------------------------------------------


def test_a_good_steering_angle_passes() -> None:
    assert check_steering(SteeringAngle(0.3 * DEG)) == Failures.NONE


def test_steering_checks() -> None:
    assert check_steering(SteeringAngle(0.0, valid=False)) == Failures.SENDER_INVALID
    assert check_steering(SteeringAngle(34.9 * DEG)) == Failures.NONE
    assert check_steering(SteeringAngle(-35.1 * DEG)) == Failures.OUT_OF_RANGE
    for value in NONFINITE:
        assert check_steering(SteeringAngle(value)) == Failures.NOT_FINITE


# --- speed -------------------------------------------------------------------------------


def test_the_certified_range_is_table_1s() -> None:
    assert CERTIFIED_SPEED_MPS == TABLE1_RANGES["u"] == (15.0, 35.0)


@pytest.mark.parametrize(
    ("speed", "expected"),
    [
        (15.0, Failures.NONE),
        (25.0, Failures.NONE),
        (35.0, Failures.NONE),
        (14.99, Failures.SPEED_NOT_CERTIFIED),
        (35.01, Failures.SPEED_NOT_CERTIFIED),
        (0.0, Failures.SPEED_NOT_CERTIFIED),
        (70.0, Failures.SPEED_NOT_CERTIFIED),
        (70.1, Failures.OUT_OF_RANGE),
        (-0.1, Failures.OUT_OF_RANGE),
        (math.nan, Failures.NOT_FINITE),
        (math.inf, Failures.NOT_FINITE),
    ],
)
def test_speed_checks(speed: float, expected: Failures) -> None:
    assert check_speed(VehicleSpeed(speed)) == expected


def test_an_uncertified_speed_is_still_usable_but_not_certified() -> None:
    failures = check_speed(VehicleSpeed(40.0))
    assert failures.usable() and not failures.certified()
    assert not check_speed(VehicleSpeed(25.0, valid=False)).usable()
    assert speed_certified(25.0) and not speed_certified(math.nan)


# --- camera ------------------------------------------------------------------------------


def test_a_good_camera_frame_passes() -> None:
    assert check_camera(camera()) == Failures.NONE
    assert check_camera(camera(1.5), camera(1.0), 0.04, 25.0) == Failures.NONE


def test_camera_value_checks() -> None:
    assert check_camera(CameraLane(0.0, 45.0, 3, False)) == Failures.SENDER_INVALID
    assert check_camera(camera(30.0)) == Failures.NONE
    assert check_camera(camera(-30.1)) == Failures.OUT_OF_RANGE
    for value in NONFINITE:
        assert check_camera(camera(value)) & Failures.NOT_FINITE
        assert check_camera(camera(look_ahead_m=value)) & Failures.NOT_FINITE


@pytest.mark.parametrize(
    ("quality", "expected"),
    [
        (3, Failures.NONE),
        (2, Failures.NONE),
        (1, Failures.QUALITY_LOW),
        (0, Failures.QUALITY_LOW | Failures.SENDER_INVALID),
    ],
)
def test_camera_quality_below_what_the_dde_needs(quality: int, expected: Failures) -> None:
    assert check_camera(camera(quality=quality)) == expected


def test_the_designed_look_ahead_is_table_1s() -> None:
    assert DEFAULT_PLAUSIBILITY.design_look_ahead_m == NOMINAL.x_la == 45.0


@pytest.mark.parametrize(
    ("look_ahead_m", "mismatch"),
    [(45.0, False), (45.5, False), (44.5, False), (45.6, True), (30.0, True), (60.0, True)],
)
def test_a_camera_with_another_look_ahead_is_caught(look_ahead_m: float, mismatch: bool) -> None:
    """Issue 9: a 30 m camera gave byte-identical corrections to a 45 m one, unnoticed."""
    failures = check_camera(camera(look_ahead_m=look_ahead_m))
    assert bool(failures & Failures.LOOK_AHEAD_MISMATCH) is mismatch


def test_the_jump_bound_is_the_physical_one() -> None:
    u, dt = 25.0, 0.04
    rate = u * math.sin(15 * DEG) + u * math.tan(5 * DEG) + 45.0 * 9.81 / u
    assert max_y_la_jump_m(u, dt) == pytest.approx(rate * dt + 0.05)
    assert max_y_la_jump_m(0.0, dt) == max_y_la_jump_m(5.0, dt)  # floored speed
    assert max_y_la_jump_m(math.nan, dt) == max_y_la_jump_m(70.0, dt)
    with pytest.raises(PlausibilityError, match="dt_s"):
        max_y_la_jump_m(25.0, -1.0)


@pytest.mark.parametrize("speed", [15.0, 25.0, 35.0])
def test_a_y_la_jump_beyond_the_bound_is_caught(speed: float) -> None:
    dt = 0.04
    bound = max_y_la_jump_m(speed, dt)
    before = camera(0.5)
    assert check_camera(camera(0.5 + 0.99 * bound), before, dt, speed) == Failures.NONE
    assert check_camera(camera(0.5 - 1.01 * bound), before, dt, speed) == Failures.JUMP
    assert check_camera(camera(0.5 + 3.5), before, dt, speed) == Failures.JUMP  # a lane width
    # two lost frames: three times the time, three times the room
    assert check_camera(camera(0.5 + 2.0 * bound), before, 3 * dt, speed) == Failures.NONE


def test_no_jump_check_without_a_speed_or_a_previous_frame() -> None:
    assert check_camera(camera(10.0), camera(0.0), 0.04, math.nan) == Failures.NONE
    assert check_camera(camera(10.0), None, 0.04, 25.0) == Failures.NONE


@settings(max_examples=300, deadline=None)
@given(
    st.floats(15.0, 35.0),
    st.floats(-0.4, 0.4),  # heading relative to the road [rad], beyond 15 deg
    st.floats(-0.3, 0.3),  # yaw rate [rad/s]
)
def test_motion_the_car_can_make_never_counts_as_a_jump(
    speed: float, heading: float, yaw_rate: float
) -> None:
    """A kinematically possible step of eq. (3)-(4) over one camera period passes."""
    heading = max(-15 * DEG, min(15 * DEG, heading))
    yaw_rate = max(-9.81 / speed, min(9.81 / speed, yaw_rate))
    dt = 0.04
    step = (speed * math.sin(heading) + 45.0 * yaw_rate) * dt
    assert check_camera(camera(1.0 + step), camera(1.0), dt, speed) == Failures.NONE


# --- actuator ----------------------------------------------------------------------------


def test_actuator_checks() -> None:
    ok = ActuatorStatus(1.0 * DEG, ActuatorState.ACTIVE)
    assert check_actuator(ok) == Failures.NONE
    assert check_actuator(ActuatorStatus(0.0, ActuatorState.FAULT)) == Failures.SENDER_INVALID
    assert check_actuator(ActuatorStatus(5.0 * DEG, ActuatorState.ACTIVE)) == Failures.NONE
    assert check_actuator(ActuatorStatus(5.2 * DEG, ActuatorState.ACTIVE)) == Failures.OUT_OF_RANGE
    assert check_actuator(ActuatorStatus(math.nan, ActuatorState.IDLE)) == Failures.NOT_FINITE


# --- the summary -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("e2e_valid", "fresh", "failures", "expected"),
    [
        (True, True, Failures.NONE, InputStatus.VALID),
        (True, True, Failures.SPEED_NOT_CERTIFIED, InputStatus.VALID),
        (True, True, Failures.QUALITY_LOW, InputStatus.IMPLAUSIBLE),
        (False, True, Failures.NONE, InputStatus.MISSING),
        (True, False, Failures.NONE, InputStatus.MISSING),
        (False, False, Failures.JUMP, InputStatus.MISSING),
    ],
)
def test_input_status(
    e2e_valid: bool, fresh: bool, failures: Failures, expected: InputStatus
) -> None:
    assert input_status(e2e_valid, fresh, failures) is expected


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"certified_speed_mps": (35.0, 15.0)}, "certified speeds"),
        ({"min_camera_quality": 4}, "min_camera_quality"),
        ({"design_look_ahead_m": 0.0}, "design_look_ahead_m > 0"),
    ],
)
def test_configuration_errors(changes: dict[str, object], message: str) -> None:
    with pytest.raises(PlausibilityError, match=message):
        PlausibilityConfig(**changes)  # type: ignore[arg-type]
