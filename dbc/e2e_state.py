"""The AUTOSAR E2E receiver state machine (``E2E_SM``): is an input channel trustworthy?

:mod:`dbc.e2e` checks one reception; this module builds a state out of the last few checks, as
the AUTOSAR E2E Library's state machine does (SWS E2ELibrary / PRS E2EProtocol: ``E2E_SMCheck``,
SWS_E2E_00340/00345; ``E2E_SMAddStatus``, SWS_E2E_00466; configuration
``E2E_SMConfigType``, SWS_E2E_00342, with the separate window sizes of R19-11 and later). It
is fed one profile-independent status (``E2E_PCheckStatusType``, SWS_E2E_00347) per reception
cycle of the message: once per *that message's* cycle time (10 ms for SteeringAngle, 40 ms
for CameraLane), NONEWDATA for a cycle in which nothing came. Pure: no clock, no I/O.

Transitions (``OkCount``/``ErrorCount`` are the number of OK/ERROR statuses among the last
``WindowSize<state>`` statuses, counted after adding the new one; REPEATED, WRONGSEQUENCE and
NONEWDATA count as neither, so they dilute the OKs)::

    from     condition (after E2E_SMAddStatus)                                       to
    -------  ----------------------------------------------------------------------  -------
    NODATA   status is neither ERROR nor NONEWDATA (not added to the window)        INIT
    NODATA   otherwise                                                               NODATA
    INIT     ErrorCount <= MaxErrorStateInit and OkCount >= MinOkStateInit          VALID
    INIT     ErrorCount > MaxErrorStateInit                                          INVALID
    INIT     otherwise                                                               INIT
    VALID    ErrorCount <= MaxErrorStateValid and OkCount >= MinOkStateValid        VALID
    VALID    otherwise                                                               INVALID
    INVALID  ErrorCount <= MaxErrorStateInvalid and OkCount >= MinOkStateInvalid    VALID
    INVALID  otherwise                                                               INVALID
    any      reset() (E2E_SMCheckInit)                                               NODATA

On a transition into INVALID the window is cleared when ``clear_to_invalid`` is set
(``ClearToInvalid``), so recovery is counted from scratch; on any other change of state only
the statuses the old state's window held are kept (``E2E_SMClearRemainingStatus``), so a
larger window does not count older history.

Our choice of parameters (:data:`DEFAULT_SM_CONFIG`), per input message:

=======================  =====  ============================================================
parameter                value  why
=======================  =====  ============================================================
WindowSizeInit           3      start-up judged on the first three cycles
MinOkStateInit           3      three consecutive good frames before an input is used
MaxErrorStateInit        0      any CRC or length error at start-up: INVALID
WindowSizeValid          5      judged over the last five cycles (50 ms of SteeringAngle,
                                200 ms of CameraLane)
MinOkStateValid          3      at most two of the last five cycles bad or missing: the
                                same tolerance as the gateway's 3-cycle timeout
                                (``gateway/inputs.py``), so three missing frames in a row
                                end VALID in the third cycle
MaxErrorStateValid       1      a second corrupted frame within five cycles ends VALID
WindowSizeInvalid        5      recovery judged over five cycles
MinOkStateInvalid        5      recovery needs five consecutive good frames
MaxErrorStateInvalid     0      and no corrupted frame among them
ClearToInvalid           True   recovery counts only frames after the failure
=======================  =====  ============================================================

The per-frame checker's statuses map as ``E2E_P02MapStatusToSM`` maps profile 2's
(:func:`profile_status`): OK -> OK, REPEATED -> REPEATED, WRONG_SEQUENCE -> WRONGSEQUENCE,
CRC_ERROR and LENGTH_ERROR -> ERROR, NO_NEW_DATA -> NONEWDATA.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Final

from dbc.e2e import E2EStatus

__all__ = [
    "DEFAULT_SM_CONFIG",
    "E2EStateMachine",
    "E2EStateMachineConfig",
    "E2EStateMachineError",
    "ProfileStatus",
    "SMState",
    "profile_status",
]


class E2EStateMachineError(ValueError):
    """A state machine configuration that AUTOSAR's constraints rule out."""


class ProfileStatus(IntEnum):
    """``E2E_PCheckStatusType`` (SWS_E2E_00347), with AUTOSAR's values."""

    OK = 0x00
    REPEATED = 0x01
    WRONGSEQUENCE = 0x02
    ERROR = 0x03
    NOTAVAILABLE = 0x04  #: an empty slot of the window; never passed in
    NONEWDATA = 0x05


class SMState(IntEnum):
    """``E2E_SMStateType`` (SWS_E2E_00344), with AUTOSAR's values."""

    VALID = 0x00
    DEINIT = 0x01  #: before E2E_SMCheckInit; a constructed machine is never in it
    NODATA = 0x02
    INIT = 0x03
    INVALID = 0x04


_PROFILE_STATUS: Final[dict[E2EStatus, ProfileStatus]] = {
    E2EStatus.OK: ProfileStatus.OK,
    E2EStatus.REPEATED: ProfileStatus.REPEATED,
    E2EStatus.WRONG_SEQUENCE: ProfileStatus.WRONGSEQUENCE,
    E2EStatus.CRC_ERROR: ProfileStatus.ERROR,
    E2EStatus.LENGTH_ERROR: ProfileStatus.ERROR,
    E2EStatus.NO_NEW_DATA: ProfileStatus.NONEWDATA,
}


def profile_status(status: E2EStatus) -> ProfileStatus:
    """Map a :class:`dbc.e2e.E2EStatus` to the state machine's input (cf. E2E_P02MapStatusToSM).

    >>> profile_status(E2EStatus.CRC_ERROR).name
    'ERROR'
    """
    return _PROFILE_STATUS[status]


@dataclass(frozen=True, slots=True)
class E2EStateMachineConfig:
    """``E2E_SMConfigType`` (SWS_E2E_00342); the names are AUTOSAR's, in snake case.

    Raises
    ------
    E2EStateMachineError
        Unless every window is >= 1, every MinOk >= 1, every MaxError >= 0, each threshold
        fits its state's window (one the window cannot reach makes a dead state), and
        MinOkStateValid <= MinOkStateInit, MinOkStateInvalid (else VALID, entered with
        only the OKs the old window held, falls to INVALID at the next check).
    """

    window_size_init: int = 3
    min_ok_state_init: int = 3
    max_error_state_init: int = 0
    window_size_valid: int = 5
    min_ok_state_valid: int = 3
    max_error_state_valid: int = 1
    window_size_invalid: int = 5
    min_ok_state_invalid: int = 5
    max_error_state_invalid: int = 0
    clear_to_invalid: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "clear_to_invalid":
                continue
            lowest = 0 if f.name.startswith("max_error") else 1
            if not isinstance(value, int) or value < lowest:
                raise E2EStateMachineError(f"expected {f.name} >= {lowest}, but got {value!r}")
        for state in ("init", "valid", "invalid"):
            window = getattr(self, f"window_size_{state}")
            for name in (f"min_ok_state_{state}", f"max_error_state_{state}"):
                value = getattr(self, name)
                if value > window:
                    raise E2EStateMachineError(
                        f"expected {name} <= window_size_{state} = {window}, but got {value}"
                    )
        for entry in ("init", "invalid"):
            min_ok_entry = getattr(self, f"min_ok_state_{entry}")
            if self.min_ok_state_valid > min_ok_entry:
                raise E2EStateMachineError(
                    f"expected min_ok_state_valid <= min_ok_state_{entry} = {min_ok_entry}, "
                    f"but got {self.min_ok_state_valid}"
                )

    def window_size(self, state: SMState) -> int:
        """The window of a state (NODATA and DEINIT use the init window)."""
        if state is SMState.VALID:
            return self.window_size_valid
        if state is SMState.INVALID:
            return self.window_size_invalid
        return self.window_size_init


#: the parameters this project uses for every input (see the module docstring)
DEFAULT_SM_CONFIG: Final = E2EStateMachineConfig()


class E2EStateMachine:
    """One receiver's ``E2E_SMCheckStateType`` and ``E2E_SMCheck``.

    >>> sm = E2EStateMachine()
    >>> [sm.check(s).name for s in [ProfileStatus.OK] * 4]
    ['INIT', 'INIT', 'INIT', 'VALID']
    >>> [sm.check(ProfileStatus.NONEWDATA).name for _ in range(3)]
    ['VALID', 'VALID', 'INVALID']
    """

    __slots__ = (
        "_codes",
        "_codes_full",
        "_errors",
        "_full",
        "_held",
        "_largest",
        "_oks",
        "config",
        "error_count",
        "ok_count",
        "state",
    )

    def __init__(self, config: E2EStateMachineConfig = DEFAULT_SM_CONFIG) -> None:
        self.config = config
        largest = max(config.window_size_init, config.window_size_valid, config.window_size_invalid)
        # The window as bits, newest at bit 0: one bit a status in ``_oks`` (it was OK) and
        # ``_errors`` (it was ERROR), so a count is a popcount; and three bits a status in
        # ``_codes`` (its ProfileStatus), for :attr:`window`. ``_held``: how many it holds.
        self._largest = largest
        self._full = (1 << largest) - 1
        self._codes_full = (1 << 3 * largest) - 1
        self._held = 0
        self._oks = self._errors = self._codes = 0
        self.state = SMState.NODATA
        self.ok_count = 0  #: OKs in the current window after the last check
        self.error_count = 0  #: ERRORs in the current window after the last check

    @property
    def window_capacity(self) -> int:
        """A number of equal statuses after which more of them change nothing: every window
        filled once over (a caller that missed many cycles feeds at most this many)."""
        c = self.config
        return c.window_size_init + c.window_size_valid + c.window_size_invalid

    @property
    def valid(self) -> bool:
        """True in VALID: the input's data may be used."""
        return self.state is SMState.VALID

    @property
    def window(self) -> tuple[ProfileStatus, ...]:
        """The statuses the current state's window holds, oldest first."""
        size = min(self.config.window_size(self.state), self._held)
        codes = self._codes
        return tuple(ProfileStatus((codes >> 3 * i) & 7) for i in reversed(range(size)))

    def reset(self) -> None:
        """``E2E_SMCheckInit``: empty window, NODATA."""
        self._keep(0)
        self.ok_count = self.error_count = 0
        self.state = SMState.NODATA

    def check_e2e(self, status: E2EStatus) -> SMState:
        """:meth:`check` with a per-frame status of :class:`dbc.e2e.E2EReceiver`."""
        return self.check(_PROFILE_STATUS[status])

    def check(self, status: ProfileStatus) -> SMState:
        """``E2E_SMCheck`` with this cycle's profile status; returns the new state.

        Raises
        ------
        E2EStateMachineError
            For NOTAVAILABLE, which marks empty window slots and is no reception status.
        """
        if status is ProfileStatus.NOTAVAILABLE:
            raise E2EStateMachineError(
                "expected a reception status (OK, REPEATED, WRONGSEQUENCE, ERROR, NONEWDATA), "
                "but got NOTAVAILABLE"
            )
        cfg = self.config
        state = self.state
        if state is SMState.NODATA:
            if status is not ProfileStatus.ERROR and status is not ProfileStatus.NONEWDATA:
                self._enter(SMState.INIT)
            return self.state
        self._add(status, cfg.window_size(state))
        ok, errors = self.ok_count, self.error_count
        if state is SMState.INIT:
            if errors <= cfg.max_error_state_init and ok >= cfg.min_ok_state_init:
                self._enter(SMState.VALID)
            elif errors > cfg.max_error_state_init:
                self._enter(SMState.INVALID)
        elif state is SMState.VALID:
            if not (errors <= cfg.max_error_state_valid and ok >= cfg.min_ok_state_valid):
                self._enter(SMState.INVALID)
        elif errors <= cfg.max_error_state_invalid and ok >= cfg.min_ok_state_invalid:
            self._enter(SMState.VALID)
        return self.state

    def _add(self, status: ProfileStatus, size: int) -> None:
        """``E2E_SMAddStatus``: push, then count over the current state's window."""
        full = self._full
        self._oks = ((self._oks << 1) | (status is ProfileStatus.OK)) & full
        self._errors = ((self._errors << 1) | (status is ProfileStatus.ERROR)) & full
        self._codes = ((self._codes << 3) | status) & self._codes_full
        self._held = min(self._held + 1, self._largest)
        window = (1 << size) - 1
        self.ok_count = (self._oks & window).bit_count()
        self.error_count = (self._errors & window).bit_count()

    def _keep(self, newest: int) -> None:
        """Drop all but the ``newest`` statuses of the window."""
        if self._held > newest:
            self._held = newest
            self._oks &= (1 << newest) - 1
            self._errors &= (1 << newest) - 1
            self._codes &= (1 << 3 * newest) - 1

    def _enter(self, new: SMState) -> None:
        if new is SMState.INVALID and self.config.clear_to_invalid:
            self._keep(0)
            self.ok_count = self.error_count = 0
        else:  # E2E_SMClearRemainingStatus: keep only what the old window held
            self._keep(self.config.window_size(self.state))
        self.state = new
