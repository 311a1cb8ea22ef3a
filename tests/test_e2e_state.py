"""dbc/e2e_state.py: every transition of the AUTOSAR E2E state machine and its windows."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.e2e import E2EReceiver, E2EStatus
from dbc.e2e_state import (
    DEFAULT_SM_CONFIG,
    E2EStateMachine,
    E2EStateMachineConfig,
    E2EStateMachineError,
    ProfileStatus,
    SMState,
    profile_status,
)

OK, REP, SEQ, ERR, NND = (
    ProfileStatus.OK,
    ProfileStatus.REPEATED,
    ProfileStatus.WRONGSEQUENCE,
    ProfileStatus.ERROR,
    ProfileStatus.NONEWDATA,
)
RECEPTIONS = [OK, REP, SEQ, ERR, NND]


def run(statuses: list[ProfileStatus], sm: E2EStateMachine | None = None) -> list[str]:
    sm = E2EStateMachine() if sm is None else sm
    return [sm.check(s).name for s in statuses]


def valid_machine() -> E2EStateMachine:
    sm = E2EStateMachine()
    run([OK] * 4, sm)
    assert sm.state is SMState.VALID
    return sm


def invalid_machine() -> E2EStateMachine:
    sm = valid_machine()
    run([ERR, ERR], sm)
    assert sm.state is SMState.INVALID
    return sm


# --- NODATA ------------------------------------------------------------------------------


def test_a_new_machine_has_no_data() -> None:
    sm = E2EStateMachine()
    assert sm.state is SMState.NODATA and not sm.valid and sm.window == ()


@pytest.mark.parametrize("status", [ERR, NND])
def test_nodata_stays_on_error_or_nothing(status: ProfileStatus) -> None:
    assert run([status] * 20) == ["NODATA"] * 20


@pytest.mark.parametrize("status", [OK, REP, SEQ])
def test_nodata_goes_to_init_on_any_reception_and_does_not_count_it(
    status: ProfileStatus,
) -> None:
    sm = E2EStateMachine()
    assert sm.check(status) is SMState.INIT
    assert sm.window == () and sm.ok_count == 0


# --- INIT --------------------------------------------------------------------------------


def test_init_to_valid_after_min_ok_state_init_oks() -> None:
    assert run([OK] * 4) == ["INIT", "INIT", "INIT", "VALID"]


@pytest.mark.parametrize("status", [REP, SEQ, NND])
def test_init_stays_while_oks_are_missing(status: ProfileStatus) -> None:
    # REPEATED, WRONGSEQUENCE and NONEWDATA count as neither OK nor ERROR
    assert run([OK, OK, status, OK, OK]) == ["INIT", "INIT", "INIT", "INIT", "INIT"]
    assert run([OK, OK, status, OK, OK, OK])[-1] == "VALID"


def test_init_to_invalid_on_more_than_max_error_state_init_errors() -> None:
    assert run([OK, OK, ERR]) == ["INIT", "INIT", "INVALID"]


def test_init_tolerates_errors_up_to_its_maximum() -> None:
    cfg = E2EStateMachineConfig(window_size_init=4, min_ok_state_init=3, max_error_state_init=1)
    sm = E2EStateMachine(cfg)
    assert run([OK, ERR, OK, OK, OK], sm) == ["INIT", "INIT", "INIT", "INIT", "VALID"]
    assert run([OK, ERR, ERR], E2EStateMachine(cfg)) == ["INIT", "INIT", "INVALID"]


# --- VALID -------------------------------------------------------------------------------


def test_valid_stays_on_good_frames() -> None:
    assert run([OK] * 50, valid_machine()) == ["VALID"] * 50


def test_valid_tolerates_two_missing_frames_and_ends_on_the_third() -> None:
    sm = valid_machine()
    assert run([NND, NND, OK], sm) == ["VALID"] * 3
    assert run([OK, OK, NND, NND, NND], valid_machine()) == [
        "VALID",
        "VALID",
        "VALID",
        "VALID",
        "INVALID",
    ]


def test_valid_tolerates_one_error_and_ends_on_the_second_within_the_window() -> None:
    assert run([ERR, OK, OK, OK, OK, ERR], valid_machine()) == ["VALID"] * 6  # 5 apart
    assert run([ERR, OK, OK, ERR], valid_machine()) == ["VALID", "VALID", "VALID", "INVALID"]


@pytest.mark.parametrize("status", [REP, SEQ])
def test_valid_ends_on_repeated_or_out_of_sequence_frames(status: ProfileStatus) -> None:
    # a frozen sender (REPEATED) or a jumping counter is as bad as a missing frame
    assert run([status] * 3, valid_machine()) == ["VALID", "VALID", "INVALID"]


# --- INVALID -----------------------------------------------------------------------------


def test_invalid_needs_min_ok_state_invalid_consecutive_oks() -> None:
    assert run([OK] * 5, invalid_machine()) == ["INVALID"] * 4 + ["VALID"]


@pytest.mark.parametrize("status", [REP, SEQ, NND, ERR])
def test_invalid_restarts_counting_after_any_bad_cycle(status: ProfileStatus) -> None:
    sm = invalid_machine()
    assert run([OK] * 4 + [status] + [OK] * 4, sm) == ["INVALID"] * 9
    assert sm.check(OK) is SMState.VALID


def test_clear_to_invalid_forgets_the_oks_before_the_failure() -> None:
    sm = valid_machine()
    run([OK, OK, OK, ERR, ERR], sm)
    assert sm.state is SMState.INVALID and sm.window == () and sm.ok_count == 0


def test_without_clear_to_invalid_the_history_counts() -> None:
    cfg = E2EStateMachineConfig(min_ok_state_invalid=3, clear_to_invalid=False)
    sm = E2EStateMachine(cfg)
    run([OK] * 4, sm)
    run([OK, ERR, ERR], sm)
    assert sm.state is SMState.INVALID and sm.window == (OK, OK, OK, ERR, ERR)[-5:]
    # MinOkStateInvalid = 3 OKs come after three cycles, but the errors must first leave the
    # 5-wide window before MaxErrorStateInvalid = 0 holds
    assert run([OK] * 5, sm) == ["INVALID"] * 4 + ["VALID"]


# --- windows -----------------------------------------------------------------------------


def test_the_window_follows_the_state() -> None:
    sm = E2EStateMachine()
    run([OK] * 4, sm)  # VALID: INIT's three OKs kept (E2E_SMClearRemainingStatus)
    assert sm.window == (OK, OK, OK)
    run([NND] * 3, sm)
    assert sm.state is SMState.INVALID and len(sm.window) == 0  # cleared to invalid
    run([OK, REP, OK, OK, OK, OK, SEQ], sm)
    assert len(sm.window) == DEFAULT_SM_CONFIG.window_size_invalid


def test_a_larger_valid_window_does_not_count_errors_from_before_init_ended() -> None:
    cfg = E2EStateMachineConfig(
        window_size_init=2,
        min_ok_state_init=2,
        max_error_state_init=1,
        window_size_valid=6,
        min_ok_state_valid=2,
        max_error_state_valid=0,
    )
    sm = E2EStateMachine(cfg)
    run([OK, OK, ERR, OK, OK], sm)  # the ERR leaves INIT's 2-wide window before VALID
    assert sm.state is SMState.VALID and sm.window == (OK, OK)
    # had the ERR been carried into the 6-wide window, MaxErrorStateValid = 0 would end VALID
    assert run([OK, OK, OK], sm) == ["VALID"] * 3


def test_counts_are_over_the_current_window_only() -> None:
    sm = valid_machine()
    run([ERR, OK, OK, OK, OK, OK, OK], sm)
    assert sm.error_count == 0 and sm.ok_count == 5


def test_reset_is_check_init() -> None:
    sm = valid_machine()
    sm.reset()
    assert sm.state is SMState.NODATA and sm.window == () and sm.ok_count == sm.error_count == 0


def test_notavailable_is_not_a_reception_status() -> None:
    with pytest.raises(E2EStateMachineError, match="NOTAVAILABLE"):
        E2EStateMachine().check(ProfileStatus.NOTAVAILABLE)


# --- the per-frame checker's statuses ----------------------------------------------------


def test_every_e2e_status_maps() -> None:
    assert {s: profile_status(s) for s in E2EStatus} == {
        E2EStatus.OK: OK,
        E2EStatus.REPEATED: REP,
        E2EStatus.WRONG_SEQUENCE: SEQ,
        E2EStatus.CRC_ERROR: ERR,
        E2EStatus.LENGTH_ERROR: ERR,
        E2EStatus.NO_NEW_DATA: NND,
    }


def test_fed_by_the_per_frame_receiver() -> None:
    from types import SimpleNamespace as Rx

    receiver, sm = E2EReceiver(), E2EStateMachine()
    frames = [Rx(counter=c % 16, crc_ok=True, length_ok=True) for c in range(10)]
    states = [sm.check_e2e(receiver.check(f)) for f in frames]
    assert states[:4] == [SMState.INIT] * 3 + [SMState.VALID]
    frozen = Rx(counter=9, crc_ok=True, length_ok=True)  # a sender stuck on one counter
    assert [sm.check_e2e(receiver.check(frozen)) for _ in range(3)][-1] is SMState.INVALID


# --- configuration -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"window_size_valid": 0}, "window_size_valid >= 1"),
        ({"min_ok_state_init": 0}, "min_ok_state_init >= 1"),
        ({"max_error_state_valid": -1}, "max_error_state_valid >= 0"),
        ({"min_ok_state_valid": 6}, "min_ok_state_valid <= window_size_valid = 5"),
        ({"max_error_state_invalid": 6}, "max_error_state_invalid <= window_size_invalid"),
        ({"window_size_init": 2}, "min_ok_state_init <= window_size_init = 2"),
        ({"min_ok_state_valid": 4, "max_error_state_valid": 0}, "min_ok_state_valid <= "),
    ],
)
def test_configuration_constraints(changes: dict[str, int], message: str) -> None:
    with pytest.raises(E2EStateMachineError, match=message):
        E2EStateMachineConfig(**changes)  # type: ignore[arg-type]


# --- properties --------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(RECEPTIONS), max_size=120))
def test_valid_only_with_enough_recent_oks(statuses: list[ProfileStatus]) -> None:
    """Whatever the sequence: VALID holds only within its error budget, recovery takes five
    consecutive OKs, and an
    input never becomes VALID without at least MinOkStateInit OKs since the last reset."""
    sm = E2EStateMachine()
    seen_ok = 0
    for status in statuses:
        previous = sm.state
        state = sm.check(status)
        seen_ok += status is OK
        if state is SMState.VALID:
            assert seen_ok >= DEFAULT_SM_CONFIG.min_ok_state_init
            assert sm.error_count <= max(
                DEFAULT_SM_CONFIG.max_error_state_valid, DEFAULT_SM_CONFIG.max_error_state_init
            )
        if previous is SMState.INVALID and state is SMState.VALID:
            assert sm.window[-5:] == (OK,) * 5  # five consecutive OKs
        if previous is SMState.VALID:
            assert state in (SMState.VALID, SMState.INVALID)
        assert len(sm.window) <= DEFAULT_SM_CONFIG.window_size(sm.state)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(RECEPTIONS), max_size=60), st.integers(3, 40))
def test_three_missing_cycles_always_end_valid(prefix: list[ProfileStatus], n: int) -> None:
    sm = E2EStateMachine()
    run(prefix, sm)
    states = run([NND] * n, sm)
    assert "VALID" not in states[2:]


@pytest.mark.parametrize(
    "lead",
    [
        [],
        [ProfileStatus.OK] * 4,
        [ProfileStatus.OK] * 2,
        [ProfileStatus.OK] * 4 + [ProfileStatus.ERROR] * 2,
    ],
)
def test_more_nonewdata_than_the_window_capacity_change_nothing(lead: list[ProfileStatus]) -> None:
    """What lets a receiver that missed many cycles feed only ``window_capacity`` of them."""
    a, b = E2EStateMachine(), E2EStateMachine()
    for status in lead:
        a.check(status)
        b.check(status)
    for _ in range(a.window_capacity):
        a.check(ProfileStatus.NONEWDATA)
    for _ in range(a.window_capacity + 37):
        b.check(ProfileStatus.NONEWDATA)
    assert (a.state, a.window, a.ok_count, a.error_count) == (
        b.state,
        b.window,
        b.ok_count,
        b.error_count,
    )


class _ListMachine:
    """E2E_SMCheck written out with a list as its window: the specification the machine's
    bit-packed window (``_oks``, ``_errors``, ``_codes``) has to agree with."""

    def __init__(self, config: E2EStateMachineConfig) -> None:
        self.config = config
        self.window: list[ProfileStatus] = []
        self.state = SMState.NODATA
        self.ok_count = self.error_count = 0

    def check(self, status: ProfileStatus) -> SMState:
        c = self.config
        if self.state is SMState.NODATA:
            if status not in (ERR, NND):
                self._enter(SMState.INIT)
            return self.state
        self.window.append(status)
        recent = self.window[-c.window_size(self.state) :]
        ok, errors = recent.count(OK), recent.count(ERR)
        self.ok_count, self.error_count = ok, errors
        if self.state is SMState.INIT:
            if errors <= c.max_error_state_init and ok >= c.min_ok_state_init:
                self._enter(SMState.VALID)
            elif errors > c.max_error_state_init:
                self._enter(SMState.INVALID)
        elif self.state is SMState.VALID:
            if not (errors <= c.max_error_state_valid and ok >= c.min_ok_state_valid):
                self._enter(SMState.INVALID)
        elif errors <= c.max_error_state_invalid and ok >= c.min_ok_state_invalid:
            self._enter(SMState.VALID)
        return self.state

    def _enter(self, new: SMState) -> None:
        if new is SMState.INVALID and self.config.clear_to_invalid:
            self.window.clear()
            self.ok_count = self.error_count = 0
        else:
            keep = self.config.window_size(self.state)
            self.window = self.window[-keep:] if keep else []
        self.state = new


@st.composite
def _configs(draw: st.DrawFn) -> E2EStateMachineConfig:
    """Any configuration AUTOSAR's constraints allow (windows up to 12)."""
    sizes = {s: draw(st.integers(1, 12)) for s in ("init", "valid", "invalid")}
    valid_ok = draw(st.integers(1, min(sizes.values())))  # MinOkStateValid <= the others
    fields: dict[str, int | bool] = {"clear_to_invalid": draw(st.booleans())}
    for state, size in sizes.items():
        fields[f"window_size_{state}"] = size
        fields[f"min_ok_state_{state}"] = (
            valid_ok if state == "valid" else draw(st.integers(valid_ok, size))
        )
        fields[f"max_error_state_{state}"] = draw(st.integers(0, size))
    return E2EStateMachineConfig(**fields)  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(_configs(), st.lists(st.sampled_from(RECEPTIONS), max_size=80), st.data())
def test_the_bit_window_is_the_window_written_out(
    config: E2EStateMachineConfig, statuses: list[ProfileStatus], data: st.DataObject
) -> None:
    """Any valid configuration, any receptions, resets between them: the same states, counts
    and window as the machine with its window as a plain list."""
    sm, spec = E2EStateMachine(config), _ListMachine(config)
    for status in statuses:
        if data.draw(st.integers(0, 30)) == 0:
            sm.reset()
            spec = _ListMachine(config)
        assert sm.check(status) is spec.check(status)
        assert (sm.ok_count, sm.error_count) == (spec.ok_count, spec.error_count)
        held = spec.window[-config.window_size(spec.state) :] if spec.window else []
        assert sm.window == tuple(held)
