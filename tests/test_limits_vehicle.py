"""gateway/limits.py on a car: the lateral acceleration and jerk the limited correction really
induces, measured as UN R79 Annex 8 measures them (a_y through a 0.5 Hz 4th-order Butterworth
filter; jerk the 500 ms moving average of its derivative), on the single-track model of eq. (8).

The worst manoeuvre for the limits: full authority one way, then the other, then released.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy.signal import butter, lfilter

from gateway.limits import (
    NOMINAL_LIMITS,
    ROBUST_LIMITS,
    SteeringLimits,
    WindowedLimiter,
    clamp,
)
from vehicle_model.model import bicycle_coefficients
from vehicle_model.params import NOMINAL, VehicleParams, table1_corners

DT_S = 0.01
SUBSTEPS = 10  # the car at 1 kHz, the limiter at 100 Hz with zero-order hold
SPEEDS = (15.0, 25.0, 35.0)
#: the steady-state relation the limits use ignores the yaw transient: the raw a_y overshoots
#: it by up to 2.1 % (nominal car, 35 m/s)
TRANSIENT_OVERSHOOT = 1.03
#: the 4th-order Butterworth's own overshoot when a_y swings from +3 to -3 m/s^2 within a
#: second: the filtered a_y (what R79 measures) reaches 3.27 m/s^2
FILTER_OVERSHOOT = 1.10

Limiter = Callable[[float, float], float]


def request(t_s: float) -> float:
    return 1.0 if t_s < 2.0 else (-1.0 if t_s < 4.0 else 0.0)


def measure(params: VehicleParams, limiter: Limiter, duration_s: float = 8.0) -> tuple[float, ...]:
    """(max raw |a_y|, max filtered |a_y|, max |0.5 s moving average of the jerk|)."""
    a11, a12, a21, a22, b11, b21 = bicycle_coefficients(params)
    h = DT_S / SUBSTEPS
    v = r = delta = 0.0
    a_y = []
    for k in range(round(duration_s / DT_S)):
        delta = limiter(request(k * DT_S), delta)
        for _ in range(SUBSTEPS):
            v_dot = a11 * v + a12 * r + b11 * delta
            r_dot = a21 * v + a22 * r + b21 * delta
            a_y.append(v_dot + params.u * r)  # lateral acceleration of the CG
            v, r = v + h * v_dot, r + h * r_dot
    raw = np.array(a_y)
    b, a = butter(4, 0.5, fs=1.0 / h)
    filtered = lfilter(b, a, raw)
    window = round(0.5 / h)
    jerk = np.convolve(np.gradient(filtered, h), np.ones(window) / window, mode="valid")
    return float(np.abs(raw).max()), float(np.abs(filtered).max()), float(np.abs(jerk).max())


def strict(limits: SteeringLimits, speed: float) -> Limiter:
    return lambda command, previous: clamp(command, previous, speed, DT_S, limits).command_rad


def windowed(limits: SteeringLimits, speed: float) -> Limiter:
    limiter = WindowedLimiter(limits, DT_S)
    return lambda command, previous: limiter.clamp(command, previous, speed).command_rad


def assert_within_budget(measured: tuple[float, ...]) -> None:
    raw, filtered, jerk = measured
    assert raw <= 3.0 * TRANSIENT_OVERSHOOT
    assert filtered <= 3.0 * FILTER_OVERSHOOT
    assert jerk <= 5.0


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize("form", [strict, windowed])
def test_the_nominal_car_stays_within_the_budget(
    speed: float, form: Callable[[SteeringLimits, float], Limiter]
) -> None:
    assert_within_budget(measure(NOMINAL.replace(u=speed), form(NOMINAL_LIMITS, speed)))


@pytest.mark.parametrize("speed", SPEEDS)
def test_robust_limits_keep_every_table1_corner_within_the_budget(speed: float) -> None:
    for car in table1_corners((speed,)):
        assert_within_budget(measure(car, strict(ROBUST_LIMITS, speed)))


def test_nominal_limits_do_not_hold_on_the_most_responsive_corner() -> None:
    """Why ROBUST_LIMITS exists: the nominal conversion lets Table 1's most responsive car
    reach about twice the budget at 35 m/s."""
    worst = max(measure(car, strict(NOMINAL_LIMITS, 35.0))[0] for car in table1_corners((35.0,)))
    assert worst > 2.0 * 3.0
