"""Plausibility of the decoded inputs: is a frame that passed E2E physically believable?

E2E (:mod:`dbc.e2e`, :mod:`dbc.e2e_state`) says a frame arrived intact and in order; it says
nothing about its *value*. These pure checks do, one function per input frame
(:mod:`dbc.frames`), each returning the :class:`Failures` it found (``Failures.NONE`` when the
frame may be used):

* the sender's own validity flag (``valid``; a camera quality of NONE; an actuator in FAULT);
* NaN / infinite values, and values outside a physical range (:class:`PlausibilityConfig`);
* the speed outside the range the controller is certified for (Table 1's ``u``, 15..35 m/s).
  That frame is still a true speed (the limits and the fade need it), so
  :attr:`Failures.SPEED_NOT_CERTIFIED` is reported apart: :meth:`Failures.usable` ignores it,
  :meth:`Failures.certified` does not;
* a camera quality below what the DDE needs (MEDIUM by default): the DDE of eq. (15) takes y_la
  as the truth, so a poor lane estimate becomes a wrong estimate of the driver's path;
* a camera whose ``CAM_LookAheadDist`` is not the look-ahead ``x_la`` the reduced model and the
  controller were designed for (eqs. 8, 20, 21: ``x_la`` sits in ``f1``): the law would
  mis-model that camera;
* a jump of ``y_la`` between two camera frames that the car cannot make (below);
* a frozen camera: a ``y_la`` that repeats bit for bit while the steering says it must have
  moved (:mod:`gateway.stuck_camera`, the one check here with state: the node owns it).

**Bound on the y_la jump.** From eqs. (3)-(4), the look-ahead offset moves at
``dy_la/dt = v + u sin(psi_VR) + x_la r`` (lateral velocity, heading relative to the road, yaw
rate seen at the look-ahead point; the road's own curvature moves psi_VR, not y_la directly).
Each term has a physical bound: ``|psi_VR| <= psi_max`` (15 deg: far beyond any lane-keeping
manoeuvre on a highway, where a heading error of a few degrees already leaves the lane within
seconds), ``|r| <= mu g / u`` (the friction limit of a steady turn, ``mu = 1``) and
``|v| <= beta_max u`` (side slip, 5 deg). So::

    |y_la(t2) - y_la(t1)| <= (u sin psi_max + beta_max u + x_la mu g / u) (t2 - t1) + margin

with ``margin = 0.05 m`` for the camera's resolution and noise. At 40 ms between frames that
is 1.43 m at 15 m/s, 1.10 m at 25 m/s and 1.04 m at 35 m/s; a lane-marking mix-up (a jump of
a lane width, 3.5 m) or a corrupted value fails it. ``u`` is floored at 5 m/s so the bound
stays finite.

Pure functions of frames and numbers: no clock, no state. The node keeps the previous camera
frame and the time between the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Final

from dbc.frames import ActuatorState, ActuatorStatus, CameraLane, SteeringAngle, VehicleSpeed
from rda_base.units import RAD_PER_DEG
from vehicle_model.params import NOMINAL, TABLE1_RANGES, VehicleParams

__all__ = [
    "CERTIFIED_SPEED_MPS",
    "DEFAULT_PLAUSIBILITY",
    "Failures",
    "InputStatus",
    "PlausibilityConfig",
    "PlausibilityError",
    "check_actuator",
    "check_camera",
    "check_speed",
    "check_steering",
    "input_status",
    "max_y_la_jump_m",
    "plausible",
    "speed_certified",
]

#: the speeds the controller is designed and certified for: Table 1's u range [m/s]
CERTIFIED_SPEED_MPS: Final[tuple[float, float]] = TABLE1_RANGES["u"]
GRAVITY_MPS2: Final = 9.81


class PlausibilityError(ValueError):
    """A plausibility configuration or call that makes no sense (a programming error)."""


class Failures(IntFlag):
    """What a frame failed; a 1-bit signal each if they go into GatewayStatus."""

    NONE = 0
    SENDER_INVALID = 1 << 0  #: the sender flags its own data invalid (or FAULT)
    NOT_FINITE = 1 << 1  #: NaN or infinite value
    OUT_OF_RANGE = 1 << 2  #: outside the physical range
    JUMP = 1 << 3  #: y_la moved farther than the car can between two camera frames
    QUALITY_LOW = 1 << 4  #: camera quality below what the DDE needs
    LOOK_AHEAD_MISMATCH = 1 << 5  #: camera look-ahead is not the designed x_la
    SPEED_NOT_CERTIFIED = 1 << 6  #: a true speed, outside the certified range
    FROZEN = 1 << 7  #: y_la repeats while the steering says it moved (gateway.stuck_camera)

    def usable(self) -> bool:
        """The value may be used (a speed outside the certified range is still a speed)."""
        return plausible(self)

    def certified(self) -> bool:
        """The value may be used *and* is inside the controller's certified conditions."""
        return self == Failures.NONE


_UNUSABLE: Final = ~int(Failures.SPEED_NOT_CERTIFIED)


def plausible(failures: int) -> bool:
    """:meth:`Failures.usable` on the plain int: IntFlag's ``&``, ``~`` and even its methods
    are Python calls, ~0.1-1 us each, and the gateway asks this of every frame."""
    return not int(failures) & _UNUSABLE  # int(): a Failures' own & is one of those calls


class InputStatus(IntEnum):
    """One input's summary for the mode machine (:mod:`gateway.modes`)."""

    VALID = 0  #: E2E state machine VALID, fresh, plausible
    MISSING = 1  #: no trustworthy data: E2E state machine not VALID, or timed out
    IMPLAUSIBLE = 2  #: data arrives intact but fails a plausibility check


def input_status(e2e_valid: bool, fresh: bool, failures: Failures) -> InputStatus:
    """Combine the E2E state, the timeout and the plausibility of one input.

    >>> input_status(True, True, Failures.SPEED_NOT_CERTIFIED).name
    'VALID'
    >>> input_status(True, True, Failures.JUMP).name
    'IMPLAUSIBLE'
    """
    if not (e2e_valid and fresh):
        return InputStatus.MISSING
    return InputStatus.VALID if plausible(failures) else InputStatus.IMPLAUSIBLE


@dataclass(frozen=True, slots=True)
class PlausibilityConfig:
    """Ranges and bounds of the checks (SI units, front-wheel angles)."""

    max_driver_angle_rad: float = 35.0 * RAD_PER_DEG  #: front-wheel lock, about 35 deg
    max_speed_mps: float = 70.0  #: beyond any car this models (VCU_Speed's DBC range is 100)
    certified_speed_mps: tuple[float, float] = CERTIFIED_SPEED_MPS
    max_abs_y_la_m: float = 30.0  #: farther than any lane a camera still tracks at 45 m
    min_camera_quality: int = 2  #: CAM_Quality MEDIUM
    design_look_ahead_m: float = NOMINAL.x_la  #: x_la the controller was designed for
    look_ahead_tolerance_m: float = 0.5  #: five steps of CAM_LookAheadDist's 0.1 m
    max_heading_rad: float = 15.0 * RAD_PER_DEG  #: psi_max of the jump bound
    max_side_slip_rad: float = 5.0 * RAD_PER_DEG  #: beta_max of the jump bound
    friction_coefficient: float = 1.0  #: mu of the jump bound (dry asphalt)
    y_la_margin_m: float = 0.05  #: resolution and noise of the camera
    min_jump_speed_mps: float = 5.0  #: floor of u in the jump bound
    actuator_angle_tolerance_rad: float = 5.0 * RAD_PER_DEG * 1.02  #: authority + 2 %
    calibration: VehicleParams = NOMINAL  #: the ECU's nominal car, for the frozen check's G_hat
    frozen_min_frames: int = 4  #: identical camera frames before the frozen check may fire
    frozen_excitation_m: float = 0.10  #: G_hat's y_la change they cannot have missed [m]
    camera_noise_floor_m: float = 0.0  #: the camera's specified noise; > 0: repeats alone

    def __post_init__(self) -> None:
        lo, hi = self.certified_speed_mps
        if not 0.0 <= lo < hi <= self.max_speed_mps:
            raise PlausibilityError(
                f"expected 0 <= certified speeds {lo}..{hi} <= max_speed_mps "
                f"{self.max_speed_mps}, but they are not"
            )
        if self.frozen_min_frames < 2:
            raise PlausibilityError(
                f"expected frozen_min_frames >= 2, but got {self.frozen_min_frames}"
            )
        if not (math.isfinite(self.camera_noise_floor_m) and self.camera_noise_floor_m >= 0.0):
            raise PlausibilityError(
                f"expected camera_noise_floor_m >= 0, but got {self.camera_noise_floor_m!r}"
            )
        if not 0 <= self.min_camera_quality <= 3:
            raise PlausibilityError(
                f"expected min_camera_quality in [0, 3], but got {self.min_camera_quality}"
            )
        for name in (
            "max_driver_angle_rad",
            "max_abs_y_la_m",
            "design_look_ahead_m",
            "look_ahead_tolerance_m",
            "min_jump_speed_mps",
            "actuator_angle_tolerance_rad",
            "frozen_excitation_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise PlausibilityError(f"expected {name} > 0 and finite, but got {value!r}")


DEFAULT_PLAUSIBILITY: Final = PlausibilityConfig()


def speed_certified(speed_mps: float, config: PlausibilityConfig = DEFAULT_PLAUSIBILITY) -> bool:
    """Inside the controller's certified speed range (False for NaN).

    >>> speed_certified(25.0), speed_certified(36.0), speed_certified(math.nan)
    (True, False, False)
    """
    lo, hi = config.certified_speed_mps
    return lo <= speed_mps <= hi


def check_steering(
    frame: SteeringAngle, config: PlausibilityConfig = DEFAULT_PLAUSIBILITY
) -> Failures:
    """The driver's front-wheel angle: flagged valid, finite, within the steering lock."""
    failures = Failures.NONE if frame.valid else Failures.SENDER_INVALID
    angle = frame.delta_driver_rad
    if not math.isfinite(angle):
        return failures | Failures.NOT_FINITE
    if abs(angle) > config.max_driver_angle_rad:
        failures |= Failures.OUT_OF_RANGE
    return failures


def check_speed(frame: VehicleSpeed, config: PlausibilityConfig = DEFAULT_PLAUSIBILITY) -> Failures:
    """The vehicle speed: flagged valid, finite, physical, and inside the certified range."""
    failures = Failures.NONE if frame.valid else Failures.SENDER_INVALID
    speed = frame.speed_mps
    if not math.isfinite(speed):
        return failures | Failures.NOT_FINITE
    if not 0.0 <= speed <= config.max_speed_mps:
        return failures | Failures.OUT_OF_RANGE
    if not speed_certified(speed, config):
        failures |= Failures.SPEED_NOT_CERTIFIED
    return failures


def max_y_la_jump_m(
    speed_mps: float, dt_s: float, config: PlausibilityConfig = DEFAULT_PLAUSIBILITY
) -> float:
    """The farthest y_la can move in ``dt_s`` at this speed (module docstring) [m].

    A non-finite speed takes the bound at ``max_speed_mps``.

    >>> round(max_y_la_jump_m(25.0, 0.04), 2)
    1.1
    """
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise PlausibilityError(f"expected dt_s >= 0 and finite, but got {dt_s!r}")
    u = speed_mps if math.isfinite(speed_mps) else config.max_speed_mps
    u = min(max(abs(u), config.min_jump_speed_mps), config.max_speed_mps)
    rate = (
        u * math.sin(config.max_heading_rad)
        + u * math.tan(config.max_side_slip_rad)
        + config.design_look_ahead_m * config.friction_coefficient * GRAVITY_MPS2 / u
    )
    return rate * dt_s + config.y_la_margin_m


def check_camera(
    frame: CameraLane,
    previous: CameraLane | None = None,
    dt_s: float = 0.0,
    speed_mps: float = math.nan,
    config: PlausibilityConfig = DEFAULT_PLAUSIBILITY,
) -> Failures:
    """The lane measurement, against its own range and, if given, the previous good frame.

    Parameters
    ----------
    frame
        This camera frame.
    previous
        The last camera frame that was used, or None (then no jump check).
    dt_s
        Time between ``previous`` and ``frame`` [s].
    speed_mps
        Vehicle speed for the jump bound. NaN (unknown) skips the jump check: the bound moves
        with speed both ways (the heading term grows with u, the yaw term shrinks), so there is
        no safe guess, and an unknown speed takes the gateway out of ACTIVE anyway.
    """
    failures = Failures.NONE if frame.valid and frame.quality > 0 else Failures.SENDER_INVALID
    if frame.quality < config.min_camera_quality:
        failures |= Failures.QUALITY_LOW
    y_la, look_ahead = frame.y_la_m, frame.look_ahead_m
    if not (math.isfinite(y_la) and math.isfinite(look_ahead)):
        return failures | Failures.NOT_FINITE
    if abs(y_la) > config.max_abs_y_la_m:
        failures |= Failures.OUT_OF_RANGE
    if abs(look_ahead - config.design_look_ahead_m) > config.look_ahead_tolerance_m:
        failures |= Failures.LOOK_AHEAD_MISMATCH
    if (
        previous is not None
        and math.isfinite(previous.y_la_m)
        and math.isfinite(speed_mps)
        and abs(y_la - previous.y_la_m) > max_y_la_jump_m(speed_mps, dt_s, config)
    ):
        failures |= Failures.JUMP
    return failures


def check_actuator(
    frame: ActuatorStatus, config: PlausibilityConfig = DEFAULT_PLAUSIBILITY
) -> Failures:
    """The actuator's feedback: not in FAULT, finite, within its own authority."""
    failures = Failures.SENDER_INVALID if frame.state is ActuatorState.FAULT else Failures.NONE
    angle = frame.delta_applied_rad
    if not math.isfinite(angle):
        return failures | Failures.NOT_FINITE
    if abs(angle) > config.actuator_angle_tolerance_rad:
        failures |= Failures.OUT_OF_RANGE
    return failures
