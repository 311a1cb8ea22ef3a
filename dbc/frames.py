"""The frames of the wire contract as SI-unit dataclasses, and their enums.

Pure data: no encoding here (that is :mod:`dbc.codec`), so any module can name a frame
without pulling in cantools.

Each frame is a frozen dataclass with its ``__init__`` written out (``init=False``): the
dataclass's generated one is interpreted Python even in the compiled build, ~0.3-0.5 us a
frame, where mypyc turns this one's ``object.__setattr__`` calls into slot stores (~25 ns).
``tests/test_value_classes.py`` checks every written-out ``__init__`` against its fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import Final, TypeAlias


class ActuatorState(IntEnum):
    """``EPS_State`` (VAL_ table in the DBC)."""

    IDLE = 0
    ACTIVE = 1
    TIMEOUT_ZERO = 2  # command timed out: correction ramped to zero
    FAULT = 3


class GatewayMode(IntEnum):
    """``GWS_Mode`` (3 bits, VAL_ table in the DBC); :mod:`gateway.modes` has the transitions."""

    OFF = 0  #: switched off by the driver or the ignition
    STANDBY = 1  #: available, arming: no correction
    ACTIVE = 2  #: the law's limited correction goes out
    DEGRADED = 3  #: was ACTIVE, an input lost or implausible: fading out, may recover
    FAULT = 4  #: internal fault: faded out, latched until switched off
    INIT = 5  #: started, waiting for every input to become VALID
    PASSIVE = 6  #: outside the certified conditions (speed): no correction


class ModeReason(IntEnum):
    """``GWS_ModeReason`` (4 bits, VAL_ table in the DBC): why the gateway is in its mode."""

    NONE = 0  #: ACTIVE, everything in order
    DISABLED = 1
    STARTING = 2  #: the cycle that enters INIT (then INIT names the input it still waits for)
    ARMING = 3  #: STANDBY: counting consecutive valid cycles, or waiting for the fade
    CAMERA_MISSING = 4
    CAMERA_IMPLAUSIBLE = 5
    SPEED_MISSING = 6
    SPEED_IMPLAUSIBLE = 7
    STEERING_MISSING = 8
    STEERING_IMPLAUSIBLE = 9
    ACTUATOR_MISSING = 10
    ACTUATOR_IMPLAUSIBLE = 11
    SPEED_NOT_CERTIFIED = 12  #: outside 15..35 m/s
    INIT_TIMEOUT = 13  #: an input never became VALID after start
    LAW_NOT_FINITE = 14  #: the law asked for NaN or infinity
    INTERNAL_FAULT = 15  #: reported by the node (overrun burst, bad bank, ...)


class Faults(IntFlag):
    """Gateway fault bits; each is one 1-bit ``GWS_Flt*`` signal in GatewayStatus."""

    NONE = 0
    CAMERA_TIMEOUT = 1 << 0
    STEERING_TIMEOUT = 1 << 1
    SPEED_TIMEOUT = 1 << 2
    ACTUATOR_TIMEOUT = 1 << 3
    E2E_ERROR = 1 << 4
    OVERRUN = 1 << 5
    IMPLAUSIBLE = 1 << 6  #: an input frame failed a plausibility check (gateway.plausibility)
    SPEED_NOT_CERTIFIED = 1 << 7  #: the speed is outside the range the controller is certified for


@dataclass(frozen=True, slots=True, init=False)
class SteeringAngle:
    """Driver's front-wheel angle (SAS, 10 ms)."""

    delta_driver_rad: float
    valid: bool = True

    def __init__(self, delta_driver_rad: float, valid: bool = True) -> None:
        object.__setattr__(self, "delta_driver_rad", delta_driver_rad)
        object.__setattr__(self, "valid", valid)


@dataclass(frozen=True, slots=True, init=False)
class CameraLane:
    """Lane offset y_la at the look-ahead distance (camera, 40 ms)."""

    y_la_m: float
    look_ahead_m: float
    quality: int = 3  # 0 none .. 3 high
    valid: bool = True
    #: exposure to transmission [s] (the camera's latency; 1 ms resolution, at most 0.255 s)
    age_s: float = 0.0

    def __init__(
        self,
        y_la_m: float,
        look_ahead_m: float,
        quality: int = 3,
        valid: bool = True,
        age_s: float = 0.0,
    ) -> None:
        object.__setattr__(self, "y_la_m", y_la_m)
        object.__setattr__(self, "look_ahead_m", look_ahead_m)
        object.__setattr__(self, "quality", quality)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "age_s", age_s)


@dataclass(frozen=True, slots=True, init=False)
class VehicleSpeed:
    """Vehicle longitudinal speed (VCU, 20 ms)."""

    speed_mps: float
    valid: bool = True

    def __init__(self, speed_mps: float, valid: bool = True) -> None:
        object.__setattr__(self, "speed_mps", speed_mps)
        object.__setattr__(self, "valid", valid)


@dataclass(frozen=True, slots=True, init=False)
class ActuatorStatus:
    """Correction angle the steering actuator applies, and its state (10 ms)."""

    delta_applied_rad: float
    state: ActuatorState
    saturated: bool = False
    rate_limited: bool = False

    def __init__(
        self,
        delta_applied_rad: float,
        state: ActuatorState,
        saturated: bool = False,
        rate_limited: bool = False,
    ) -> None:
        object.__setattr__(self, "delta_applied_rad", delta_applied_rad)
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "saturated", saturated)
        object.__setattr__(self, "rate_limited", rate_limited)


@dataclass(frozen=True, slots=True, init=False)
class GatewayCorrection:
    """Correction angle command from the gateway (10 ms)."""

    delta_correction_rad: float
    active: bool
    #: lock step: the SimSync cycle (mod 256) this answers, so a late answer is never taken
    #: for the next cycle's. Protocol bookkeeping, not part of the command: not compared.
    sync_cycle: int = field(default=0, compare=False)

    def __init__(self, delta_correction_rad: float, active: bool, sync_cycle: int = 0) -> None:
        object.__setattr__(self, "delta_correction_rad", delta_correction_rad)
        object.__setattr__(self, "active", active)
        object.__setattr__(self, "sync_cycle", sync_cycle)


#: what an authentic correction with ``GWC_Active = 0`` asks of the actuator: no correction, to
#: be reached at the actuator's own rate (the gateway releases the wheel; not a timeout)
RELEASE_RAD: Final = 0.0


@dataclass(frozen=True, slots=True, init=False)
class GatewayStatus:
    """Gateway mode, faults and the DDE estimate y_la_d_hat (100 ms)."""

    mode: GatewayMode
    faults: Faults
    overrun_count: int
    y_la_desired_est_m: float
    reason: ModeReason = ModeReason.NONE

    def __init__(
        self,
        mode: GatewayMode,
        faults: Faults,
        overrun_count: int,
        y_la_desired_est_m: float,
        reason: ModeReason = ModeReason.NONE,
    ) -> None:
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "faults", faults)
        object.__setattr__(self, "overrun_count", overrun_count)
        object.__setattr__(self, "y_la_desired_est_m", y_la_desired_est_m)
        object.__setattr__(self, "reason", reason)


@dataclass(frozen=True, slots=True, init=False)
class SimSync:
    """Lock-step cycle marker from the simulator (one per gateway period)."""

    cycle: int

    def __init__(self, cycle: int) -> None:
        object.__setattr__(self, "cycle", cycle)


@dataclass(frozen=True, slots=True, init=False)
class SimTruth:
    """Ground truth from the simulator (every period), for test benches and summaries only.

    No node may use it for control: a real car has no such frame.
    """

    y_cg_m: float  #: true lateral offset of the centre of gravity
    y_la_desired_true_m: float  #: the shadow plant's y_la: the driver's true desired path

    def __init__(self, y_cg_m: float, y_la_desired_true_m: float) -> None:
        object.__setattr__(self, "y_cg_m", y_cg_m)
        object.__setattr__(self, "y_la_desired_true_m", y_la_desired_true_m)


Frame: TypeAlias = (
    SteeringAngle
    | CameraLane
    | VehicleSpeed
    | ActuatorStatus
    | GatewayCorrection
    | GatewayStatus
    | SimSync
    | SimTruth
)
