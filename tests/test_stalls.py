"""An injected stall of the gateway as the lock step's cycles (dbc.lockstep.Stalls), and the
options that give it to each node (``rda gateway --stall``, ``rda vehicle --gateway-stall``)."""

from __future__ import annotations

import doctest

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc.lockstep
from busnode.cli import parse_stall
from dbc.lockstep import Stalls
from tests.cli_util import assert_usage_error, rda


def test_doctests() -> None:
    assert doctest.testmod(dbc.lockstep).failed == 0


@given(
    st.lists(
        st.tuples(st.integers(0, 500), st.integers(1, 60)), min_size=0, max_size=4
    ),
)
def test_a_cycle_is_stalled_exactly_when_its_time_is_in_a_window(
    windows_cycles: list[tuple[int, int]],
) -> None:
    """Windows given in seconds (as a user types them: 6.0-6.3) hold the cycles whose time
    ``k * 0.01`` is in ``[START, END)``, however the decimal rounds in binary."""
    windows_s = [(a / 100, (a + n) / 100) for a, n in windows_cycles]
    stalls = Stalls(windows_s, 0.01)
    expected = {k for a, n in windows_cycles for k in range(a, a + n)}
    assert {k for k in range(600) if stalls.holds(k)} == expected
    assert bool(stalls) is bool(windows_cycles)


@pytest.mark.parametrize(
    ("windows", "period"),
    [([(1.0, 1.0)], 0.01), ([(-0.1, 1.0)], 0.01), ([(1.0, float("inf"))], 0.01),
     ([(1.0, 2.0)], 0.0)],
)  # fmt: skip
def test_bad_windows_are_refused(windows: list[tuple[float, float]], period: float) -> None:
    with pytest.raises(ValueError, match="expected"):
        Stalls(windows, period)


@pytest.mark.parametrize("text", ["6", "6-", "-6", "a-b", "6.3-6.0", "6-6", "nan-7", "1-inf"])
def test_the_option_takes_start_dash_end(text: str) -> None:
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="START-END"):
        parse_stall(text)


def test_the_option_parses_what_node_argv_writes() -> None:
    assert parse_stall(f"{6.0!r}-{6.3!r}") == (6.0, 6.3)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["gateway", "-i", "virtual", "-c", "x", "--clock", "sync", "--stall", "3-2"], "START-END"),
        (["gateway", "-i", "virtual", "-c", "x", "--stall", "1-2"], "needs --clock sync"),
        (["vehicle", "-i", "virtual", "-c", "x", "--gateway-stall", "1-2"], "needs --clock sync"),
        (["run", "--transport", "virtual", "--inject", "gateway-stall@6"], "expected an END"),
        (["run", "--transport", "virtual", "--clock", "wall", "--inject", "gateway-stall@6-7"],
         "--clock sync"),
    ],
)  # fmt: skip
def test_bad_stalls_are_one_line_and_exit_2(argv: list[str], needle: str) -> None:
    assert_usage_error(rda(*argv), needle)
