"""The batch simulator (vehicle_sim/batch.py, rda/batch.py) against the single-vehicle run.

Vehicle i of a batch must be ``rda.simulation.simulate`` with the same parameters, sensor chain
and driver variation, to floating-point rounding: the traces to rtol 1e-9 and the departure
decisions identical.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rda.batch import METRICS, simulate_batch
from rda.simulation import simulate
from vehicle_model.params import table1_corners
from vehicle_sim.actuator import Actuator, ActuatorConfig
from vehicle_sim.batch import BatchActuator, VehicleCase
from vehicle_sim.driver import ScaledDriver
from vehicle_sim.scenarios import get_scenario
from vehicle_sim.sensors import DEFAULT_CHAIN

CORNERS = list(table1_corners((15.0, 25.0, 35.0)))


def _cases(latencies: tuple[float, ...], noise_m: float, picks: range) -> list[VehicleCase]:
    out = []
    for j, (i, lat) in enumerate(itertools.product(picks, latencies)):
        chain = DEFAULT_CHAIN.with_overrides(
            {"camera_latency_s": lat, "camera_noise_m": noise_m, "camera_seed": 7 + j}
        )
        gain, scale = [(1.0, 1.0), (1.15, 0.9), (0.85, 1.1)][j % 3]
        out.append(VehicleCase(CORNERS[i], chain, gain, scale))
    return out


def _assert_same(scenario_name: str, method: str, cases: list[VehicleCase]) -> None:
    sc = get_scenario(scenario_name)
    batch = simulate_batch(sc, cases, method, keep_traces=True)
    assert batch.traces is not None
    for i, case in enumerate(cases):
        single = simulate(case.scenario(sc), method, case.params, sensors=case.sensors)
        got = batch.traces[i].columns()
        for name, want in single.trace.columns().items():
            scale = float(np.max(np.abs(want)))
            np.testing.assert_allclose(
                got[name], want, rtol=1e-9, atol=1e-9 * scale + 1e-300, err_msg=f"{i} {name}"
            )
        s = batch.summary(i)
        assert s["departed"] == single.summary["departed"], i
        for name in METRICS:
            a, b = s[name], single.summary[name]
            if b is None or isinstance(b, bool):
                assert a == b, (i, name)
            else:
                assert a == pytest.approx(b, rel=1e-9, abs=1e-12), (i, name)


@pytest.mark.parametrize("latency_s", [0.0, 0.1])
def test_batch_vehicle_equals_single_run_at_corners(latency_s: float) -> None:
    """Eight Table 1 corners over three speeds, each a different driver variation."""
    _assert_same("fig10", "proposed", _cases((latency_s,), 0.0, range(0, 48, 6)))


def test_batch_equals_single_run_with_noise_and_mixed_chains() -> None:
    """Per-vehicle camera latency (0..100 ms), seeded noise, and a departure among them."""
    cases = _cases((0.0, 0.04, 0.1), 0.03, range(3, 48, 11))
    _assert_same("fig9", "proposed", cases)


@pytest.mark.parametrize("method", ["direct", "indirect", "none"])
def test_batch_equals_single_run_other_methods(method: str) -> None:
    _assert_same("fig2", method, _cases((0.08,), 0.02, range(1, 48, 16)))


def test_batch_equals_single_run_on_a_curve() -> None:
    """The road's curvature inside the period (curve-drift) goes through the lifted maps."""
    _assert_same("curve-drift", "proposed", _cases((0.08,), 0.0, range(5, 48, 20)))


def test_a_departure_is_decided_the_same() -> None:
    """``none`` on fig9 leaves the road: decided on the 1 kHz peak of y_cg."""
    cases = _cases((0.08,), 0.0, range(0, 48, 12))
    batch = simulate_batch(get_scenario("fig9"), cases, "none")
    assert batch.metrics["departed"].all()
    _assert_same("fig9", "none", cases)


def test_batch_actuator_equals_the_actuator() -> None:
    """The vectorised actuator (latency, rate limit, saturation, timeout) step for step."""
    rng = np.random.default_rng(3)
    cfgs = [ActuatorConfig(latency_periods=lat) for lat in (0, 1, 2, 5)]
    singles = [Actuator(c, 0.01) for c in cfgs]
    batch = BatchActuator(
        np.array([c.latency_periods for c in cfgs]),
        np.array([c.max_angle_rad for c in cfgs]),
        np.array([c.max_rate_rad_s for c in cfgs]),
        0.01,
    )
    for k in range(300):
        cmd = rng.normal(0.0, 0.15, 4)
        valid = np.full(4, not (100 <= k < 120))  # 200 ms without a command: the timeout
        got = batch.step(cmd, valid)
        for i, a in enumerate(singles):
            out = a.step(float(cmd[i]) if valid[i] else None)
            assert got[i] == out.delta_applied_rad
            assert batch.saturated[i] == out.saturated
            assert batch.rate_limited[i] == out.rate_limited


def test_scaled_driver() -> None:
    base = get_scenario("fig10").driver
    t = np.linspace(0.0, 15.0, 31)
    d = ScaledDriver(base, 1.5, 2.0)
    np.testing.assert_array_equal(d(t), 1.5 * base(t / 2.0))
    np.testing.assert_array_equal(ScaledDriver(base)(t), base(t))
    assert math.isfinite(float(d(np.array([1.0]))[0]))
