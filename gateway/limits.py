"""Output authority and rate limits of the steering correction ``delta_C``, as pure functions.

The limits live apart from the control law (openpilot's ``values.py`` limits and opendbc's safety
functions): whatever the law asks for, :func:`clamp` decides what may go out. Both limits are
scheduled on speed from a lateral budget for the *lateral acceleration and jerk that the
correction induces*:

========================  ===========  =======================================================
budget                    value        source
========================  ===========  =======================================================
lateral acceleration      3 m/s^2      ISO 11270:2014 (LKAS) 5.4 ``LKAS_Lat_Acel_max``; UN R79
                                       (03 series) 5.6.2.1.3 for ACSF of Category B1
lateral jerk              5 m/s^3      ISO 11270:2014 5.4 ``LKAS_Lat_Jerk_max``, moving average
                                       over half a second; UN R79 5.6.2.1.3, measured as in its
                                       Annex 8 (0.5 Hz 4th-order Butterworth on a_y, 500 ms
                                       moving average of its derivative)
actuator angle            +-5 deg      the steering actuator's hard authority (front wheel)
actuator rate             40 deg/s     the steering actuator's slew limit (front wheel)
========================  ===========  =======================================================

The same 3 m/s^2 and 5 m/s^3 are openpilot's ``ISO_LATERAL_ACCEL`` / ``ISO_LATERAL_JERK``
(opendbc ``car/lateral.py``, "ISO 11270"). ISO 11270 also asks (5.4) that a transition from
active to stand-by "shall not end suddenly but shall be faded out smoothly": that fade is
:func:`ramp_to_zero`, at the same rate limit.

From angle to lateral acceleration the module uses the kinematic steady-state relation of the
single-track model (the steady-state gain of eq. (8), cf. f0 of eq. (21))::

    a_y = u^2 delta / (l + K_us u^2)            so     |delta| <= a_max (l/u^2 + K_us)
    da_y/dt = u^2 ddelta/dt / (l + K_us u^2)    so     |ddelta/dt| <= j_max (l/u^2 + K_us)

with ``l = a + b`` and an understeer gradient ``K_us``. The rate bound treats the car as
quasi-static; the 0.5 s averaging of the jerk criterion is what makes that a fair reading.

Which car. The gateway runs :data:`NOMINAL_LIMITS` (:data:`DEFAULT_LIMITS` is it): the
conversion with Table 1's nominal car, 2.69 deg and 4.49 deg/s at 15 m/s, 1.47 deg and
2.45 deg/s at 25 m/s, 1.13 deg and 1.89 deg/s at 35 m/s; below about 10 m/s the actuator's
5 deg is the tighter bound. On Table 1's most responsive corner (m 1100 kg, Cf 100 kN/rad,
Cr 80 kN/rad: ``K_us`` 0.0011 instead of the nominal 0.00455) those angles give up to twice
the budget (6.3 m/s^2 at 35 m/s in the tests' bicycle-model runs). :data:`ROBUST_LIMITS`
converts with that corner and holds the budget on every corner, at about half the authority
above 25 m/s (2.10 / 0.88 / 0.54 deg). What that costs was measured with it wired
(``ModeConfig(limits=ROBUST_LIMITS)``): the proposed law keeps fig9 and fig10 on the road at
all 48 corners (a test), but fig2's distracted driver leaves the road within 3 s even with
every input healthy (6.3 m; nominal: 5.18 m, on it), and the direct baseline leaves fig10 at
one 35 m/s corner. A production gateway would convert with its vehicle variant's calibrated
gain (a much narrower range than Table 1's) or close the loop on the measured lateral
acceleration; this one keeps the nominal conversion and states the 2x as a residual risk
(docs/safety.md). Non-finite speeds get the strictest limits (those of ``max_speed_mps``).

Two readings of the jerk budget. :func:`clamp` (and :class:`BatchLimiter`) take it strictly,
as a bound on every cycle's rate; the standards bound its 0.5 s moving average, which
:class:`WindowedLimiter` enforces (the change of a_y over any half second, plus the actuator's
slew rate per cycle). The strict reading is 10 to 20 times slower than what today's law asks
for at the onset of fig9 and fig10 (peaks of 15-41 deg/s against 1.9-4.5 deg/s), so which one
the gateway uses has to be settled against the fig9 road-keeping claim when it is wired.

Priorities: the rate limit is never broken (a step of the wheel is a hazard of its own). If the
authority shrinks below the previous output (the speed rose), the output unwinds toward the
authority at the full rate, so it is either within the authority or strictly closer to it.

Two forms of the same arithmetic: scalar functions on floats (:func:`clamp`, for the real-time
gateway, no numpy overhead) and :class:`BatchLimiter` for N vehicles at once (numpy, buffers
allocated once, for the batch simulator). The tests check that both give identical results.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from rda_base.units import RAD_PER_DEG
from timing import GATEWAY_PERIOD_S
from vehicle_model.params import NOMINAL, TABLE1_RANGES, VehicleParams
from vehicle_model.reduced import understeer_gradient

__all__ = [
    "ACTUATOR_MAX_ANGLE_RAD",
    "ACTUATOR_MAX_RATE_RAD_S",
    "ACTUATOR_TIMEOUT_S",
    "DEFAULT_LIMITS",
    "ISO_JERK_WINDOW_S",
    "ISO_LATERAL_ACCEL_MPS2",
    "ISO_LATERAL_JERK_MPS3",
    "NOMINAL_LIMITS",
    "ROBUST_LIMITS",
    "BatchLimiter",
    "Limited",
    "LimitsError",
    "SteeringLimits",
    "WindowedLimiter",
    "clamp",
    "least_understeer_params",
    "max_angle_rad",
    "max_rate_rad_s",
    "ramp_to_zero",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: ISO 11270:2014 5.4 LKAS_Lat_Acel_max; UN R79 5.6.2.1.3 (ACSF Category B1) [m/s^2]
ISO_LATERAL_ACCEL_MPS2: Final = 3.0
#: ISO 11270:2014 5.4 LKAS_Lat_Jerk_max, moving average over 0.5 s; UN R79 5.6.2.1.3 [m/s^3]
ISO_LATERAL_JERK_MPS3: Final = 5.0
#: ISO 11270 5.4 / UN R79: the jerk criterion is a moving average over half a second [s]
ISO_JERK_WINDOW_S: Final = 0.5
#: the steering actuator's hard authority, front-wheel angle (vehicle_sim ActuatorConfig) [rad]
ACTUATOR_MAX_ANGLE_RAD: Final = 5.0 * RAD_PER_DEG
#: the steering actuator's slew limit, front-wheel angle (vehicle_sim ActuatorConfig) [rad/s]
ACTUATOR_MAX_RATE_RAD_S: Final = 40.0 * RAD_PER_DEG
#: the steering actuator's command timeout (vehicle_sim ActuatorConfig): without a valid
#: command for longer than this it ramps the correction to zero on its own (TIMEOUT_ZERO) [s]
ACTUATOR_TIMEOUT_S: Final = 0.05


class LimitsError(ValueError):
    """A limit configuration or a call that makes no sense (a programming error)."""


@dataclass(frozen=True, slots=True)
class SteeringLimits:
    """The budget and the car it is converted with.

    Parameters
    ----------
    wheelbase_m
        ``l = a + b`` [m].
    understeer_gradient_rad_s2_per_m
        ``K_us`` [rad s^2/m] (below eq. 20). Negative (oversteer) is allowed: above the critical
        speed the authority then drops to zero.
    max_lateral_accel_mps2, max_lateral_jerk_mps3
        The lateral budget of the correction.
    actuator_max_angle_rad, actuator_max_rate_rad_s
        Hard caps, whatever the speed.
    min_speed_mps
        Speeds below this are treated as this one (avoids ``l/0``; the actuator cap rules there).
    max_speed_mps
        Speeds above this, and non-finite ones, are treated as this one: the strictest limits.
    """

    wheelbase_m: float
    understeer_gradient_rad_s2_per_m: float
    max_lateral_accel_mps2: float = ISO_LATERAL_ACCEL_MPS2
    max_lateral_jerk_mps3: float = ISO_LATERAL_JERK_MPS3
    actuator_max_angle_rad: float = ACTUATOR_MAX_ANGLE_RAD
    actuator_max_rate_rad_s: float = ACTUATOR_MAX_RATE_RAD_S
    min_speed_mps: float = 1.0
    max_speed_mps: float = 70.0

    def __post_init__(self) -> None:
        positive = {
            "wheelbase_m": self.wheelbase_m,
            "max_lateral_accel_mps2": self.max_lateral_accel_mps2,
            "max_lateral_jerk_mps3": self.max_lateral_jerk_mps3,
            "actuator_max_angle_rad": self.actuator_max_angle_rad,
            "actuator_max_rate_rad_s": self.actuator_max_rate_rad_s,
            "min_speed_mps": self.min_speed_mps,
            "max_speed_mps": self.max_speed_mps,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise LimitsError(f"expected {name} > 0 and finite, but got {value!r}")
        if not math.isfinite(self.understeer_gradient_rad_s2_per_m):
            raise LimitsError(
                "expected a finite understeer_gradient_rad_s2_per_m, "
                f"but got {self.understeer_gradient_rad_s2_per_m!r}"
            )
        if self.min_speed_mps > self.max_speed_mps:
            raise LimitsError(
                f"expected min_speed_mps <= max_speed_mps, but got {self.min_speed_mps} > "
                f"{self.max_speed_mps}"
            )

    @classmethod
    def from_params(cls, params: VehicleParams = NOMINAL, **budget: float) -> SteeringLimits:
        """Limits for a parameter set (default: Table 1's nominal car), budget overridable."""
        return cls(
            wheelbase_m=params.l,
            understeer_gradient_rad_s2_per_m=understeer_gradient(params),
            **budget,
        )


#: the nominal car of Table 1 with the ISO 11270 / UN R79 budget and the actuator's caps: the
#: budget holds for the nominal car only (up to twice it on Table 1's most responsive corner)
NOMINAL_LIMITS: Final = SteeringLimits.from_params(NOMINAL)


def least_understeer_params(
    ranges: Mapping[str, tuple[float, float]] = TABLE1_RANGES, base: VehicleParams = NOMINAL
) -> VehicleParams:
    """The corner of Table 1's (m, Cf, Cr) box with the smallest understeer gradient: the car
    whose steady lateral acceleration per unit of steering is the largest.

    >>> p = least_understeer_params()
    >>> (p.m, p.Cf, p.Cr)
    (1100.0, 100000.0, 80000.0)
    """
    names = ("m", "Cf", "Cr")
    corners = (
        base.replace(**dict(zip(names, values, strict=True)))
        for values in itertools.product(*(ranges[n] for n in names))
    )
    return min(corners, key=understeer_gradient)


#: the same budget for the most responsive car of Table 1 (K_us = 0.0011 rad s^2/m against the
#: nominal 0.00455): it holds the budget on every corner of Table 1, NOMINAL_LIMITS does not
ROBUST_LIMITS: Final = SteeringLimits.from_params(least_understeer_params())
#: what the gateway runs: the nominal car's conversion (module docstring, "Which car")
DEFAULT_LIMITS: Final = NOMINAL_LIMITS


class Limited(NamedTuple):
    """What :func:`clamp` lets out, and whether it had to change the command."""

    command_rad: float
    limited: bool


def _inverse_gain(speed_mps: float, limits: SteeringLimits) -> float:
    """``l/u^2 + K_us`` [rad s^2/m]: front-wheel angle per unit of steady lateral acceleration."""
    u = abs(speed_mps)
    if not u <= limits.max_speed_mps:  # also catches NaN and inf
        u = limits.max_speed_mps
    elif u < limits.min_speed_mps:
        u = limits.min_speed_mps
    return limits.wheelbase_m / (u * u) + limits.understeer_gradient_rad_s2_per_m


def max_angle_rad(speed_mps: float, limits: SteeringLimits = DEFAULT_LIMITS) -> float:
    """Authority: the largest ``|delta_C|`` allowed at this speed [rad].

    >>> round(math.degrees(max_angle_rad(25.0)), 2)
    1.47
    >>> math.degrees(max_angle_rad(5.0))  # the actuator's cap rules at low speed
    5.0
    """
    angle = limits.max_lateral_accel_mps2 * _inverse_gain(speed_mps, limits)
    return max(0.0, min(angle, limits.actuator_max_angle_rad))


def max_rate_rad_s(speed_mps: float, limits: SteeringLimits = DEFAULT_LIMITS) -> float:
    """Rate limit: the largest ``|d delta_C / dt|`` allowed at this speed [rad/s].

    >>> round(math.degrees(max_rate_rad_s(25.0)), 2)
    2.45
    """
    rate = limits.max_lateral_jerk_mps3 * _inverse_gain(speed_mps, limits)
    return max(0.0, min(rate, limits.actuator_max_rate_rad_s))


def _check_step(previous_rad: float, dt_s: float) -> None:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise LimitsError(f"expected dt_s > 0 and finite, but got {dt_s!r}")
    if not math.isfinite(previous_rad):
        raise LimitsError(f"expected a finite previous output, but got {previous_rad!r}")


def clamp(
    command_rad: float,
    previous_rad: float,
    speed_mps: float,
    dt_s: float,
    limits: SteeringLimits = DEFAULT_LIMITS,
) -> Limited:
    """Limit one command against the authority and the rate limit at this speed.

    Parameters
    ----------
    command_rad
        What the law asks for. NaN is treated as a request for zero (the limiter stays safe on
        a broken input) and reported as limited; +-inf saturate.
    previous_rad
        The output of the previous cycle (what the actuator was last told).
    speed_mps
        Vehicle speed; non-finite values get the strictest limits.
    dt_s
        Time since the previous output [s], > 0.

    Returns
    -------
    Limited
        The output, with ``|out - previous| <= max_rate * dt_s`` always, and
        ``|out| <= max_angle`` whenever that is reachable within one step (otherwise ``out``
        is one full step closer to the authority); and whether it differs from the command.

    Raises
    ------
    LimitsError
        If ``dt_s`` is not positive and finite, or ``previous_rad`` is not finite.

    >>> clamp(0.1, 0.0, 25.0, 0.01).limited
    True
    >>> clamp(0.0, 0.0, 25.0, 0.01)
    Limited(command_rad=0.0, limited=False)
    """
    _check_step(previous_rad, dt_s)
    inverse_gain = _inverse_gain(speed_mps, limits)
    authority = max(
        0.0, min(limits.max_lateral_accel_mps2 * inverse_gain, limits.actuator_max_angle_rad)
    )
    step = dt_s * max(
        0.0, min(limits.max_lateral_jerk_mps3 * inverse_gain, limits.actuator_max_rate_rad_s)
    )
    target = 0.0 if math.isnan(command_rad) else command_rad
    # authority first, then the rate: the rate is never broken, the authority is approached
    target = min(max(target, -authority), authority)
    out = min(max(target, previous_rad - step), previous_rad + step)
    return Limited(out, out != command_rad)


def ramp_to_zero(
    previous_rad: float,
    speed_mps: float,
    dt_s: float,
    limits: SteeringLimits = DEFAULT_LIMITS,
) -> float:
    """One step of the fade-out toward zero at the rate limit (ISO 11270 5.4: "faded out
    smoothly"). Zero once reached.

    >>> ramp_to_zero(0.0, 25.0, 0.01)
    0.0
    """
    return clamp(0.0, previous_rad, speed_mps, dt_s, limits).command_rad


class BatchLimiter:
    """:func:`clamp` for ``n`` vehicles at once, with its scratch buffers allocated once.

    >>> lim = BatchLimiter(2)
    >>> out, limited = lim.clamp(np.array([0.0, 1.0]), np.zeros(2), np.full(2, 25.0), 0.01)
    >>> limited.tolist()
    [False, True]
    """

    __slots__ = ("_authority", "_limited", "_out", "_step", "_target", "limits", "n")

    def __init__(self, n: int, limits: SteeringLimits = DEFAULT_LIMITS) -> None:
        if n < 1:
            raise LimitsError(f"expected n >= 1 vehicles, but got {n}")
        self.n = n
        self.limits = limits
        self._authority = np.empty(n)
        self._step = np.empty(n)
        self._target = np.empty(n)
        self._out = np.empty(n)
        self._limited = np.empty(n, dtype=np.bool_)

    def _inverse_gain_into(self, speed_mps: FloatArray, out: FloatArray) -> FloatArray:
        lim = self.limits
        np.abs(speed_mps, out=out)
        # fmin returns the bound for NaN: NaN and +-inf -> the strictest speed, as in the scalar
        np.fmin(out, lim.max_speed_mps, out=out)
        np.maximum(out, lim.min_speed_mps, out=out)
        np.multiply(out, out, out=out)
        np.divide(lim.wheelbase_m, out, out=out)
        out += lim.understeer_gradient_rad_s2_per_m
        return out

    def max_angle_rad(self, speed_mps: FloatArray) -> FloatArray:
        """Authority per vehicle [rad] (a view of an internal buffer: copy it to keep it)."""
        lim = self.limits
        a = self._inverse_gain_into(np.asarray(speed_mps, dtype=np.float64), self._authority)
        a *= lim.max_lateral_accel_mps2
        np.minimum(a, lim.actuator_max_angle_rad, out=a)
        np.maximum(a, 0.0, out=a)
        return a

    def max_rate_rad_s(self, speed_mps: FloatArray) -> FloatArray:
        """Rate limit per vehicle [rad/s] (a view of an internal buffer)."""
        lim = self.limits
        r = self._inverse_gain_into(np.asarray(speed_mps, dtype=np.float64), self._step)
        r *= lim.max_lateral_jerk_mps3
        np.minimum(r, lim.actuator_max_rate_rad_s, out=r)
        np.maximum(r, 0.0, out=r)
        return r

    def clamp(
        self,
        command_rad: FloatArray,
        previous_rad: FloatArray,
        speed_mps: FloatArray,
        dt_s: float,
        out: FloatArray | None = None,
    ) -> tuple[FloatArray, BoolArray]:
        """:func:`clamp` element by element.

        Returns ``(out, limited)``; ``out`` is the caller's array if given (it may be
        ``previous_rad`` itself), else an internal buffer, and ``limited`` is always an internal
        buffer, overwritten by the next call.
        """
        previous = np.asarray(previous_rad, dtype=np.float64)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise LimitsError(f"expected dt_s > 0 and finite, but got {dt_s!r}")
        if not np.isfinite(previous).all():
            raise LimitsError("expected finite previous outputs, but some are not")
        speed = np.asarray(speed_mps, dtype=np.float64)
        authority = self.max_angle_rad(speed)
        step = self.max_rate_rad_s(speed)
        step *= dt_s
        target = self._target
        np.copyto(target, command_rad)
        np.copyto(target, 0.0, where=np.isnan(target))
        np.minimum(target, authority, out=target)
        np.negative(authority, out=authority)
        np.maximum(target, authority, out=target)
        result = self._out if out is None else out
        # the bounds are previous - step and previous + step; reuse the authority buffer
        np.subtract(previous, step, out=authority)
        np.maximum(target, authority, out=target)
        np.add(previous, step, out=authority)
        np.minimum(target, authority, out=result)
        np.not_equal(result, command_rad, out=self._limited)
        return result, self._limited


class WindowedLimiter:
    """The jerk budget as ISO 11270 and UN R79 measure it: a moving average over 0.5 s.

    :func:`clamp` reads the jerk limit as a bound on every cycle's rate, the strict reading.
    The standards bound the *0.5 s moving average* of the jerk, i.e. the change of lateral
    acceleration over any half second: ``|a_y(t) - a_y(t - 0.5 s)| <= j_max * 0.5 s``. This
    limiter enforces that (with a_y from the same steady-state relation), the authority, and
    per cycle only the actuator's slew rate, so a correction may start as fast as the actuator
    allows as long as it stays within the half-second budget. It keeps the last 0.5 s of
    outputs (as lateral acceleration), so it is an object, not a pure function.

    The window bound is met whenever it is reachable within the actuator's rate; if the speed
    changes so fast that it is not, the rate wins (as in :func:`clamp`).

    >>> lim = WindowedLimiter()
    >>> round(math.degrees(lim.clamp(1.0, 0.0, 25.0).command_rad), 2)  # one step: the actuator
    0.4
    """

    __slots__ = ("_history", "_index", "dt_s", "limits")

    def __init__(
        self,
        limits: SteeringLimits = DEFAULT_LIMITS,
        dt_s: float = GATEWAY_PERIOD_S,
        window_s: float = ISO_JERK_WINDOW_S,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise LimitsError(f"expected dt_s > 0 and finite, but got {dt_s!r}")
        cycles = round(window_s / dt_s)
        if cycles < 1 or abs(cycles * dt_s - window_s) > 1e-9 * window_s:
            raise LimitsError(
                f"expected a window of a whole number of cycles of {dt_s} s, but got {window_s}"
            )
        self.limits = limits
        self.dt_s = dt_s
        self._history = [0.0] * cycles  #: lateral acceleration of the last outputs [m/s^2]
        self._index = 0  #: the oldest entry: the output one window ago

    @property
    def window_s(self) -> float:
        return len(self._history) * self.dt_s

    def reset(self) -> None:
        """Forget the history (a car at rest with no correction)."""
        self._history = [0.0] * len(self._history)
        self._index = 0

    def clamp(self, command_rad: float, previous_rad: float, speed_mps: float) -> Limited:
        """Limit one command; ``previous_rad`` is the output of the previous call."""
        _check_step(previous_rad, self.dt_s)
        lim = self.limits
        inverse_gain = _inverse_gain(speed_mps, lim)
        authority = max(
            0.0, min(lim.max_lateral_accel_mps2 * inverse_gain, lim.actuator_max_angle_rad)
        )
        step = lim.actuator_max_rate_rad_s * self.dt_s
        target = 0.0 if math.isnan(command_rad) else command_rad
        target = min(max(target, -authority), authority)
        if inverse_gain > 0.0:
            # the half-second budget around the lateral acceleration of one window ago
            budget = lim.max_lateral_jerk_mps3 * self.window_s
            oldest = self._history[self._index]
            low = (oldest - budget) * inverse_gain
            high = (oldest + budget) * inverse_gain
            target = min(max(target, low), high)
        out = min(max(target, previous_rad - step), previous_rad + step)
        self._history[self._index] = out / inverse_gain if inverse_gain > 0.0 else 0.0
        self._index = (self._index + 1) % len(self._history)
        return Limited(out, out != command_rad)
