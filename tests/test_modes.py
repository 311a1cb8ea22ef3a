"""gateway/modes.py: every transition of the table, the bounded fade out of ACTIVE, re-entry
counting, and random input sequences that never make the output jump."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from typing import Final

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import gateway.modes as modes
from gateway.limits import max_angle_rad, max_rate_rad_s
from gateway.modes import (
    DEFAULT_MODE_CONFIG,
    TRANSITIONS,
    Guard,
    Mode,
    ModeConfig,
    ModeError,
    ModeInputs,
    ModeMachine,
    ModeState,
    Reason,
    step,
    transition_index,
    transition_table_markdown,
)
from gateway.plausibility import InputStatus

CFG = DEFAULT_MODE_CONFIG
DT = CFG.dt_s
EPS = 1e-12
GOOD = ModeInputs()
MISSING, IMPLAUSIBLE = InputStatus.MISSING, InputStatus.IMPLAUSIBLE


def run(machine: ModeMachine, inputs: ModeInputs, cycles: int) -> list[modes.ModeOutput]:
    return [machine.step(inputs) for _ in range(cycles)]


def active_machine(command_rad: float = 0.0) -> ModeMachine:
    machine = ModeMachine()
    outputs = run(machine, replace(GOOD, command_rad=command_rad), CFG.arm_cycles)
    assert outputs[-1].mode is Mode.ACTIVE and outputs[-1].reset_law
    return machine


def at_full_authority(speed_mps: float = 25.0) -> ModeMachine:
    """ACTIVE with the output ramped all the way to the authority."""
    machine = active_machine()
    authority = max_angle_rad(speed_mps)
    inputs = replace(GOOD, command_rad=1.0, speed_mps=speed_mps)
    for _ in range(1000):
        if machine.step(inputs).correction_rad == authority:
            return machine
    raise AssertionError("never reached the authority")


def state(mode: Mode, **changes: object) -> ModeState:
    return replace(ModeState(mode=mode), **changes)  # type: ignore[arg-type]


# --- the table itself --------------------------------------------------------------------


def test_every_mode_has_a_fallback_row() -> None:
    for mode in Mode:
        rows = [t for t in TRANSITIONS if mode in t.sources]
        assert any(t.guard is Guard.ALWAYS for t in rows), mode


def test_the_docstring_carries_the_generated_table() -> None:
    """In the sources, which ``help()`` reads; a mypyc-compiled module keeps no docstring, so
    this looks at the interpreted module in a fresh interpreter."""
    probe = (
        "import json, gateway.modes as m; "
        "print(json.dumps([m.__file__, m.__doc__, m.transition_table_markdown()]))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe],
        env={**os.environ, "RDA_COMPILED": "0"},
        capture_output=True,
        text=True,
        check=True,
    )
    path, doc, table = json.loads(done.stdout)
    assert path.endswith("modes.py")
    assert doc is not None
    assert table == transition_table_markdown()
    assert table in doc
    assert "TRANSITION_TABLE" not in doc


def test_codes_fit_their_dbc_signals() -> None:
    assert max(Mode) < 8  # GWS_Mode, 3 bits
    assert max(Reason) < 16  # GWS_ModeReason, 4 bits
    # today's VAL_ table: OFF 0, STANDBY 1, ACTIVE 2, DEGRADED 3, FAULT 4
    assert [Mode.OFF, Mode.STANDBY, Mode.ACTIVE, Mode.DEGRADED, Mode.FAULT] == [0, 1, 2, 3, 4]


#: one case per row of TRANSITIONS: (row, state, inputs, expected mode, expected reason)
ROW_CASES: list[tuple[int, ModeState, ModeInputs, Mode, Reason]] = [
    (1, state(Mode.ACTIVE), replace(GOOD, enabled=False), Mode.OFF, Reason.DISABLED),
    (1, state(Mode.FAULT), replace(GOOD, enabled=False), Mode.OFF, Reason.DISABLED),
    (2, state(Mode.OFF), GOOD, Mode.INIT, Reason.STARTING),
    (3, state(Mode.OFF), replace(GOOD, enabled=False), Mode.OFF, Reason.DISABLED),
    (
        4,
        state(Mode.FAULT, reason=Reason.INTERNAL_FAULT),
        GOOD,
        Mode.INIT,
        Reason.STARTING,
    ),
    (
        5,
        state(Mode.FAULT, reason=Reason.INTERNAL_FAULT),
        replace(GOOD, internal_fault=True),
        Mode.FAULT,
        Reason.INTERNAL_FAULT,
    ),
    (
        5,
        state(Mode.FAULT, reason=Reason.INIT_TIMEOUT),
        GOOD,
        Mode.FAULT,
        Reason.INIT_TIMEOUT,
    ),
    (6, state(Mode.ACTIVE), replace(GOOD, internal_fault=True), Mode.FAULT, Reason.INTERNAL_FAULT),
    (6, state(Mode.INIT), replace(GOOD, internal_fault=True), Mode.FAULT, Reason.INTERNAL_FAULT),
    (7, state(Mode.ACTIVE), replace(GOOD, command_rad=math.nan), Mode.FAULT, Reason.LAW_NOT_FINITE),
    (8, state(Mode.INIT), GOOD, Mode.STANDBY, Reason.ARMING),
    (
        9,
        state(Mode.INIT, cycles_in_mode=CFG.init_timeout_cycles - 1),
        replace(GOOD, camera=MISSING),
        Mode.FAULT,
        Reason.INIT_TIMEOUT,
    ),
    (10, state(Mode.INIT), replace(GOOD, camera=MISSING), Mode.INIT, Reason.CAMERA_MISSING),
    (11, state(Mode.ACTIVE), replace(GOOD, camera=MISSING), Mode.DEGRADED, Reason.CAMERA_MISSING),
    (
        11,
        state(Mode.ACTIVE),
        replace(GOOD, actuator=IMPLAUSIBLE),
        Mode.DEGRADED,
        Reason.ACTUATOR_IMPLAUSIBLE,
    ),
    (
        12,
        state(Mode.ACTIVE),
        replace(GOOD, speed_mps=36.0),
        Mode.PASSIVE,
        Reason.SPEED_NOT_CERTIFIED,
    ),
    (13, state(Mode.ACTIVE), GOOD, Mode.ACTIVE, Reason.NONE),
    (14, state(Mode.STANDBY), replace(GOOD, speed=MISSING), Mode.STANDBY, Reason.SPEED_MISSING),
    (
        15,
        state(Mode.STANDBY),
        replace(GOOD, speed_mps=14.0),
        Mode.PASSIVE,
        Reason.SPEED_NOT_CERTIFIED,
    ),
    (
        16,
        state(Mode.STANDBY, valid_cycles=CFG.arm_cycles - 1),
        GOOD,
        Mode.ACTIVE,
        Reason.NONE,
    ),
    (17, state(Mode.STANDBY), GOOD, Mode.STANDBY, Reason.ARMING),
    (18, state(Mode.DEGRADED), GOOD, Mode.STANDBY, Reason.ARMING),
    (
        19,
        state(Mode.DEGRADED, cycles_in_mode=CFG.degraded_timeout_cycles - 1),
        replace(GOOD, steering=IMPLAUSIBLE),
        Mode.STANDBY,
        Reason.STEERING_IMPLAUSIBLE,
    ),
    (
        20,
        state(Mode.DEGRADED),
        replace(GOOD, steering=MISSING),
        Mode.DEGRADED,
        Reason.STEERING_MISSING,
    ),
    (
        21,
        state(Mode.PASSIVE),
        replace(GOOD, camera=IMPLAUSIBLE),
        Mode.STANDBY,
        Reason.CAMERA_IMPLAUSIBLE,
    ),
    (22, state(Mode.PASSIVE), replace(GOOD, speed_mps=34.5), Mode.STANDBY, Reason.ARMING),
    (
        23,
        state(Mode.PASSIVE),
        replace(GOOD, speed_mps=34.6),
        Mode.PASSIVE,
        Reason.SPEED_NOT_CERTIFIED,
    ),
]


@pytest.mark.parametrize(("row", "before", "inputs", "mode", "reason"), ROW_CASES)
def test_each_transition(
    row: int, before: ModeState, inputs: ModeInputs, mode: Mode, reason: Reason
) -> None:
    assert transition_index(before, inputs) == row - 1
    after, out = step(before, inputs)
    assert (after.mode, after.reason) == (out.mode, out.reason) == (mode, reason)


def test_every_row_has_a_case() -> None:
    assert {case[0] for case in ROW_CASES} == set(range(1, len(TRANSITIONS) + 1))


def test_the_first_bad_input_names_the_reason() -> None:
    inputs = replace(GOOD, steering=MISSING, actuator=IMPLAUSIBLE)
    assert step(state(Mode.ACTIVE), inputs)[1].reason is Reason.STEERING_MISSING
    inputs = replace(inputs, camera=IMPLAUSIBLE)
    assert step(state(Mode.ACTIVE), inputs)[1].reason is Reason.CAMERA_IMPLAUSIBLE


# --- leaving ACTIVE: a bounded fade, never a jump ----------------------------------------

LEAVE_ACTIVE = {
    "camera lost": replace(GOOD, camera=MISSING),
    "actuator implausible": replace(GOOD, actuator=IMPLAUSIBLE),
    "speed not certified": replace(GOOD, speed_mps=35.2),
    "speed lost": replace(GOOD, speed=MISSING, speed_mps=math.nan),
    "law NaN": replace(GOOD, command_rad=math.nan),
    "internal fault": replace(GOOD, internal_fault=True),
    "switched off": replace(GOOD, enabled=False),
}


@pytest.mark.parametrize("cause", list(LEAVE_ACTIVE))
def test_leaving_active_fades_out_at_the_rate_limit(cause: str) -> None:
    machine = at_full_authority(25.0)
    inputs = LEAVE_ACTIVE[cause]
    previous = machine.state.output_rad
    speed = inputs.speed_mps if inputs.speed is InputStatus.VALID else math.nan
    step_max = max_rate_rad_s(speed) * DT
    cycles = 0
    while True:
        out = machine.step(inputs)
        cycles += 1
        assert out.mode is not Mode.ACTIVE
        assert 0.0 <= previous - out.correction_rad <= step_max + EPS  # monotone, bounded
        assert out.active is (out.correction_rad != 0.0)  # GWC_Active held during the fade
        previous = out.correction_rad
        if previous == 0.0:
            break
    assert cycles == math.ceil(max_angle_rad(25.0) / step_max - 1e-9)
    assert not machine.step(inputs).active


def test_degraded_fades_and_does_not_hold() -> None:
    machine = at_full_authority()
    before = machine.state.output_rad
    out = machine.step(replace(GOOD, camera=MISSING, command_rad=before))
    assert out.mode is Mode.DEGRADED and out.correction_rad < before


# --- re-entry ----------------------------------------------------------------------------


def test_reentry_needs_arm_cycles_consecutive_valid_cycles_and_resets_the_law() -> None:
    machine = active_machine()
    machine.step(replace(GOOD, camera=MISSING))
    assert machine.state.mode is Mode.DEGRADED
    outputs = run(machine, replace(GOOD, command_rad=0.01), CFG.arm_cycles)
    assert [o.mode for o in outputs] == [Mode.STANDBY] * (CFG.arm_cycles - 1) + [Mode.ACTIVE]
    assert [o.reset_law for o in outputs] == [False] * (CFG.arm_cycles - 1) + [True]
    assert outputs[-1].correction_rad == 0.0  # the entering cycle sends no request
    after = machine.step(replace(GOOD, command_rad=0.01))
    assert after.correction_rad == pytest.approx(max_rate_rad_s(25.0) * DT)  # then ramps in
    assert not after.reset_law


@pytest.mark.parametrize(
    "glitch",
    [
        replace(GOOD, camera=MISSING),
        replace(GOOD, speed=IMPLAUSIBLE),
        replace(GOOD, speed_mps=40.0),
        replace(GOOD, actuator=MISSING),
    ],
)
def test_one_bad_cycle_restarts_the_count(glitch: ModeInputs) -> None:
    machine = ModeMachine(state=state(Mode.STANDBY))
    run(machine, GOOD, CFG.arm_cycles - 1)
    assert machine.step(glitch).mode in (Mode.STANDBY, Mode.PASSIVE)
    outputs = run(machine, GOOD, CFG.arm_cycles + 1)  # PASSIVE goes back to STANDBY at once
    # ACTIVE on exactly the arm_cycles-th good cycle after the glitch, not earlier
    assert [o.mode for o in outputs].index(Mode.ACTIVE) == CFG.arm_cycles - 1


def test_no_reentry_before_the_fade_is_complete() -> None:
    machine = at_full_authority(15.0)
    machine.step(replace(GOOD, camera=MISSING, speed_mps=15.0))
    fade_cycles = math.ceil(max_angle_rad(15.0) / (max_rate_rad_s(15.0) * DT))
    assert fade_cycles > CFG.arm_cycles  # the interesting case
    outputs = run(machine, replace(GOOD, speed_mps=15.0), fade_cycles + 1)
    first_active = [o.mode for o in outputs].index(Mode.ACTIVE)
    assert all(o.correction_rad != 0.0 for o in outputs[: first_active - 1])
    assert outputs[first_active - 1].correction_rad == 0.0 or first_active == 0
    assert outputs[first_active].reset_law


# --- the other modes ---------------------------------------------------------------------


def test_fault_latches_until_switched_off() -> None:
    machine = active_machine()
    machine.step(replace(GOOD, command_rad=math.nan))
    outputs = run(machine, GOOD, 500)
    assert {(o.mode, o.reason) for o in outputs} == {(Mode.FAULT, Reason.LAW_NOT_FINITE)}
    assert machine.step(replace(GOOD, enabled=False)).mode is Mode.OFF
    assert machine.step(GOOD).mode is Mode.INIT


def test_an_internal_fault_holds_while_reported_then_restarts_through_init() -> None:
    """A node monitor's fault (the deadline supervision's) is FAULT while the monitor reports
    it, and once it heals the gateway restarts as after a watchdog's reset: INIT, STANDBY for
    the arming cycles, then ACTIVE with the law reset on entry."""
    machine = active_machine()
    faulted = run(machine, replace(GOOD, internal_fault=True), 100)
    assert {(o.mode, o.reason) for o in faulted} == {(Mode.FAULT, Reason.INTERNAL_FAULT)}
    healed = run(machine, GOOD, CFG.arm_cycles + 5)
    modes = [o.mode for o in healed]
    assert (modes[0], healed[0].reason) == (Mode.INIT, Reason.STARTING)
    assert modes[1] is Mode.STANDBY
    first_active = modes.index(Mode.ACTIVE)
    assert set(modes[1:first_active]) == {Mode.STANDBY} and healed[first_active].reset_law
    assert all(o.correction_rad == 0.0 for o in healed[:first_active + 1])


def test_init_times_out_into_fault() -> None:
    machine = ModeMachine()
    outputs = run(machine, replace(GOOD, camera=MISSING), CFG.init_timeout_cycles + 2)
    assert outputs[CFG.init_timeout_cycles - 1].mode is Mode.INIT
    assert outputs[-1].mode is Mode.FAULT and outputs[-1].reason is Reason.INIT_TIMEOUT


def test_degraded_times_out_into_standby() -> None:
    machine = active_machine()
    outputs = run(machine, replace(GOOD, camera=MISSING), CFG.degraded_timeout_cycles + 2)
    assert outputs[0].mode is Mode.DEGRADED
    assert outputs[-1].mode is Mode.STANDBY and outputs[-1].reason is Reason.CAMERA_MISSING


def test_passive_hysteresis() -> None:
    machine = active_machine()
    assert machine.step(replace(GOOD, speed_mps=35.1)).mode is Mode.PASSIVE
    assert machine.step(replace(GOOD, speed_mps=34.9)).mode is Mode.PASSIVE  # inside, not deep
    assert machine.step(replace(GOOD, speed_mps=34.4)).mode is Mode.STANDBY


def test_outside_active_the_request_is_ignored() -> None:
    machine = ModeMachine(state=state(Mode.STANDBY))
    out = machine.step(replace(GOOD, command_rad=0.05))
    assert out.correction_rad == 0.0 and not out.active and not out.limited


def test_machine_reset() -> None:
    machine = active_machine()
    machine.reset()
    assert machine.state == ModeState()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"dt_s": 0.0}, "dt_s"),
        ({"arm_cycles": 0}, "arm_cycles >= 1"),
        ({"speed_hysteresis_mps": 11.0}, "hysteresis"),
    ],
)
def test_configuration_errors(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ModeError, match=message):
        ModeConfig(**changes)  # type: ignore[arg-type]


# --- properties --------------------------------------------------------------------------

statuses = st.sampled_from(list(InputStatus))
cycle_inputs = st.builds(
    ModeInputs,
    enabled=st.just(True) | st.booleans(),
    camera=statuses | st.just(InputStatus.VALID),
    speed=statuses | st.just(InputStatus.VALID),
    steering=st.just(InputStatus.VALID) | statuses,
    actuator=st.just(InputStatus.VALID) | statuses,
    speed_mps=st.floats(10.0, 40.0) | st.just(25.0),
    command_rad=st.floats(-0.2, 0.2) | st.sampled_from([0.0, math.nan, math.inf, 1.0, -1.0]),
    internal_fault=st.just(False) | st.booleans(),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(cycle_inputs, st.integers(1, 40)), min_size=1, max_size=40))
def test_random_sequences_never_make_the_output_jump(
    segments: list[tuple[ModeInputs, int]],
) -> None:
    """Whatever the inputs, cycle after cycle: the output moves at most one rate-limited step,
    stays within the authority unless unwinding, is nonzero only in ACTIVE or while fading,
    and the law is reset exactly when ACTIVE is entered."""
    machine = ModeMachine()
    previous_out, previous_mode = 0.0, Mode.OFF
    for inputs, repeat in segments:
        speed = inputs.speed_mps if inputs.speed is InputStatus.VALID else math.nan
        for _ in range(repeat):
            out = machine.step(inputs)
            assert math.isfinite(out.correction_rad)
            assert abs(out.correction_rad - previous_out) <= max_rate_rad_s(speed) * DT + EPS
            assert abs(out.correction_rad) <= max_angle_rad(speed) + EPS or abs(
                out.correction_rad
            ) < abs(previous_out)
            if out.mode is not Mode.ACTIVE:
                assert abs(out.correction_rad) <= abs(previous_out)
            assert out.reset_law is (out.mode is Mode.ACTIVE and previous_mode is not Mode.ACTIVE)
            if out.mode is Mode.ACTIVE and previous_mode is not Mode.ACTIVE:
                assert previous_mode is Mode.STANDBY
            previous_out, previous_mode = out.correction_rad, out.mode


@settings(max_examples=200, deadline=None)
@given(
    mode=st.sampled_from(list(Mode)),
    previous=st.floats(-0.05, 0.05),
    wheel=st.floats(-0.05, 0.05),
    request=st.floats(-0.05, 0.05),
)
def test_an_actuator_that_let_go_is_the_output_rule_s_start(
    mode: Mode, previous: float, wheel: float, request: float
) -> None:
    """Told the wheel (the actuator's commands timed out, and it let go on its own), every
    mode's output moves by at most one rate step from the wheel taken between zero and the
    last output, and a fade never goes back above it: a gateway back from a stall neither
    re-applies what the actuator dropped nor steps up to it at once; and no report of the
    wheel can take the output farther from zero than the last output, or past zero."""
    start = min(max(wheel, min(0.0, previous)), max(0.0, previous))
    before = ModeState(mode=mode, valid_cycles=CFG.arm_cycles, output_rad=previous)
    _, out = step(before, replace(GOOD, command_rad=request, wheel_rad=wheel))
    step_max = max_rate_rad_s(25.0) * DT
    assert abs(out.correction_rad - start) <= step_max + EPS
    if out.mode is not Mode.ACTIVE or out.reset_law:
        assert abs(out.correction_rad) <= abs(start)
    assert abs(out.correction_rad) <= abs(previous) + step_max + EPS


def test_a_fault_after_a_stall_does_not_take_the_wheel_up_again() -> None:
    """FAULT while the gateway's last output was 1 deg, the actuator at 0 after its timeout:
    the output is 0 at once, and GWC_Active 0 (nothing to fade)."""
    before = ModeState(mode=Mode.ACTIVE, output_rad=math.radians(1.0))
    _, out = step(before, replace(GOOD, internal_fault=True, wheel_rad=0.0))
    assert (out.mode, out.correction_rad, out.active) == (Mode.FAULT, 0.0, False)
    _, following = step(before, replace(GOOD, internal_fault=True))  # actuator following
    assert following.correction_rad == pytest.approx(math.radians(1.0) - max_rate_rad_s(25.0) * DT)


def test_a_long_random_walk_visits_every_mode_within_the_limits() -> None:
    """A seeded walk biased toward good inputs, so that ACTIVE is reached and left often."""
    import random

    rng = random.Random(9)
    machine = ModeMachine()
    seen: set[Mode] = set()
    previous = 0.0
    inputs = GOOD
    for _ in range(50_000):
        if rng.random() < 0.02:  # change the situation now and then, mostly back to good
            roll = rng.random()
            inputs = replace(
                GOOD,
                speed_mps=rng.uniform(12.0, 38.0) if roll < 0.9 else 25.0,
                camera=MISSING if 0.9 <= roll < 0.94 else InputStatus.VALID,
                actuator=IMPLAUSIBLE if 0.94 <= roll < 0.96 else InputStatus.VALID,
                internal_fault=0.96 <= roll < 0.965,
                enabled=not 0.965 <= roll < 0.975,
                command_rad=math.nan if 0.975 <= roll < 0.98 else rng.uniform(-0.2, 0.2),
            )
        out = machine.step(inputs)
        seen.add(out.mode)
        speed = inputs.speed_mps if inputs.speed is InputStatus.VALID else math.nan
        assert abs(out.correction_rad - previous) <= max_rate_rad_s(speed) * DT + EPS
        previous = out.correction_rad
    assert seen == set(Mode)


def test_the_safety_note_carries_the_generated_table() -> None:
    from pathlib import Path

    note = Path(__file__).parent.parent / "docs" / "safety.md"
    assert transition_table_markdown() in note.read_text()


def test_sweep_every_mode_speed_previous_output_and_request() -> None:
    """opendbc's habit: one step from every mode, at every speed, from a grid of previous
    outputs, for a grid of requests and input situations: never out of the limits."""
    import itertools

    speeds = [0.0, 5.0, 10.0, 14.9, 15.0, 20.0, 25.0, 30.0, 35.0, 35.1, 50.0, 70.0]
    requests = [0.0, 1e-6, -1e-6, 0.01, -0.01, 0.05, -0.05, 1.0, -1.0, math.inf, math.nan]
    situations = [
        GOOD,
        replace(GOOD, camera=MISSING),
        replace(GOOD, speed=IMPLAUSIBLE),
        replace(GOOD, internal_fault=True),
        replace(GOOD, enabled=False),
    ]
    checked = 0
    for mode, speed, situation in itertools.product(Mode, speeds, situations):
        authority = max_angle_rad(speed)
        limit_speed = speed if situation.speed is InputStatus.VALID else math.nan
        step_max = max_rate_rad_s(limit_speed) * DT
        for fraction, request in itertools.product([-1.0, -0.5, 0.0, 0.3, 1.0], requests):
            previous = fraction * min(authority, max_angle_rad(limit_speed))
            before = ModeState(mode=mode, valid_cycles=CFG.arm_cycles, output_rad=previous)
            inputs = replace(situation, speed_mps=speed, command_rad=request)
            _, out = step(before, inputs)
            assert abs(out.correction_rad - previous) <= step_max + EPS
            assert abs(out.correction_rad) <= authority + EPS
            if out.mode is not Mode.ACTIVE or out.reset_law:
                assert abs(out.correction_rad) <= abs(previous)
            checked += 1
    assert checked == len(Mode) * len(speeds) * len(situations) * 5 * len(requests)


# --- the batch machine: the same table on arrays ------------------------------------------

_STATUS = st.sampled_from(list(InputStatus))
_CYCLE_INPUTS = st.builds(
    ModeInputs,
    enabled=st.booleans(),
    camera=_STATUS,
    speed=_STATUS,
    steering=_STATUS,
    actuator=_STATUS,
    speed_mps=st.sampled_from([10.0, 14.9, 15.0, 15.3, 20.0, 25.0, 34.7, 35.0, 40.0, math.nan]),
    command_rad=st.one_of(st.floats(-0.2, 0.2), st.sampled_from([0.0, 0.0, math.nan, math.inf])),
    internal_fault=st.just(False),
    wheel_rad=st.one_of(st.none(), st.none(), st.floats(-0.1, 0.1), st.just(math.nan)),
)


def _weighted_inputs() -> st.SearchStrategy[ModeInputs]:
    """Mostly good cycles (so ACTIVE is reached and left), some random ones."""
    good = st.builds(
        lambda c, u: replace(GOOD, command_rad=c, speed_mps=u),
        st.floats(-0.1, 0.1),
        st.sampled_from([15.2, 25.0, 34.9]),
    )
    return st.one_of(good, good, good, good, _CYCLE_INPUTS, st.builds(
        lambda i: replace(i, internal_fault=True), _CYCLE_INPUTS
    ))  # fmt: skip


def _segments() -> st.SearchStrategy[list[ModeInputs]]:
    """150 cycles made of runs of 1..40 equal cycles: long enough to arm, correct, lose an
    input while the output is large, and come back while it is still fading."""
    runs = st.lists(st.tuples(_weighted_inputs(), st.integers(1, 40)), min_size=1, max_size=30)
    return runs.map(lambda rs: ([i for i, count in rs for _ in range(count)] + [GOOD] * 150)[:150])


#: arm, correct until the output is large, lose the camera briefly, come back while fading
_FADE_THEN_RETURN: Final = (
    [GOOD] * 20
    + [replace(GOOD, command_rad=0.1)] * 60
    + [replace(GOOD, camera=MISSING)] * 5
    + [replace(GOOD, command_rad=0.1)] * 65
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_segments(), min_size=3, max_size=3))
@example([_FADE_THEN_RETURN, [GOOD] * 150, _FADE_THEN_RETURN[::-1]])
def test_the_batch_machine_follows_the_scalar_machine_vehicle_by_vehicle(
    sequences: list[list[ModeInputs]],
) -> None:
    n = len(sequences)
    batch = modes.BatchModeMachine(n)
    machines = [ModeMachine() for _ in range(n)]
    for k in range(len(sequences[0])):
        cycle = [seq[k] for seq in sequences]
        want = [m.step(i) for m, i in zip(machines, cycle, strict=True)]

        def column(name: str, dtype: object, rows: list[ModeInputs] = cycle) -> object:
            return np.array([getattr(i, name) for i in rows], dtype=dtype)

        inputs = modes.BatchModeInputs(
            enabled=column("enabled", bool),
            camera=column("camera", np.int64),
            speed=column("speed", np.int64),
            steering=column("steering", np.int64),
            actuator=column("actuator", np.int64),
            speed_mps=column("speed_mps", float),
            command_rad=column("command_rad", float),
            internal_fault=column("internal_fault", bool),
            wheel_rad=column("wheel_rad", float),
        )  # type: ignore[arg-type]
        correction, active, reset_law, limited = batch.step(inputs)
        for i, w in enumerate(want):
            assert (Mode(int(batch.mode[i])), Reason(int(batch.reason[i]))) == (w.mode, w.reason)
            assert correction[i] == w.correction_rad
            assert (active[i], reset_law[i], limited[i]) == (w.active, w.reset_law, w.limited)
