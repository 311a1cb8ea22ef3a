"""RateKeeper against a FakeClock: no drift, no catch-up bursts, lag counted as data."""

from __future__ import annotations

import random

import pytest

from timing.clock import Clock, FakeClock, MonotonicClock
from timing.ratekeeper import RateKeeper

PERIOD_S = 0.01
T0_S = 1234.5678  # an origin whose sums do not round exactly, to expose any accumulation


def test_clocks_satisfy_the_protocol() -> None:
    assert isinstance(FakeClock(), Clock)
    assert isinstance(MonotonicClock(), Clock)


def test_no_drift_after_10000_cycles_of_random_work() -> None:
    rng = random.Random(20110828)
    clock = FakeClock(start_s=T0_S, work_s=lambda: rng.uniform(0.0, 0.99 * PERIOD_S))
    rk = RateKeeper(PERIOD_S, clock)
    for k in range(1, 10_001):
        assert rk.wait() is False
        assert rk.frame == k
        # exactly on the grid: the deadline is computed from k, never summed
        assert clock.wake_times[-1] == T0_S + k * PERIOD_S
    assert rk.overruns == 0
    assert clock.wake_times[-1] == pytest.approx(T0_S + 100.0, abs=1e-9)


def test_summing_periods_would_have_drifted() -> None:
    # The reference the test above guards against: a running sum of the period rounds away.
    total = T0_S
    for _ in range(10_000):
        total += PERIOD_S
    assert total != T0_S + 10_000 * PERIOD_S


def test_overrun_of_3_5_periods_skips_3_cycles_without_a_burst() -> None:
    clock = FakeClock(start_s=T0_S)
    rk = RateKeeper(PERIOD_S, clock)
    rk.wait()
    assert (rk.frame, rk.missed, rk.lagging) == (1, 0, False)

    clock.advance(3.5 * PERIOD_S)  # cycle 1 works 3.5 periods: deadlines 2, 3, 4 pass
    assert rk.remaining < 0
    assert rk.wait() is True
    assert (rk.missed, rk.overruns, rk.lagging) == (3, 3, True)
    assert rk.frame == 5
    assert clock.wake_times[-1] == T0_S + 5 * PERIOD_S  # back on the same grid

    for k in (6, 7, 8):  # then on time again, one period apart: no catch-up burst
        assert rk.wait() is False
        assert (rk.frame, rk.missed, rk.lagging) == (k, 0, False)
    gaps = [b - a for a, b in zip(clock.wake_times[-4:-1], clock.wake_times[-3:], strict=True)]
    assert gaps == pytest.approx([PERIOD_S] * 3, rel=1e-9)
    assert rk.overruns == 3


def test_overrun_by_a_whole_number_of_periods() -> None:
    clock = FakeClock(start_s=T0_S)
    rk = RateKeeper(PERIOD_S, clock)
    clock.advance(rk.deadline_of(3) - clock.monotonic())  # ends exactly on deadline 3
    rk.wait()
    # deadlines 1 and 2 are past; deadline 3 is now, not past: sleep_until returns at once
    assert (rk.frame, rk.missed) == (3, 2)
    assert clock.wake_times[-1] == rk.deadline_of(3)


def test_lagging_is_per_cycle_and_overruns_accumulate() -> None:
    clock = FakeClock(start_s=0.0)
    rk = RateKeeper(PERIOD_S, clock)
    history = []
    for work in (0.2, 1.5, 0.5, 2.2, 0.0):
        clock.advance(work * PERIOD_S)
        history.append((rk.wait(), rk.missed))
    assert history == [(False, 0), (True, 1), (False, 0), (True, 2), (False, 0)]
    assert rk.overruns == 3


def test_remaining_counts_down_within_a_cycle() -> None:
    clock = FakeClock(start_s=5.0)
    rk = RateKeeper(0.1, clock)
    assert rk.remaining == pytest.approx(0.1)
    clock.advance(0.03)
    assert rk.remaining == pytest.approx(0.07)
    rk.wait()
    assert rk.remaining == pytest.approx(0.1)
    assert rk.deadline_s == pytest.approx(5.2)


def test_long_stall_skips_to_the_next_future_deadline() -> None:
    clock = FakeClock(start_s=T0_S)
    rk = RateKeeper(PERIOD_S, clock)
    clock.advance(1e4 * PERIOD_S + 0.25 * PERIOD_S)
    rk.wait()
    assert rk.frame == 10_001
    assert rk.missed == 10_000
    assert clock.wake_times[-1] >= T0_S + (1e4 + 0.25) * PERIOD_S


@pytest.mark.parametrize("period_s", [0.0, -0.01, float("nan"), float("inf")])
def test_period_must_be_positive(period_s: float) -> None:
    with pytest.raises(ValueError, match="period_s must be"):
        RateKeeper(period_s, FakeClock())


def test_fake_clock_only_moves_forward() -> None:
    clock = FakeClock(start_s=1.0)
    with pytest.raises(ValueError):
        clock.advance(-0.1)
    clock.sleep_until(0.5)
    assert clock.monotonic() == 1.0


def test_monotonic_clock_sleeps_until_the_deadline() -> None:
    # Only "not before the deadline" is checked: a busy machine may wake us arbitrarily late.
    clock = MonotonicClock(spin_s=0.0005)
    deadline = clock.monotonic() + 0.002
    clock.sleep_until(deadline)
    assert clock.monotonic() >= deadline
