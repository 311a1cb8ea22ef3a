"""The deadline supervision of the gateway's cycle (gateway/deadlines.py)."""

from __future__ import annotations

import doctest

import pytest
from hypothesis import given
from hypothesis import strategies as st

import gateway.deadlines
from gateway.deadlines import MAX_MISSED, WINDOW_CYCLES, DeadlineMonitor


def test_doctests() -> None:
    assert doctest.testmod(gateway.deadlines).failed == 0


@given(
    waits=st.lists(st.integers(0, 40), max_size=200),
    window=st.integers(1, 60),
    data=st.data(),
)
def test_it_counts_the_skipped_cycles_of_the_last_window_of_the_grid(
    waits: list[int], window: int, data: st.DataObject
) -> None:
    """Against the grid written out: per wait, one cycle run (0), then one 1 a skipped one."""
    max_missed = data.draw(st.integers(0, window - 1))
    monitor = DeadlineMonitor(window, max_missed)
    grid: list[int] = []
    for missed in waits:
        monitor.record(missed)
        grid += [0] + [1] * missed
        in_window = sum(grid[-window:])
        assert monitor.missed_in_window == in_window
        assert monitor.faulted is (in_window > max_missed)


def test_the_defaults_allow_a_200_ms_stall_and_not_more() -> None:
    monitor = DeadlineMonitor()
    assert (WINDOW_CYCLES, MAX_MISSED) == (100, 20)
    monitor.record(MAX_MISSED)
    assert not monitor.faulted
    monitor.record(1)
    assert monitor.faulted
    monitor.reset()
    assert not monitor.faulted and monitor.missed_in_window == 0


def test_a_steady_one_in_five_is_no_fault_and_one_in_four_is() -> None:
    every_fifth, every_fourth = DeadlineMonitor(), DeadlineMonitor()
    for _ in range(1000):  # 4 cycles run, 1 skipped; 3 run, 1 skipped
        for missed in (0, 0, 0, 1):
            every_fifth.record(missed)
        for missed in (0, 0, 1):
            every_fourth.record(missed)
        assert not every_fifth.faulted
    assert every_fourth.faulted


@pytest.mark.parametrize(
    ("window", "max_missed", "match"),
    [
        (0, 0, "1 <= window_cycles <= 10000"),
        (10**22, 20, "1 <= window_cycles <= 10000"),  # OverflowError once, in --deadline-fault
        (10, 10, "max_missed < window_cycles"),
        (10, -1, "0 <="),
    ],
)
def test_bad_settings_are_refused(window: int, max_missed: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DeadlineMonitor(window, max_missed)


def test_a_negative_count_is_refused() -> None:
    with pytest.raises(ValueError, match="missed >= 0"):
        DeadlineMonitor().record(-1)
