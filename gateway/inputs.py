"""CAN in -> state: what the gateway knows about each of its inputs (openpilot's ``carstate``).

One :class:`GatewayInputs` latches, per input message, the latest *valid* value and the time it
was received, in the node's time base (simulation time in lock-step mode, monotonic time in
real time). Every reception goes through that message's :class:`dbc.e2e.E2EReceiver` first:

* a frame that fails its E2E check (bad CRC, wrong DLC, a repeated counter, a counter jump) is
  **not** latched, only counted (per message, per :class:`dbc.e2e.E2EStatus`);
* a frame that passes E2E but whose sender flags its data invalid (``valid=False``, a camera
  quality of NONE, an actuator in FAULT) makes that input unusable at once, until the next good
  frame; the last good value stays latched, for diagnostics;
* a frame that passes E2E but fails a plausibility check of :mod:`gateway.plausibility` (a
  value out of its physical range, a y_la jump the car cannot make, a camera quality below
  what the DDE needs, a camera look-ahead other than the designed ``x_la``) is not latched
  either, and makes the input unusable until a plausible frame comes; GatewayStatus shows it
  (``GWS_FltImplausible``). A speed outside the certified 15..35 m/s is latched and usable (it
  is a true speed: the limits and the fade need it); the mode machine goes PASSIVE on it, and
  GatewayStatus shows ``GWS_FltSpeedNotCertified``.

Every reception's E2E status also feeds that message's AUTOSAR E2E state machine
(:class:`dbc.e2e_state.E2EStateMachine`), once per reception, and :meth:`GatewayInputs.tick`
adds a NONEWDATA for each of its cycles in which nothing came (a frame half a cycle late).
:meth:`GatewayInputs.statuses` sums each input up for the mode machine (:mod:`gateway.modes`):
VALID (state machine VALID, plausible, fresh), IMPLAUSIBLE, or MISSING.

Missing or bad data is *state*, never an exception: :meth:`GatewayInputs.statuses`,
:meth:`GatewayInputs.fresh` and :meth:`GatewayInputs.faults` say what is usable now. An input
is fresh while the age of its latched value is at most ``timeout_cycles`` of its DBC cycle
times (:data:`TIMEOUT_CYCLES` = 3 by default: 30 ms for SteeringAngle, VehicleSpeed 60 ms,
CameraLane 120 ms, ActuatorStatus 30 ms). Three cycles tolerate two lost or late frames in a
row (a common choice for AUTOSAR timeout monitoring) while a dead sensor is still noticed
within a few gateway periods. In lock-step mode every fresh frame has age 0 (CameraLane up to
30 ms, VehicleSpeed 10 ms).

Pure logic: no bus, no clock. The node passes the time in (:meth:`GatewayInputs.update`).
"""

from __future__ import annotations

import math
from typing import Final

from dbc.codec import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Codec,
    Decoded,
    Faults,
    Frame,
    GatewayStatus,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.e2e import E2EReceiver, E2EStatus
from dbc.e2e_state import DEFAULT_SM_CONFIG, E2EStateMachine, E2EStateMachineConfig, ProfileStatus
from gateway.plausibility import (
    DEFAULT_PLAUSIBILITY,
    Failures,
    InputStatus,
    PlausibilityConfig,
    check_actuator,
    check_camera,
    check_speed,
    check_steering,
    plausible,
)
from gateway.stuck_camera import StuckCameraCheck

__all__ = ["INPUT_TYPES", "TIMEOUT_CYCLES", "GatewayInputs", "InputState"]

#: the frames the control law needs, all required for it to run
INPUT_TYPES: Final[tuple[type[Frame], ...]] = (
    SteeringAngle,
    CameraLane,
    VehicleSpeed,
    ActuatorStatus,
)

#: an input is stale once its value is older than this many of its DBC cycle times
TIMEOUT_CYCLES: Final = 3.0

# Plain ints, not Faults members: IntFlag arithmetic costs microseconds per operation.
_TIMEOUT_FAULT: Final[dict[type[Frame], int]] = {
    SteeringAngle: int(Faults.STEERING_TIMEOUT),
    CameraLane: int(Faults.CAMERA_TIMEOUT),
    VehicleSpeed: int(Faults.SPEED_TIMEOUT),
    ActuatorStatus: int(Faults.ACTUATOR_TIMEOUT),
}
_E2E_ERROR: Final = int(Faults.E2E_ERROR)
_IMPLAUSIBLE: Final = int(Faults.IMPLAUSIBLE)
_SPEED_NOT_CERTIFIED: Final = int(Faults.SPEED_NOT_CERTIFIED)


def data_valid(frame: Frame) -> bool:
    """Whether the sender vouches for the data of an E2E-good frame."""
    if isinstance(frame, SteeringAngle | VehicleSpeed):
        return frame.valid
    if isinstance(frame, CameraLane):
        return frame.valid and frame.quality > 0
    if isinstance(frame, ActuatorStatus):
        return frame.state is not ActuatorState.FAULT
    return True


class InputState:
    """The latch of one input message."""

    __slots__ = (
        "counts",
        "cycle_s",
        "frame_type",
        "implausible",
        "invalid_data",
        "last_error_s",
        "last_failures",
        "plausible",
        "received_s",
        "receiver",
        "sm",
        "sm_due_s",
        "timeout_s",
        "usable",
        "value",
    )

    def __init__(
        self,
        frame_type: type[Frame],
        timeout_s: float,
        max_delta: int,
        cycle_s: float = math.inf,
        sm_config: E2EStateMachineConfig = DEFAULT_SM_CONFIG,
    ) -> None:
        self.frame_type = frame_type
        self.timeout_s = timeout_s
        self.cycle_s = cycle_s  #: the message's DBC cycle time: one E2E state machine check each
        self.receiver = E2EReceiver(max_delta)
        #: the AUTOSAR E2E state machine over this message's receptions (:mod:`dbc.e2e_state`)
        self.sm = E2EStateMachine(sm_config)
        #: when the next reception is due; a cycle that passes without one is NONEWDATA
        self.sm_due_s = math.inf
        self.counts: dict[E2EStatus, int] = dict.fromkeys(E2EStatus, 0)
        #: E2E-good frames whose sender flagged the data invalid
        self.invalid_data = 0
        #: E2E-good frames that failed a plausibility check (:mod:`gateway.plausibility`)
        self.implausible = 0
        #: what the last E2E-good frame failed (``Failures.NONE``: nothing)
        self.last_failures = Failures.NONE
        #: ``last_failures.usable()``, kept: asked of every input every cycle
        self.plausible = True
        self.value: Frame | None = None  #: the latest valid value
        self.received_s = -math.inf  #: when ``value`` was received
        self.usable = False  #: did the last E2E-good frame carry valid data?
        self.last_error_s = -math.inf  #: when the last E2E failure was received

    def reset(self) -> None:
        self.receiver.reset()
        self.sm.reset()
        self.sm_due_s = math.inf
        self.value = None
        self.received_s = -math.inf
        self.usable = False
        self.last_error_s = -math.inf
        self.last_failures = Failures.NONE
        self.plausible = True

    def age_s(self, now_s: float) -> float:
        """Age of the latched value (inf before the first one)."""
        return max(0.0, now_s - self.received_s) if self.value is not None else math.inf

    def fresh(self, now_s: float) -> bool:
        return self.usable and self.value is not None and now_s - self.received_s <= self.timeout_s

    def received(self, status: E2EStatus, t_s: float) -> None:
        """One reception's E2E status into the state machine; the next one is due a cycle on."""
        self.sm.check_e2e(status)
        self.sm_due_s = t_s + self.cycle_s

    def tick(self, now_s: float) -> None:
        """NONEWDATA for each of this message's cycles that ended without a reception.

        A cycle counts as missed once its frame is half a cycle late (jitter is not a loss).
        """
        late_s = now_s - self.sm_due_s - 0.5 * self.cycle_s
        if not late_s > 0.0:  # also before the first reception (due is inf)
            return
        missed = math.floor(late_s / self.cycle_s) + 1
        # beyond a window's worth, more NONEWDATA change nothing: a jump in time costs O(1)
        for _ in range(min(missed, self.sm.window_capacity)):
            self.sm.check(ProfileStatus.NONEWDATA)
        self.sm_due_s += missed * self.cycle_s

    def status(self, now_s: float) -> InputStatus:
        """The summary for the mode machine (:mod:`gateway.modes`): the E2E state machine
        VALID, the last frame plausible and the value fresh. An implausible frame makes the input
        IMPLAUSIBLE until a plausible one comes; anything else unusable is MISSING."""
        if not self.sm.valid:
            return InputStatus.MISSING
        if not self.plausible:
            return InputStatus.IMPLAUSIBLE
        return InputStatus.VALID if self.fresh(now_s) else InputStatus.MISSING


class GatewayInputs:
    """The gateway's input latches: SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus.

    Parameters
    ----------
    codec
        Where the cycle times come from (``GenMsgCycleTime`` of the DBC).
    timeout_cycles
        Staleness limit, in cycle times of each message (see the module docstring).
    max_delta
        The E2E receivers' MaxDeltaCounter: 1 rejects any counter jump.
    e2e_fault_hold_s
        How long one E2E failure keeps :attr:`dbc.codec.Faults.E2E_ERROR` set in
        :meth:`faults`; by default GatewayStatus's cycle time, so each failure shows in at least
        one status frame when statuses go out on time.
    """

    def __init__(
        self,
        codec: Codec,
        timeout_cycles: float = TIMEOUT_CYCLES,
        max_delta: int = 1,
        e2e_fault_hold_s: float | None = None,
        plausibility: PlausibilityConfig = DEFAULT_PLAUSIBILITY,
    ) -> None:
        if not (math.isfinite(timeout_cycles) and timeout_cycles > 0):
            raise ValueError(f"expected timeout_cycles > 0, but got {timeout_cycles!r}")
        self.timeout_cycles = timeout_cycles
        self.plausibility = plausibility
        self.e2e_fault_hold_s = (
            codec.cycle_time_s(GatewayStatus) if e2e_fault_hold_s is None else e2e_fault_hold_s
        )
        self.states: dict[type[Frame], InputState] = {
            t: InputState(
                t, timeout_cycles * codec.cycle_time_s(t), max_delta, codec.cycle_time_s(t)
            )
            for t in INPUT_TYPES
        }
        self._steering = self.states[SteeringAngle]
        self._camera = self.states[CameraLane]
        self._speed = self.states[VehicleSpeed]
        self._actuator = self.states[ActuatorStatus]
        #: the frozen-camera check (:mod:`gateway.stuck_camera`): fed the total steering angle
        #: every :meth:`tick`, asked about every camera frame that passes the other checks
        self.stuck_camera = StuckCameraCheck(
            plausibility.calibration,
            codec.scale(CameraLane, "CAM_LaneOffsetLA"),
            plausibility.frozen_min_frames,
            plausibility.frozen_excitation_m,
            plausibility.camera_noise_floor_m,
        )
        #: E2E failures of all inputs since construction (never reset)
        self.e2e_errors = 0

    # --------------------------------------------------------------------- CAN in
    def update(self, decoded: Decoded, t_s: float) -> E2EStatus | None:
        """Check and latch one received frame; None if it is not one of the inputs.

        Never raises on bus data.
        """
        state = self.states.get(decoded.frame_type)
        if state is None:
            return None
        status = state.receiver.check(decoded)
        frame = decoded.frame
        if status is E2EStatus.OK and frame is None:  # CRC good, but an undefined enum code
            status = E2EStatus.LENGTH_ERROR  # AUTOSAR has no closer status: "cannot interpret"
        state.counts[status] += 1
        state.received(status, t_s)
        if status is not E2EStatus.OK or frame is None:
            state.last_error_s = t_s
            self.e2e_errors += 1
            return status
        if not data_valid(frame):
            state.invalid_data += 1
            state.usable = False
            return status
        failures = self._plausibility(frame, state, t_s)
        state.last_failures = failures
        state.plausible = plausible(failures)
        if state.plausible:
            state.value = frame
            state.received_s = t_s
            # a speed outside the certified range is still a true speed: the mode machine
            # goes PASSIVE on it, the limits and the fade use it
            state.usable = True
        else:
            state.implausible += 1
            state.usable = False
        return status

    def _plausibility(self, frame: Frame, state: InputState, t_s: float) -> Failures:
        """The checks of :mod:`gateway.plausibility` on one E2E-good, sender-valid frame."""
        if isinstance(frame, CameraLane):
            speed = self.speed
            previous = self.camera  # the last frame used: a rejected one never becomes it
            speed_mps = speed.speed_mps if speed is not None else math.nan
            # The jump bound over the time between the two measurements: at least the camera's
            # cycle time, however close together the frames arrive (a backlog read at once,
            # after the gateway was stalled, would otherwise be a string of jumps in no time)
            dt_s = max(state.cycle_s, t_s - state.received_s) if previous else 0.0
            failures = check_camera(frame, previous, dt_s, speed_mps, self.plausibility)
            if not failures and self.stuck_camera.check(
                frame,
                t_s - frame.age_s,
                previous,
                state.received_s - previous.age_s if previous is not None else math.nan,
                speed_mps,
            ):
                failures = Failures.FROZEN
            return failures
        if isinstance(frame, VehicleSpeed):
            return check_speed(frame, self.plausibility)
        if isinstance(frame, SteeringAngle):
            return check_steering(frame, self.plausibility)
        if isinstance(frame, ActuatorStatus):
            return check_actuator(frame, self.plausibility)
        return Failures.NONE

    def tick(self, now_s: float) -> None:
        """Once per gateway cycle, before :meth:`statuses`: feed NONEWDATA to the E2E state
        machine of each input whose frame is overdue; record the total front-wheel angle for
        the frozen-camera check (NaN while the steering or the actuator is not fresh)."""
        for state in self.states.values():
            state.tick(now_s)
        steering, actuator = self._steering.value, self._actuator.value
        delta = math.nan
        if (
            isinstance(steering, SteeringAngle)
            and isinstance(actuator, ActuatorStatus)
            and self._steering.fresh(now_s)
            and self._actuator.fresh(now_s)
        ):
            delta = steering.delta_driver_rad + actuator.delta_applied_rad
        self.stuck_camera.record(now_s, delta)

    def statuses(self, now_s: float) -> tuple[InputStatus, InputStatus, InputStatus, InputStatus]:
        """(camera, speed, steering, actuator) for the mode machine, at ``now_s``."""
        return (
            self._camera.status(now_s),
            self._speed.status(now_s),
            self._steering.status(now_s),
            self._actuator.status(now_s),
        )

    def reset(self) -> None:
        """Forget every latched value and E2E reference (counts are kept)."""
        for state in self.states.values():
            state.reset()
        self.stuck_camera.reset()

    # ----------------------------------------------------------------- the state
    @property
    def steering(self) -> SteeringAngle | None:
        value = self._steering.value
        return value if isinstance(value, SteeringAngle) else None

    @property
    def camera(self) -> CameraLane | None:
        value = self._camera.value
        return value if isinstance(value, CameraLane) else None

    @property
    def speed(self) -> VehicleSpeed | None:
        value = self._speed.value
        return value if isinstance(value, VehicleSpeed) else None

    @property
    def actuator(self) -> ActuatorStatus | None:
        value = self._actuator.value
        return value if isinstance(value, ActuatorStatus) else None

    def camera_age_s(self, now_s: float) -> float:
        """Age of the latched camera sample at ``now_s``: its exposure-to-bus latency (the
        frame's ``CAM_MeasurementAge``) plus how long it has been latched [s]; inf if none."""
        value = self._camera.value
        if not isinstance(value, CameraLane):
            return math.inf
        return value.age_s + self._camera.age_s(now_s)

    def ages(self, now_s: float) -> dict[type[Frame], float]:
        """Age of each input's latched value at ``now_s`` [s]; inf if none yet."""
        return {t: s.age_s(now_s) for t, s in self.states.items()}

    def fresh(self, now_s: float) -> dict[type[Frame], bool]:
        """Whether each input is usable at ``now_s``: valid, and no older than its timeout."""
        return {t: s.fresh(now_s) for t, s in self.states.items()}

    def fault_bits(self, now_s: float) -> int:
        """:meth:`faults` as a plain int (cheap: no IntFlag arithmetic)."""
        bits = 0
        for frame_type, state in self.states.items():
            if not state.fresh(now_s):
                bits |= _TIMEOUT_FAULT[frame_type]
            if now_s - state.last_error_s <= self.e2e_fault_hold_s:
                bits |= _E2E_ERROR
            failures = state.last_failures
            if failures:
                if failures & ~Failures.SPEED_NOT_CERTIFIED:
                    bits |= _IMPLAUSIBLE
                if failures & Failures.SPEED_NOT_CERTIFIED:
                    bits |= _SPEED_NOT_CERTIFIED
        return bits

    def faults(self, now_s: float) -> Faults:
        """Input faults at ``now_s``.

        ``*_TIMEOUT`` when an input is not fresh (never received, too old, or flagged invalid
        by its sender); ``E2E_ERROR`` for ``e2e_fault_hold_s`` after any E2E failure.
        """
        return Faults(self.fault_bits(now_s))

    def counts(self) -> dict[str, dict[str, int]]:
        """Per input: how many receptions had each E2E status, and ``invalid_data``."""
        out: dict[str, dict[str, int]] = {}
        for frame_type, state in self.states.items():
            row = {status.value: n for status, n in state.counts.items()}
            row["invalid_data"] = state.invalid_data
            row["implausible"] = state.implausible
            out[frame_type.__name__] = row
        return out
