"""gateway/limits.py: sweeps of every input, speed and previous output (opendbc's car-safety
habit), written once as a contract and run for the scalar and the batch form."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.limits import (
    ACTUATOR_MAX_ANGLE_RAD,
    ACTUATOR_MAX_RATE_RAD_S,
    DEFAULT_LIMITS,
    NOMINAL_LIMITS,
    ROBUST_LIMITS,
    BatchLimiter,
    LimitsError,
    SteeringLimits,
    WindowedLimiter,
    clamp,
    max_angle_rad,
    max_rate_rad_s,
    ramp_to_zero,
)
from vehicle_model.params import NOMINAL, TABLE1_RANGES
from vehicle_sim.actuator import ActuatorConfig

DT_S = 0.01
#: room for the rounding of prev +- step (a few ulps of the largest angle)
EPS = 1e-12

SPEEDS_MPS = [
    *np.linspace(0.0, 80.0, 81).tolist(),
    -25.0,
    0.3,
    math.nan,
    math.inf,
    -math.inf,
]
DEG = math.pi / 180.0
COMMANDS_RAD = [
    *(d * DEG for d in np.linspace(-12.0, 12.0, 97)),
    1e-9,
    -1e-9,
    1e3,
    -1e3,
    math.inf,
    -math.inf,
    math.nan,
]


def reference_inverse_gain(
    speed_mps: float, m: float = 1300.0, cf: float = 100_000.0, cr: float = 160_000.0
) -> float:
    """l/u^2 + K_us of a car of Table 1 (the nominal one by default), computed here by hand."""
    a, b = 1.0, 1.5
    k_us = m * (b * cr - a * cf) / ((a + b) * cf * cr)  # nominal: 0.00455 rad s^2/m
    return (a + b) / speed_mps**2 + k_us


class LimiterContract:
    """What every limiter implementation must satisfy; subclasses supply :meth:`limit`."""

    def limit(
        self, command: list[float], previous: list[float], speed: list[float], dt_s: float
    ) -> tuple[list[float], list[bool]]:
        raise NotImplementedError

    def sweep(self, previous_in_limits: bool) -> None:
        rows: list[tuple[float, float, float]] = []
        for speed in SPEEDS_MPS:
            authority = max_angle_rad(speed)
            step = max_rate_rad_s(speed) * DT_S
            if previous_in_limits:
                previous_values = np.linspace(-authority, authority, 11).tolist()
            else:
                previous_values = [s * (authority + k * step) for s in (-1, 1) for k in (0.5, 3)]
            rows += itertools.product(COMMANDS_RAD, previous_values, [speed])
        command, previous, speed = (list(col) for col in zip(*rows, strict=True))
        out, limited = self.limit(command, previous, speed, DT_S)
        for cmd, prev, u, o, lim in zip(command, previous, speed, out, limited, strict=True):
            authority = max_angle_rad(u)
            step = max_rate_rad_s(u) * DT_S
            assert math.isfinite(o)
            assert abs(o - prev) <= step + EPS, (cmd, prev, u, o)
            if abs(prev) <= authority:
                assert abs(o) <= authority + EPS, (cmd, prev, u, o)
            else:  # unwinding at the full rate toward the authority
                assert abs(o) < abs(prev)
                assert abs(o) <= authority + EPS or abs(abs(prev) - abs(o) - step) <= EPS
            assert lim == (o != cmd)
            reachable = abs(cmd) <= authority and abs(cmd - prev) <= step
            if reachable:
                assert o == cmd and not lim

    def test_sweep_previous_within_limits(self) -> None:
        self.sweep(previous_in_limits=True)

    def test_sweep_previous_beyond_authority(self) -> None:
        self.sweep(previous_in_limits=False)

    def test_nan_command_fades_toward_zero(self) -> None:
        out, limited = self.limit([math.nan], [0.01], [25.0], DT_S)
        assert out[0] == pytest.approx(0.01 - max_rate_rad_s(25.0) * DT_S) and limited[0]

    # one contract method run by two subclasses: hypothesis sees two executors; the examples
    # are valid for both implementations, so sharing them is harmless
    @settings(
        max_examples=60, deadline=None, suppress_health_check=[HealthCheck.differing_executors]
    )
    @given(
        st.lists(
            st.tuples(
                st.floats(allow_nan=True, allow_infinity=True, width=64),
                st.floats(min_value=0.0, max_value=60.0),
            ),
            min_size=1,
            max_size=200,
        )
    )
    def test_random_sequences_never_leave_the_limits(
        self, steps: list[tuple[float, float]]
    ) -> None:
        previous = 0.0
        speed_prev = steps[0][1]
        for command, speed in steps:
            out, _ = self.limit([command], [previous], [speed], DT_S)
            o = out[0]
            assert abs(o - previous) <= max_rate_rad_s(speed) * DT_S + EPS
            # authority holds whenever the previous output was inside the new authority
            if abs(previous) <= max_angle_rad(speed) or speed <= speed_prev:
                assert abs(o) <= max(max_angle_rad(speed), abs(previous)) + EPS
            previous, speed_prev = o, speed


class TestScalarClamp(LimiterContract):
    def limit(
        self, command: list[float], previous: list[float], speed: list[float], dt_s: float
    ) -> tuple[list[float], list[bool]]:
        results = [clamp(c, p, u, dt_s) for c, p, u in zip(command, previous, speed, strict=True)]
        return [r.command_rad for r in results], [r.limited for r in results]


class TestBatchClamp(LimiterContract):
    def limit(
        self, command: list[float], previous: list[float], speed: list[float], dt_s: float
    ) -> tuple[list[float], list[bool]]:
        limiter = BatchLimiter(len(command))
        out, limited = limiter.clamp(np.array(command), np.array(previous), np.array(speed), dt_s)
        return out.tolist(), limited.tolist()


@pytest.mark.parametrize(
    ("limits", "masses"),
    [
        (NOMINAL_LIMITS, (1300.0, 100_000.0, 160_000.0)),
        (ROBUST_LIMITS, (1100.0, 100_000.0, 80_000.0)),
    ],
    ids=["nominal", "robust"],
)  # fmt: skip
def test_limits_match_a_hand_computation(
    limits: SteeringLimits, masses: tuple[float, float, float]
) -> None:
    """The nominal car's conversion, and the robust one: Table 1's least understeering corner
    (m 1100 kg, Cf 100 kN/rad, Cr 80 kN/rad)."""
    speeds = np.array([12.0, 15.0, 20.0, 25.0, 30.0, 35.0, 50.0])
    inv = np.array([reference_inverse_gain(u, *masses) for u in speeds])
    np.testing.assert_allclose([max_angle_rad(u, limits) for u in speeds], 3.0 * inv, rtol=1e-12)
    np.testing.assert_allclose([max_rate_rad_s(u, limits) for u in speeds], 5.0 * inv, rtol=1e-12)


def test_the_gateway_runs_the_nominal_limits() -> None:
    assert DEFAULT_LIMITS == NOMINAL_LIMITS
    assert math.degrees(max_angle_rad(25.0)) == pytest.approx(1.4696, abs=1e-4)
    assert math.degrees(max_angle_rad(25.0, ROBUST_LIMITS)) == pytest.approx(0.8766, abs=1e-4)


def test_lateral_acceleration_and_jerk_of_the_limits_are_the_budget() -> None:
    """Back through a_y = u^2 delta / (l + K_us u^2): the limits give exactly 3 and 5, on the
    car each set was converted for."""
    for limits, k_us in ((NOMINAL_LIMITS, 0.00455), (ROBUST_LIMITS, 0.0011)):
        for u in (15.0, 25.0, 35.0):
            gain = u**2 / (NOMINAL.l + k_us * u**2)
            assert gain * max_angle_rad(u, limits) == pytest.approx(3.0, rel=1e-3)
            assert gain * max_rate_rad_s(u, limits) == pytest.approx(5.0, rel=1e-3)


def test_the_actuator_caps_rule_at_low_speed() -> None:
    assert max_angle_rad(0.0) == ACTUATOR_MAX_ANGLE_RAD
    assert max_rate_rad_s(0.0) == ACTUATOR_MAX_RATE_RAD_S
    assert max_angle_rad(8.0) == ACTUATOR_MAX_ANGLE_RAD


def test_the_caps_are_the_simulated_actuators() -> None:
    cfg = ActuatorConfig()
    assert cfg.max_angle_rad == ACTUATOR_MAX_ANGLE_RAD
    assert cfg.max_rate_rad_s == ACTUATOR_MAX_RATE_RAD_S


def test_limits_shrink_with_speed_and_nonfinite_speeds_get_the_strictest() -> None:
    speeds = np.linspace(0.0, DEFAULT_LIMITS.max_speed_mps, 200)
    angles = [max_angle_rad(u) for u in speeds]
    rates = [max_rate_rad_s(u) for u in speeds]
    assert all(a >= b for a, b in itertools.pairwise(angles))
    assert all(a >= b for a, b in itertools.pairwise(rates))
    strictest = max_angle_rad(DEFAULT_LIMITS.max_speed_mps)
    for u in (math.nan, math.inf, -math.inf, 1e9):
        assert max_angle_rad(u) == strictest


def test_scalar_and_batch_are_identical() -> None:
    rng = np.random.default_rng(9)
    n = 5000
    speed = rng.uniform(-5.0, 90.0, n)
    speed[::97] = np.nan
    previous = rng.uniform(-0.05, 0.05, n)
    command = rng.normal(0.0, 0.05, n)
    command[::89] = np.nan
    out, limited = BatchLimiter(n).clamp(command, previous, speed, DT_S)
    scalar = [clamp(c, p, u, DT_S) for c, p, u in zip(command, previous, speed, strict=True)]
    np.testing.assert_array_equal(out, [r.command_rad for r in scalar])
    np.testing.assert_array_equal(limited, [r.limited for r in scalar])
    batch = BatchLimiter(n)
    np.testing.assert_array_equal(batch.max_angle_rad(speed), [max_angle_rad(u) for u in speed])


def test_batch_in_place_on_the_previous_array() -> None:
    limiter = BatchLimiter(3)
    state = np.zeros(3)
    for _ in range(1000):
        limiter.clamp(np.array([1.0, -1.0, 0.0]), state, np.full(3, 25.0), DT_S, out=state)
    np.testing.assert_allclose(state, [max_angle_rad(25.0), -max_angle_rad(25.0), 0.0])


def test_ramp_to_zero_reaches_zero_in_bounded_time_and_stays() -> None:
    value, cycles = max_angle_rad(15.0), 0
    while value != 0.0:
        new = ramp_to_zero(value, 15.0, DT_S)
        assert abs(new - value) <= max_rate_rad_s(15.0) * DT_S + EPS
        value, cycles = new, cycles + 1
    assert cycles == math.ceil(max_angle_rad(15.0) / (max_rate_rad_s(15.0) * DT_S))
    assert ramp_to_zero(0.0, 15.0, DT_S) == 0.0


def test_an_oversteering_car_loses_authority_above_its_critical_speed() -> None:
    limits = SteeringLimits(wheelbase_m=2.5, understeer_gradient_rad_s2_per_m=-0.0025)
    critical = math.sqrt(2.5 / 0.0025)  # l / -K_us = u_crit^2
    assert max_angle_rad(critical + 1.0, limits) == 0.0
    assert clamp(0.1, 0.0, critical + 1.0, DT_S, limits).command_rad == 0.0


def test_from_params_uses_the_parameter_set() -> None:
    light = NOMINAL.replace(m=TABLE1_RANGES["m"][0], Cr=TABLE1_RANGES["Cr"][0])
    assert SteeringLimits.from_params(light).understeer_gradient_rad_s2_per_m < (
        NOMINAL_LIMITS.understeer_gradient_rad_s2_per_m
    )
    assert SteeringLimits.from_params(max_lateral_accel_mps2=2.0).max_lateral_accel_mps2 == 2.0


@pytest.mark.parametrize("dt_s", [0.0, -0.01, math.nan, math.inf])
def test_bad_time_step_is_a_programming_error(dt_s: float) -> None:
    with pytest.raises(LimitsError, match="dt_s"):
        clamp(0.0, 0.0, 25.0, dt_s)
    with pytest.raises(LimitsError, match="dt_s"):
        BatchLimiter(1).clamp(np.zeros(1), np.zeros(1), np.full(1, 25.0), dt_s)


def test_nonfinite_previous_is_a_programming_error() -> None:
    with pytest.raises(LimitsError, match="previous"):
        clamp(0.0, math.nan, 25.0, DT_S)
    with pytest.raises(LimitsError, match="previous"):
        BatchLimiter(1).clamp(np.zeros(1), np.array([math.inf]), np.full(1, 25.0), DT_S)


@pytest.mark.parametrize(
    "field", ["wheelbase_m", "max_lateral_accel_mps2", "actuator_max_angle_rad", "max_speed_mps"]
)
def test_bad_configuration_says_what_was_expected(field: str) -> None:
    kwargs = {"wheelbase_m": 2.5, "understeer_gradient_rad_s2_per_m": 0.004, field: -1.0}
    with pytest.raises(LimitsError, match=f"expected {field} > 0"):
        SteeringLimits(**kwargs)
    with pytest.raises(LimitsError, match="n >= 1"):
        BatchLimiter(0)


# --- the windowed (0.5 s moving-average) reading of the jerk budget ------------------------


def lateral_accel(delta_rad: float, speed_mps: float) -> float:
    return delta_rad / reference_inverse_gain(speed_mps)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-0.2, 0.2) | st.just(math.nan), min_size=1, max_size=300),
    st.floats(15.0, 35.0),
    st.floats(-0.5, 0.5),  # speed change per second [m/s^2]
)
def test_windowed_limiter_keeps_the_half_second_jerk_budget(
    commands: list[float], speed0: float, accel: float
) -> None:
    lim = WindowedLimiter()
    n = round(0.5 / DT_S)
    actuator_step = ACTUATOR_MAX_RATE_RAD_S * DT_S
    accels = []
    previous = 0.0
    for k, command in enumerate(commands):
        speed = speed0 + accel * k * DT_S
        out = lim.clamp(command, previous, speed).command_rad
        assert abs(out - previous) <= actuator_step + EPS
        assert abs(out) <= max_angle_rad(speed) + EPS
        accels.append(lateral_accel(out, speed))
        previous = out
    history = [0.0] * n + accels
    for k in range(n, len(history)):
        assert abs(history[k] - history[k - n]) <= 5.0 * 0.5 + 1e-9


def test_windowed_limiter_is_faster_than_the_strict_rate_but_within_the_window() -> None:
    lim, strict = WindowedLimiter(), 0.0
    out = 0.0
    target = math.radians(0.7)  # an onset at 25 m/s: inside the 0.5 s budget (1.22 deg)
    for _ in range(2):
        out = lim.clamp(target, out, 25.0).command_rad
        strict = clamp(target, strict, 25.0, DT_S).command_rad
    assert out == target  # two actuator steps of 0.4 deg
    assert strict < math.radians(0.06)  # the strict reading: 2.45 deg/s
    # the full authority is more than the 0.5 s budget: it takes a second window
    lim.reset()
    out, cycles = 0.0, 0
    while out < max_angle_rad(25.0):
        out = lim.clamp(1.0, out, 25.0).command_rad
        cycles += 1
    assert 50 < cycles <= 100


def test_windowed_limiter_configuration() -> None:
    assert WindowedLimiter().window_s == pytest.approx(0.5)
    with pytest.raises(LimitsError, match="whole number of cycles"):
        WindowedLimiter(dt_s=0.3)
    with pytest.raises(LimitsError, match="dt_s"):
        WindowedLimiter(dt_s=0.0)
    with pytest.raises(LimitsError, match="previous"):
        WindowedLimiter().clamp(0.0, math.nan, 25.0)
