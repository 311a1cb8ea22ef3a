"""The gateway's mode machine: pure, table-driven, with a reason code for every cycle.

One :func:`step` per gateway cycle takes the previous :class:`ModeState` and this cycle's
:class:`ModeInputs` (the input validity summary of :mod:`gateway.plausibility`, the speed, the
law's request) and returns the next state and a :class:`ModeOutput`: the mode and its
:class:`Reason` (both IntEnums sized for DBC signals), the correction to send, and whether the
law must be reset. No clock, no bus: a replay calls the same function.

Output rule, the same in every mode: in ACTIVE the law's request goes out through
:func:`gateway.limits.clamp` (authority and rate at this speed); in every other mode the
output fades to zero through :func:`gateway.limits.ramp_to_zero`, at the same rate limit. So
no transition can make the output jump: leaving ACTIVE, for whatever reason, fades the
correction out at the ISO 11270 jerk budget ("shall be faded out smoothly", 5.4), and ACTIVE
starts from wherever the output is. ``GWC_Active`` (:attr:`ModeOutput.active`) stays 1 while a
fade is under way, so the actuator follows the gateway's bounded fade, not its own.

"Wherever the output is" is the gateway's last output while the actuator follows it. After a
gap in the gateway's commands longer than the actuator's timeout (a stalled gateway), the
actuator has dropped that output on its own, at its own rate, and reports what it applies now
(ActuatorStatus TIMEOUT_ZERO; :attr:`ModeInputs.wheel_rad`, which :mod:`gateway.ecu` gives only
then). The output rule then starts from the wheel, taken between zero and the last output (a
report can shorten a fade, never lengthen or reverse one): a fade has nothing left to fade,
and ACTIVE takes the wheel up again from where it is, at the rate limit, instead of
re-applying at once what the actuator dropped.

DEGRADED (an input lost or implausible while ACTIVE, e.g. a brief camera loss) **fades; it
does not hold**. The hold already happens one layer below: an input stays usable for three of
its cycle times after its last good frame (``gateway/inputs.py``: 120 ms for the camera) and
the E2E state machine tolerates two bad cycles in five (:mod:`dbc.e2e_state`). A loss that
outlasts those is not brief any more, and the DDE of eq. (15) without y_la is blind: holding a
correction computed from lane data that old steers on a guess, while a fade is bounded. If the
input returns, re-entry is the same as from STANDBY.

Re-entry into ACTIVE, from any mode, goes through STANDBY and needs ``arm_cycles``
consecutive cycles in which every input is VALID and the speed certified, and the output faded
to exactly zero. The cycle that enters ACTIVE sends no request of its own (it still fades,
i.e. sends zero) and sets :attr:`ModeOutput.reset_law`: the caller resets the DDE and the
controller states then, so their first request comes, one cycle later, from states consistent
with a zero correction history: no kick on re-entry.

Whether the driver's path is safe (the DDE's exact-zero correction) is deliberately **not** a
mode input: switching on it would rebuild the deactivation logic the paper's method removes
(Section 3); in ACTIVE the proposed law itself returns exactly 0.0 while the driver is safe.

The speed's certified range is Table 1's 15..35 m/s, with ``speed_hysteresis_mps`` (0.5 m/s)
to leave PASSIVE, so a speed hovering at 35 m/s does not chatter.

Transitions, evaluated top to bottom, the first true guard wins (this table is generated from
:data:`TRANSITIONS` by :func:`transition_table_markdown`; a test keeps them equal):

TRANSITION_TABLE
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Final

import numpy as np
from numpy.typing import NDArray

# GWS_Mode and GWS_ModeReason: the codes live with the wire contract (dbc.frames)
from dbc.frames import GatewayMode as Mode
from dbc.frames import ModeReason as Reason
from gateway.limits import DEFAULT_LIMITS, BatchLimiter, SteeringLimits, clamp, ramp_to_zero
from gateway.plausibility import CERTIFIED_SPEED_MPS, InputStatus
from timing import GATEWAY_PERIOD_S

__all__ = [
    "DEFAULT_MODE_CONFIG",
    "TRANSITIONS",
    "BatchModeInputs",
    "BatchModeMachine",
    "Guard",
    "Mode",
    "ModeConfig",
    "ModeError",
    "ModeInputs",
    "ModeMachine",
    "ModeOutput",
    "ModeState",
    "Reason",
    "Transition",
    "step",
    "transition_index",
    "transition_table_markdown",
]


class ModeError(ValueError):
    """A mode machine configuration that makes no sense (a programming error)."""


@dataclass(frozen=True, slots=True)
class ModeConfig:
    """Timing of the mode machine, in gateway cycles of ``dt_s``."""

    dt_s: float = GATEWAY_PERIOD_S  #: the gateway period
    arm_cycles: int = 20  #: consecutive valid cycles before ACTIVE: 0.2 s
    init_timeout_cycles: int = 300  #: INIT longer than this: FAULT (3 s)
    degraded_timeout_cycles: int = 100  #: DEGRADED longer than this: STANDBY (1 s)
    certified_speed_mps: tuple[float, float] = CERTIFIED_SPEED_MPS
    speed_hysteresis_mps: float = 0.5  #: how far inside the range PASSIVE is left
    limits: SteeringLimits = DEFAULT_LIMITS

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise ModeError(f"expected dt_s > 0 and finite, but got {self.dt_s!r}")
        for name in ("arm_cycles", "init_timeout_cycles", "degraded_timeout_cycles"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ModeError(f"expected {name} >= 1 cycles, but got {value!r}")
        lo, hi = self.certified_speed_mps
        h = self.speed_hysteresis_mps
        if not (h >= 0.0 and lo + h < hi - h):
            raise ModeError(
                f"expected a hysteresis >= 0 that leaves room inside {lo}..{hi} m/s, but got {h}"
            )


DEFAULT_MODE_CONFIG: Final = ModeConfig()


@dataclass(slots=True, init=False)  # made every cycle: not frozen, __init__ written out
class ModeInputs:
    """What the mode machine is told each cycle."""

    enabled: bool = True  #: the driver's switch and the ignition
    camera: InputStatus = InputStatus.VALID
    speed: InputStatus = InputStatus.VALID
    steering: InputStatus = InputStatus.VALID
    actuator: InputStatus = InputStatus.VALID
    speed_mps: float = 25.0  #: the latest usable speed (ignored unless ``speed`` is VALID)
    command_rad: float = 0.0  #: the law's request (used in ACTIVE only)
    internal_fault: bool = False  #: the node's own monitors (overruns, bank, config)
    #: the correction at the wheel after the actuator let go of the last output (its commands
    #: timed out), which the output rule starts from; None: it follows (module docstring)
    wheel_rad: float | None = None

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        enabled: bool = True,
        camera: InputStatus = InputStatus.VALID,
        speed: InputStatus = InputStatus.VALID,
        steering: InputStatus = InputStatus.VALID,
        actuator: InputStatus = InputStatus.VALID,
        speed_mps: float = 25.0,
        command_rad: float = 0.0,
        internal_fault: bool = False,
        wheel_rad: float | None = None,
    ) -> None:
        self.enabled = enabled
        self.camera = camera
        self.speed = speed
        self.steering = steering
        self.actuator = actuator
        self.speed_mps = speed_mps
        self.command_rad = command_rad
        self.internal_fault = internal_fault
        self.wheel_rad = wheel_rad


@dataclass(frozen=True, slots=True, init=False)
class ModeState:
    """What the machine remembers between cycles."""

    mode: Mode = Mode.OFF
    reason: Reason = Reason.DISABLED
    cycles_in_mode: int = 0  #: cycles since the mode was entered (0 on the entering cycle)
    valid_cycles: int = 0  #: consecutive cycles with every input VALID and speed certified
    output_rad: float = 0.0  #: the correction sent last cycle

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        mode: Mode = Mode.OFF,
        reason: Reason = Reason.DISABLED,
        cycles_in_mode: int = 0,
        valid_cycles: int = 0,
        output_rad: float = 0.0,
    ) -> None:
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "reason", reason)
        object.__setattr__(self, "cycles_in_mode", cycles_in_mode)
        object.__setattr__(self, "valid_cycles", valid_cycles)
        object.__setattr__(self, "output_rad", output_rad)


@dataclass(slots=True, init=False)  # made every cycle: as ModeInputs
class ModeOutput:
    """What one cycle decides."""

    mode: Mode
    reason: Reason
    correction_rad: float  #: GWC_CorrectionAngle
    active: bool  #: GWC_Active: ACTIVE, or a fade still under way
    reset_law: bool  #: reset the DDE and controller states now (entering ACTIVE)
    limited: bool  #: the output differs from the request (0 outside ACTIVE)

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        mode: Mode,
        reason: Reason,
        correction_rad: float,
        active: bool,
        reset_law: bool,
        limited: bool,
    ) -> None:
        self.mode = mode
        self.reason = reason
        self.correction_rad = correction_rad
        self.active = active
        self.reset_law = reset_law
        self.limited = limited


# --- the table ---------------------------------------------------------------------------

_INPUT_ORDER: Final = ("camera", "speed", "steering", "actuator")
_INPUT_REASON: Final[dict[tuple[str, InputStatus], Reason]] = {
    ("camera", InputStatus.MISSING): Reason.CAMERA_MISSING,
    ("camera", InputStatus.IMPLAUSIBLE): Reason.CAMERA_IMPLAUSIBLE,
    ("speed", InputStatus.MISSING): Reason.SPEED_MISSING,
    ("speed", InputStatus.IMPLAUSIBLE): Reason.SPEED_IMPLAUSIBLE,
    ("steering", InputStatus.MISSING): Reason.STEERING_MISSING,
    ("steering", InputStatus.IMPLAUSIBLE): Reason.STEERING_IMPLAUSIBLE,
    ("actuator", InputStatus.MISSING): Reason.ACTUATOR_MISSING,
    ("actuator", InputStatus.IMPLAUSIBLE): Reason.ACTUATOR_IMPLAUSIBLE,
}


@dataclass(slots=True, init=False)  # internal, made every cycle: as ModeInputs
class _Cycle:
    """The facts of one cycle the guards look at."""

    state: ModeState
    inputs: ModeInputs
    config: ModeConfig
    input_reason: Reason | None  #: the first input that is not VALID, None if all are
    certified: bool  #: speed inside the certified range (with hysteresis out of PASSIVE)
    valid_cycles: int  #: including this cycle

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        state: ModeState,
        inputs: ModeInputs,
        config: ModeConfig,
        input_reason: Reason | None,
        certified: bool,
        valid_cycles: int,
    ) -> None:
        self.state = state
        self.inputs = inputs
        self.config = config
        self.input_reason = input_reason
        self.certified = certified
        self.valid_cycles = valid_cycles


class Guard(Enum):
    """The named conditions of :data:`TRANSITIONS`; the value is their description."""

    DISABLED = "not enabled"
    ENABLED = "enabled"
    INTERNAL_FAULT = "internal fault reported"
    INTERNAL_FAULT_CLEARED = "the internal fault that caused it no longer reported"
    LAW_NOT_FINITE = "the law's request is NaN or infinite"
    INPUT_NOT_VALID = "an input not VALID"
    INPUTS_VALID = "every input VALID"
    NOT_CERTIFIED = "speed outside certified_speed_mps (15..35 m/s)"
    CERTIFIED = "speed inside certified_speed_mps less the hysteresis (15.5..34.5 m/s)"
    ARMED = "arm_cycles consecutive valid cycles, and the output at 0"
    INIT_TIMED_OUT = "init_timeout_cycles in INIT"
    DEGRADED_TIMED_OUT = "degraded_timeout_cycles in DEGRADED"
    ALWAYS = "otherwise"


_GUARDS: Final[dict[Guard, Callable[[_Cycle], bool]]] = {
    Guard.DISABLED: lambda c: not c.inputs.enabled,
    Guard.ENABLED: lambda c: c.inputs.enabled,
    Guard.INTERNAL_FAULT: lambda c: c.inputs.internal_fault,
    Guard.INTERNAL_FAULT_CLEARED: lambda c: (
        c.state.reason is Reason.INTERNAL_FAULT and not c.inputs.internal_fault
    ),
    Guard.LAW_NOT_FINITE: lambda c: not math.isfinite(c.inputs.command_rad),
    Guard.INPUT_NOT_VALID: lambda c: c.input_reason is not None,
    Guard.INPUTS_VALID: lambda c: c.input_reason is None,
    Guard.NOT_CERTIFIED: lambda c: not c.certified,
    Guard.CERTIFIED: lambda c: c.certified,
    Guard.ARMED: lambda c: c.valid_cycles >= c.config.arm_cycles and c.state.output_rad == 0.0,
    Guard.INIT_TIMED_OUT: lambda c: c.state.cycles_in_mode + 1 >= c.config.init_timeout_cycles,
    Guard.DEGRADED_TIMED_OUT: lambda c: (
        c.state.cycles_in_mode + 1 >= c.config.degraded_timeout_cycles
    ),
    Guard.ALWAYS: lambda c: True,
}

#: "the input" as a reason: the first input (camera, speed, steering, actuator) not VALID
INPUT_REASON: Final = None


@dataclass(frozen=True, slots=True)
class Transition:
    """One row: from any of ``sources``, if ``guard`` holds, go to ``target`` (None: stay)
    with ``reason`` (None: the reason of the first input that is not VALID)."""

    sources: frozenset[Mode]
    guard: Guard
    target: Mode | None
    reason: Reason | None


def _row(sources: str, guard: Guard, target: Mode | None, reason: Reason | None) -> Transition:
    if sources == "*":
        modes = frozenset(Mode)
    elif sources.startswith("*-"):
        modes = frozenset(Mode) - {Mode[s] for s in sources[2:].split(",")}
    else:
        modes = frozenset(Mode[s] for s in sources.split(","))
    return Transition(modes, guard, target, reason)


M, G, R = Mode, Guard, Reason
#: every transition, in priority order (first match wins)
TRANSITIONS: Final[tuple[Transition, ...]] = (
    _row("*-OFF", G.DISABLED, M.OFF, R.DISABLED),
    _row("OFF", G.ENABLED, M.INIT, R.STARTING),
    _row("OFF", G.ALWAYS, None, R.DISABLED),
    # a node monitor's fault that heals (the deadline supervision's) restarts the gateway, as a
    # watchdog's reset would: through INIT and STANDBY, re-armed
    _row("FAULT", G.INTERNAL_FAULT_CLEARED, M.INIT, R.STARTING),
    _row("FAULT", G.ALWAYS, None, None),  # latched: the reason that caused it stays
    _row("*-OFF,FAULT", G.INTERNAL_FAULT, M.FAULT, R.INTERNAL_FAULT),
    _row("ACTIVE", G.LAW_NOT_FINITE, M.FAULT, R.LAW_NOT_FINITE),
    _row("INIT", G.INPUTS_VALID, M.STANDBY, R.ARMING),
    _row("INIT", G.INIT_TIMED_OUT, M.FAULT, R.INIT_TIMEOUT),
    _row("INIT", G.ALWAYS, None, INPUT_REASON),  # which input it still waits for
    _row("ACTIVE", G.INPUT_NOT_VALID, M.DEGRADED, INPUT_REASON),
    _row("ACTIVE", G.NOT_CERTIFIED, M.PASSIVE, R.SPEED_NOT_CERTIFIED),
    _row("ACTIVE", G.ALWAYS, None, R.NONE),
    _row("STANDBY", G.INPUT_NOT_VALID, None, INPUT_REASON),
    _row("STANDBY", G.NOT_CERTIFIED, M.PASSIVE, R.SPEED_NOT_CERTIFIED),
    _row("STANDBY", G.ARMED, M.ACTIVE, R.NONE),
    _row("STANDBY", G.ALWAYS, None, R.ARMING),
    _row("DEGRADED", G.INPUTS_VALID, M.STANDBY, R.ARMING),
    _row("DEGRADED", G.DEGRADED_TIMED_OUT, M.STANDBY, INPUT_REASON),
    _row("DEGRADED", G.ALWAYS, None, INPUT_REASON),
    _row("PASSIVE", G.INPUT_NOT_VALID, M.STANDBY, INPUT_REASON),
    _row("PASSIVE", G.CERTIFIED, M.STANDBY, R.ARMING),
    _row("PASSIVE", G.ALWAYS, None, R.SPEED_NOT_CERTIFIED),
)
del M, G, R


def _sources_text(sources: frozenset[Mode]) -> str:
    if sources == frozenset(Mode):
        return "any"
    missing = frozenset(Mode) - sources
    if len(missing) < len(sources):
        return "any but " + ", ".join(m.name for m in sorted(missing))
    return ", ".join(m.name for m in sorted(sources))


def transition_table_markdown(transitions: tuple[Transition, ...] = TRANSITIONS) -> str:
    """The transition table as markdown (module docstring, docs/safety.md)."""
    lines = ["| # | from | condition | to | reason |", "|---|---|---|---|---|"]
    for n, t in enumerate(transitions, 1):
        target = "(stay)" if t.target is None else t.target.name
        if t.reason is None:
            reason = "the one that caused it" if Mode.FAULT in t.sources else "the input's"
        else:
            reason = t.reason.name
        lines.append(
            f"| {n} | {_sources_text(t.sources)} | {t.guard.value} | {target} | {reason} |"
        )
    return "\n".join(lines)


_doc = globals().get("__doc__")  # None under ``python -OO``, and in the mypyc build
if isinstance(_doc, str):
    __doc__ = _doc.replace("TRANSITION_TABLE", transition_table_markdown())


# --- the step ----------------------------------------------------------------------------


def _first_input_reason(inputs: ModeInputs) -> Reason | None:
    valid = InputStatus.VALID
    if (
        inputs.camera is valid
        and inputs.speed is valid
        and inputs.steering is valid
        and inputs.actuator is valid
    ):
        return None  # the common case, without the loop
    for name in _INPUT_ORDER:
        status: InputStatus = getattr(inputs, name)
        if status is not InputStatus.VALID:
            return _INPUT_REASON[(name, status)]
    return None


def _certified(speed_mps: float, mode: Mode, config: ModeConfig) -> bool:
    lo, hi = config.certified_speed_mps
    if mode is Mode.PASSIVE:
        h = config.speed_hysteresis_mps
        lo, hi = lo + h, hi - h
    return lo <= speed_mps <= hi


def _cycle(state: ModeState, inputs: ModeInputs, config: ModeConfig) -> _Cycle:
    input_reason = _first_input_reason(inputs)
    certified = inputs.speed is InputStatus.VALID and _certified(
        inputs.speed_mps, state.mode, config
    )
    all_good = input_reason is None and certified and inputs.enabled and not inputs.internal_fault
    return _Cycle(
        state=state,
        inputs=inputs,
        config=config,
        input_reason=input_reason,
        certified=certified,
        valid_cycles=state.valid_cycles + 1 if all_good else 0,
    )


#: :data:`TRANSITIONS` as (sources, guard function), for the per-cycle search
_COMPILED: Final = tuple((t.sources, _GUARDS[t.guard]) for t in TRANSITIONS)


def _select(cycle: _Cycle) -> int:
    mode = cycle.state.mode
    for index, (sources, holds) in enumerate(_COMPILED):
        if mode in sources and holds(cycle):
            return index
    raise AssertionError(f"no transition for {mode.name}")  # pragma: no cover


def transition_index(
    state: ModeState, inputs: ModeInputs, config: ModeConfig = DEFAULT_MODE_CONFIG
) -> int:
    """Which row of :data:`TRANSITIONS` (0-based) :func:`step` takes: for logs and tests."""
    return _select(_cycle(state, inputs, config))


def _toward_zero(wheel_rad: float, output_rad: float) -> float:
    """The wheel, taken between zero and the last output (NaN: the last output)."""
    if not math.isfinite(wheel_rad):
        return output_rad
    return min(max(wheel_rad, min(0.0, output_rad)), max(0.0, output_rad))


def step(
    state: ModeState, inputs: ModeInputs, config: ModeConfig = DEFAULT_MODE_CONFIG
) -> tuple[ModeState, ModeOutput]:
    """One gateway cycle of the mode machine: the next state and what to send.

    >>> s = ModeState()
    >>> for _ in range(20):  # OFF -> INIT -> STANDBY, armed after 20 valid cycles
    ...     s, out = step(s, ModeInputs())
    >>> out.mode.name, out.reset_law
    ('ACTIVE', True)
    """
    cycle = _cycle(state, inputs, config)
    transition = TRANSITIONS[_select(cycle)]
    input_reason = cycle.input_reason
    speed_ok = inputs.speed is InputStatus.VALID
    target = state.mode if transition.target is None else transition.target
    if transition.reason is not None:
        reason = transition.reason
    elif target is Mode.FAULT:
        reason = state.reason
    else:
        reason = input_reason if input_reason is not None else Reason.ARMING
    entering = target is not state.mode

    # the output rule: clamp in ACTIVE, fade everywhere else and on the entering cycle, from
    # the last output, or from the wheel if the actuator stopped following it
    speed_for_limits = inputs.speed_mps if speed_ok else math.nan  # unknown: the strictest
    reset_law = entering and target is Mode.ACTIVE
    wheel = inputs.wheel_rad
    previous = state.output_rad if wheel is None else _toward_zero(wheel, state.output_rad)
    if target is Mode.ACTIVE and not reset_law:
        request = inputs.command_rad
        correction, limited = clamp(request, previous, speed_for_limits, config.dt_s, config.limits)
    else:
        correction = ramp_to_zero(previous, speed_for_limits, config.dt_s, config.limits)
        limited = correction != 0.0
    new_state = ModeState(
        mode=target,
        reason=reason,
        cycles_in_mode=0 if entering else state.cycles_in_mode + 1,
        valid_cycles=cycle.valid_cycles,
        output_rad=correction,
    )
    output = ModeOutput(
        mode=target,
        reason=reason,
        correction_rad=correction,
        active=target is Mode.ACTIVE or correction != 0.0,
        reset_law=reset_law,
        limited=limited,
    )
    return new_state, output


class ModeMachine:
    """:func:`step` with the state kept, for a node's run loop.

    >>> machine = ModeMachine()
    >>> machine.step(ModeInputs(enabled=False)).mode.name
    'OFF'
    """

    __slots__ = ("config", "state")

    def __init__(
        self, config: ModeConfig = DEFAULT_MODE_CONFIG, state: ModeState | None = None
    ) -> None:
        self.config = config
        self.state = ModeState() if state is None else state

    def step(self, inputs: ModeInputs) -> ModeOutput:
        self.state, output = step(self.state, inputs, self.config)
        return output

    def reset(self) -> None:
        """Back to OFF with a zero output (a restarted gateway)."""
        self.state = ModeState()


# --- the same table for N vehicles at once --------------------------------------------------

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

#: the reason code of each input status, in :data:`_INPUT_ORDER` (0: the input is VALID)
_REASON_CODES: Final = {
    name: np.array(
        [0, int(_INPUT_REASON[(name, InputStatus.MISSING)]),
         int(_INPUT_REASON[(name, InputStatus.IMPLAUSIBLE)])],
        dtype=np.int64,
    )
    for name in _INPUT_ORDER
}  # fmt: skip


@dataclass(slots=True)
class BatchModeInputs:
    """:class:`ModeInputs` for ``n`` vehicles: one array per field (statuses as InputStatus
    codes)."""

    enabled: BoolArray
    camera: IntArray
    speed: IntArray
    steering: IntArray
    actuator: IntArray
    speed_mps: FloatArray
    command_rad: FloatArray
    internal_fault: BoolArray
    #: :attr:`ModeInputs.wheel_rad` per vehicle, NaN where not told; None: nowhere
    wheel_rad: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class _BatchCycle:
    """:class:`_Cycle` for ``n`` vehicles (``input_reason`` 0 where every input is VALID)."""

    mode: IntArray
    reason: IntArray
    inputs: BatchModeInputs
    config: ModeConfig
    input_reason: IntArray
    certified: BoolArray
    valid_cycles: IntArray
    cycles_in_mode: IntArray
    output_rad: FloatArray


#: :data:`_GUARDS` on arrays: the same conditions, element by element (a test holds them equal)
_BATCH_GUARDS: Final[dict[Guard, Callable[[_BatchCycle], BoolArray]]] = {
    Guard.DISABLED: lambda c: ~c.inputs.enabled,
    Guard.ENABLED: lambda c: c.inputs.enabled,
    Guard.INTERNAL_FAULT: lambda c: c.inputs.internal_fault,
    Guard.INTERNAL_FAULT_CLEARED: lambda c: (
        (c.reason == int(Reason.INTERNAL_FAULT)) & ~c.inputs.internal_fault
    ),
    Guard.LAW_NOT_FINITE: lambda c: ~np.isfinite(c.inputs.command_rad),
    Guard.INPUT_NOT_VALID: lambda c: c.input_reason != 0,
    Guard.INPUTS_VALID: lambda c: c.input_reason == 0,
    Guard.NOT_CERTIFIED: lambda c: ~c.certified,
    Guard.CERTIFIED: lambda c: c.certified,
    Guard.ARMED: lambda c: (c.valid_cycles >= c.config.arm_cycles) & (c.output_rad == 0.0),
    Guard.INIT_TIMED_OUT: lambda c: c.cycles_in_mode + 1 >= c.config.init_timeout_cycles,
    Guard.DEGRADED_TIMED_OUT: lambda c: c.cycles_in_mode + 1 >= c.config.degraded_timeout_cycles,
    Guard.ALWAYS: lambda c: np.ones(c.mode.shape, dtype=np.bool_),
}
_NO_TARGET: Final = -1
_TARGETS: Final = np.array(
    [_NO_TARGET if t.target is None else int(t.target) for t in TRANSITIONS], dtype=np.int64
)
_REASONS: Final = np.array(
    [_NO_TARGET if t.reason is None else int(t.reason) for t in TRANSITIONS], dtype=np.int64
)
_SOURCES: Final = np.array(
    [[m in t.sources for m in sorted(Mode)] for t in TRANSITIONS], dtype=np.bool_
)  # [transition, mode code]


class BatchModeMachine:
    """:class:`ModeMachine` for ``n`` vehicles: :data:`TRANSITIONS` evaluated on arrays, the
    output through :class:`gateway.limits.BatchLimiter`. Vehicle ``i`` follows exactly what a
    :class:`ModeMachine` would with vehicle ``i``'s inputs (tests/test_modes.py)."""

    __slots__ = (
        "_limiter", "config", "cycles_in_mode", "mode", "n", "output_rad", "reason",
        "valid_cycles",
    )  # fmt: skip

    def __init__(self, n: int, config: ModeConfig = DEFAULT_MODE_CONFIG) -> None:
        self.n = n
        self.config = config
        self._limiter = BatchLimiter(n, config.limits)
        self.mode = np.full(n, int(Mode.OFF), dtype=np.int64)
        self.reason = np.full(n, int(Reason.DISABLED), dtype=np.int64)
        self.cycles_in_mode = np.zeros(n, dtype=np.int64)
        self.valid_cycles = np.zeros(n, dtype=np.int64)
        self.output_rad = np.zeros(n)

    def _input_reason(self, inputs: BatchModeInputs) -> IntArray:
        reason = np.zeros(self.n, dtype=np.int64)
        for name in reversed(_INPUT_ORDER):  # the first input not VALID wins: write it last
            code = _REASON_CODES[name][getattr(inputs, name)]
            np.copyto(reason, code, where=code != 0)
        return reason

    def _certified(self, inputs: BatchModeInputs) -> BoolArray:
        lo, hi = self.config.certified_speed_mps
        h = np.where(self.mode == int(Mode.PASSIVE), self.config.speed_hysteresis_mps, 0.0)
        u = inputs.speed_mps
        with np.errstate(invalid="ignore"):
            inside: BoolArray = (lo + h <= u) & (u <= hi - h)
        inside &= inputs.speed == int(InputStatus.VALID)
        return inside

    def step(self, inputs: BatchModeInputs) -> tuple[FloatArray, BoolArray, BoolArray, BoolArray]:
        """One cycle for every vehicle: ``(correction_rad, active, reset_law, limited)``; the
        modes and reasons are in :attr:`mode` and :attr:`reason` (arrays are the machine's own,
        overwritten by the next call)."""
        cfg = self.config
        input_reason = self._input_reason(inputs)
        certified = self._certified(inputs)
        all_good = (input_reason == 0) & certified & inputs.enabled & ~inputs.internal_fault
        valid_cycles = np.where(all_good, self.valid_cycles + 1, 0)
        cycle = _BatchCycle(
            self.mode, self.reason, inputs, cfg, input_reason, certified, valid_cycles,
            self.cycles_in_mode, self.output_rad,
        )  # fmt: skip
        chosen = np.full(self.n, -1, dtype=np.int64)
        for index, transition in enumerate(TRANSITIONS):
            open_ = (chosen < 0) & _SOURCES[index][self.mode]
            if not open_.any():
                continue
            take = open_ & _BATCH_GUARDS[transition.guard](cycle)
            chosen[take] = index
        target = _TARGETS[chosen]
        target = np.where(target == _NO_TARGET, self.mode, target)
        reason = _REASONS[chosen]
        fallback = np.where(input_reason != 0, input_reason, int(Reason.ARMING))
        fallback = np.where(target == int(Mode.FAULT), self.reason, fallback)
        reason = np.where(reason == _NO_TARGET, fallback, reason)
        entering = target != self.mode
        to_active = target == int(Mode.ACTIVE)
        reset_law = entering & to_active
        use_request = to_active & ~entering
        speed = np.where(inputs.speed == int(InputStatus.VALID), inputs.speed_mps, np.nan)
        command = np.where(use_request, inputs.command_rad, 0.0)
        previous = self.output_rad
        wheel = inputs.wheel_rad
        if wheel is not None:  # as _toward_zero, vehicle by vehicle
            zero = np.zeros_like(previous)
            taken = np.clip(wheel, np.minimum(zero, previous), np.maximum(zero, previous))
            previous = np.where(np.isfinite(wheel), taken, previous)
        correction, _ = self._limiter.clamp(command, previous, speed, cfg.dt_s)
        limited = np.where(use_request, correction != inputs.command_rad, correction != 0.0)
        self.cycles_in_mode = np.where(entering, 0, self.cycles_in_mode + 1)
        self.valid_cycles = valid_cycles
        self.mode = target
        self.reason = reason
        self.output_rad = correction.copy()
        return self.output_rad, to_active | (self.output_rad != 0.0), reset_law, limited
