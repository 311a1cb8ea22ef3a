"""The gateway's application, one cycle at a time: inputs -> law -> mode machine -> limits.

This is what the ECU computes, with no bus and no clock, so that the real-time gateway
(:class:`gateway.node.GatewayNode`), the offline loop (:func:`rda.simulation.simulate`) and
their tests all run the same code:

1. :meth:`GatewayInputs.tick` feeds NONEWDATA to the E2E state machine of each overdue input;
   :meth:`GatewayInputs.statuses` summarises each input for the mode machine (VALID, MISSING,
   IMPLAUSIBLE);
2. the control law (:class:`gateway.control_law.ControlLaw`) runs on the latched values, but
   only while the mode machine is ACTIVE and every input is VALID: its request is used nowhere
   else, and the law is reset on every entry into ACTIVE, so running it in other modes would
   only spend time;
3. the mode machine (:mod:`gateway.modes`) decides the mode, the reason and the output: the
   request through the authority and rate limits of :mod:`gateway.limits` in ACTIVE, a fade to
   zero at the rate limit everywhere else;
4. anti-windup: when the output differs from the request (limited, or fading), the law's
   controller state is conditioned on the output that went out
   (:meth:`ControlLaw.limit_to`), so leaving a limit causes no kick; on entry into ACTIVE the
   DDE and controller states are reset.

The DDE's ``G_hat delta_C`` of eq. (15) integrates the *applied* correction the actuator
reports, so it already sees the limited output, not the request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.frames import ActuatorState, GatewayMode, ModeReason
from gateway.control_law import ControlLaw
from gateway.inputs import GatewayInputs
from gateway.limits import ACTUATOR_TIMEOUT_S
from gateway.modes import DEFAULT_MODE_CONFIG, ModeConfig, ModeInputs, ModeMachine, ModeOutput
from gateway.plausibility import InputStatus

__all__ = ["CycleOutput", "GatewayEcu"]


@dataclass(slots=True, init=False)  # made every cycle: not frozen, __init__ written out
class CycleOutput:
    """One cycle's decision, and what it was made from (for logs, traces and tests)."""

    mode: GatewayMode
    reason: ModeReason
    correction_rad: float  #: GWC_CorrectionAngle: limited, or fading
    active: bool  #: GWC_Active
    request_rad: float  #: what the law asked for (0.0 when it did not run)
    limited: bool  #: the output differs from the request
    law_ran: bool
    #: the speed the limits were taken at: the latched speed if VALID, else NaN (the strictest)
    limit_speed_mps: float

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        mode: GatewayMode,
        reason: ModeReason,
        correction_rad: float,
        active: bool,
        request_rad: float,
        limited: bool,
        law_ran: bool,
        limit_speed_mps: float,
    ) -> None:
        self.mode = mode
        self.reason = reason
        self.correction_rad = correction_rad
        self.active = active
        self.request_rad = request_rad
        self.limited = limited
        self.law_ran = law_ran
        self.limit_speed_mps = limit_speed_mps


class GatewayEcu:
    """Inputs, law and mode machine of one gateway, stepped once per period.

    Parameters
    ----------
    law
        A scalar :class:`ControlLaw` (``n=None``).
    inputs
        The input latches, fed by the caller (:meth:`GatewayInputs.update`) before each cycle.
    mode_config
        Timing and limits of the mode machine.
    """

    __slots__ = ("inputs", "last", "law", "machine")

    def __init__(
        self,
        law: ControlLaw,
        inputs: GatewayInputs,
        mode_config: ModeConfig = DEFAULT_MODE_CONFIG,
    ) -> None:
        if not law.scalar:
            raise ValueError("expected a scalar control law (n=None) for one gateway")
        if abs(mode_config.dt_s - law.dt_s) > 1e-12:
            raise ValueError(
                f"expected the mode machine's dt_s {mode_config.dt_s} to be the law's {law.dt_s}"
            )
        self.law = law
        self.inputs = inputs
        self.machine = ModeMachine(mode_config)
        self.last: CycleOutput | None = None

    @property
    def mode(self) -> GatewayMode:
        return self.machine.state.mode

    @property
    def reason(self) -> ModeReason:
        return self.machine.state.reason

    def cycle(
        self,
        now_s: float,
        *,
        enabled: bool = True,
        internal_fault: bool = False,
        gap_s: float = 0.0,
    ) -> CycleOutput:
        """One gateway period at node time ``now_s``, the inputs latched up to now.

        ``gap_s``: the time since the gateway's previous command (its period, unless it
        skipped cycles: a stall); longer than the actuator's timeout, the output rule starts
        from the wheel the actuator reports (:mod:`gateway.modes`).
        """
        inputs = self.inputs
        inputs.tick(now_s)
        camera_status, speed_status, steering_status, actuator_status = inputs.statuses(now_s)
        camera, steering = inputs.camera, inputs.steering
        speed, actuator = inputs.speed, inputs.actuator
        request = 0.0
        law_ran = False
        valid = InputStatus.VALID
        if (
            self.machine.state.mode is GatewayMode.ACTIVE
            and camera_status is valid
            and speed_status is valid
            and steering_status is valid
            and actuator_status is valid
            and camera is not None
            and steering is not None
            and speed is not None
            and actuator is not None
        ):
            request = float(
                self.law.step(
                    camera.y_la_m,
                    steering.delta_driver_rad,
                    actuator.delta_applied_rad,
                    speed.speed_mps,
                    inputs.camera_age_s(now_s),
                )
            )
            law_ran = True
        speed_mps = speed.speed_mps if speed is not None else math.nan
        # after a gap in the commands longer than the actuator's timeout, an actuator that says
        # so has let go of the last output: the output rule starts from the wheel
        wheel_rad: float | None = None
        if (
            gap_s > ACTUATOR_TIMEOUT_S
            and actuator is not None
            and actuator_status is valid
            and actuator.state is ActuatorState.TIMEOUT_ZERO
        ):
            wheel_rad = actuator.delta_applied_rad
        out: ModeOutput = self.machine.step(
            ModeInputs(
                enabled=enabled,
                camera=camera_status,
                speed=speed_status,
                steering=steering_status,
                actuator=actuator_status,
                speed_mps=speed_mps,
                command_rad=request,
                internal_fault=internal_fault,
                wheel_rad=wheel_rad,
            )
        )
        if out.reset_law:
            self.law.reset()
        elif law_ran and out.correction_rad != request and math.isfinite(request):
            self.law.limit_to(out.correction_rad)  # anti-windup
        result = CycleOutput(
            mode=out.mode,
            reason=out.reason,
            correction_rad=out.correction_rad,
            active=out.active,
            request_rad=request,
            limited=out.limited,
            law_ran=law_ran,
            limit_speed_mps=speed_mps if speed_status is InputStatus.VALID else math.nan,
        )
        self.last = result
        return result

    def switch_off(self) -> None:
        """The mode machine to OFF and the law at rest; the inputs keep what they latched."""
        self.machine.reset()
        self.law.reset()
        self.last = None

    def reset(self) -> None:
        """A restarted run: :meth:`switch_off`, and the inputs forgotten."""
        self.switch_off()
        self.inputs.reset()
