"""The sensor and actuator chain (vehicle_sim/sensors.py) and what the simulator makes of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rda_base.errors import UsageError
from tests.cli_util import assert_usage_error, rda
from vehicle_model.params import NOMINAL
from vehicle_sim.scenarios import SCENARIOS
from vehicle_sim.sensors import DEFAULT_CHAIN, SensorChain, parse_sensor
from vehicle_sim.simulator import VehicleSimulator

DT = 0.01


def test_default_chain_is_documented_and_realistic() -> None:
    c = DEFAULT_CHAIN
    assert c.camera_rate_hz == 25.0
    assert 0.05 <= c.camera_latency_s <= 0.1  # what production lane cameras report
    assert c.actuator_latency_s > 0.0
    assert c.camera_noise_m == 0.0
    assert c.actuator_max_angle_rad == pytest.approx(math.radians(5.0))
    assert c.actuator_max_rate_rad_s == pytest.approx(math.radians(40.0))


def test_design_certifies_the_default_chain() -> None:
    """One fact, two modules: the design's LoopTiming defaults are the simulator's chain."""
    from controller_design.sampled_loop import LoopTiming

    t = LoopTiming()
    assert t.camera_period_s == pytest.approx(DEFAULT_CHAIN.camera_period_s)
    assert t.camera_latency_s == DEFAULT_CHAIN.camera_latency_s
    assert t.actuator_latency_s == DEFAULT_CHAIN.actuator_latency_s


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["camera_latency_s=0.3"], "out of range"),
        (["camera_latency_s=-0.01"], "out of range"),
        (["camera_rate_hz=0"], "out of range"),
        (["camera_noise_m=nan"], "finite number"),
        (["camera_seed=1.5"], "integer"),
        (["shutter=1"], "unknown sensor setting 'shutter'"),
        (["camera_latency_s"], "NAME=VALUE"),
    ],
)
def test_bad_sensor_settings_are_usage_errors(items: list[str], message: str) -> None:
    with pytest.raises(UsageError, match=message):
        parse_sensor(items)


def test_times_must_be_whole_gateway_periods() -> None:
    for chain in (SensorChain(camera_latency_s=0.015), SensorChain(camera_rate_hz=30.0)):
        with pytest.raises(UsageError, match=r"multiple of 0\.01"):
            VehicleSimulator(SCENARIOS["fig9"], NOMINAL, DT, sensors=chain)


@pytest.mark.parametrize("command", ["simulate", "vehicle", "run"])
def test_cli_rejects_a_bad_sensor_in_one_line(command: str) -> None:
    assert_usage_error(rda(command, "--sensor", "camera_latency_s=0.5"), "camera_latency_s")
    not_whole = rda(command, "--sensor", "camera_latency_s=0.015", "--duration", "0.1")
    assert_usage_error(not_whole, "multiple of 0.01")


@pytest.mark.parametrize("latency_s", [0.0, 0.05, 0.08, 0.1])
def test_camera_publishes_every_40_ms_what_it_saw_latency_ago(latency_s: float) -> None:
    sim = VehicleSimulator(
        SCENARIOS["fig9"], NOMINAL, DT, sensors=SensorChain(camera_latency_s=latency_s)
    )
    delay = round(latency_s / DT)
    truth, published = [], []
    for k in range(600):
        m = sim.measure()
        truth.append(sim.car.y_la_m)
        if m.camera_new and k > 0:
            published.append((k, m.y_la_m, m.camera_age_s))
        assert m.camera_age_s >= latency_s - 1e-12  # never younger than the latency
        sim.advance(0.0)
    ks = [k for k, _, _ in published]
    assert np.all(np.diff(ks) == 4)  # 25 Hz
    for k, y, age in published:
        assert age == pytest.approx(latency_s)
        # the exposure latency_s ago, exactly (before t = 0 the car was at rest at y0 = 0)
        assert y == (truth[k - delay] if k >= delay else 0.0)


def test_first_period_publishes_the_frame_sent_before_the_run() -> None:
    sim = VehicleSimulator(
        SCENARIOS["fig9"], NOMINAL, DT, sensors=SensorChain(camera_latency_s=0.05)
    )
    m = sim.measure()
    assert m.camera_new and m.camera_age_s == pytest.approx(0.05 + 0.03)  # 50 ms mod 40 ms


def test_camera_noise_is_seeded_and_white() -> None:
    def samples(seed: int) -> np.ndarray:
        chain = SensorChain(camera_noise_m=0.1, camera_seed=seed, camera_latency_s=0.0)
        sim = VehicleSimulator(SCENARIOS["gentle-weave"], NOMINAL, DT, sensors=chain)
        out = []
        for _ in range(4000):
            m = sim.measure()
            if m.camera_new:
                out.append(m.y_la_m - sim.car.y_la_m)
            sim.advance(0.0)
        return np.array(out)

    a, b, c = samples(1), samples(1), samples(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a) == pytest.approx(0.1, rel=0.15)
    assert abs(np.corrcoef(a[:-1], a[1:])[0, 1]) < 0.15  # one independent draw per frame


def test_actuator_latency_delays_the_command() -> None:
    sim = VehicleSimulator(
        SCENARIOS["fig9"], NOMINAL, DT, sensors=SensorChain(actuator_latency_s=0.03)
    )
    applied = [sim.advance(0.01).delta_applied_rad for _ in range(6)]
    assert applied[:3] == [0.0, 0.0, 0.0]
    assert applied[3] > 0.0


@pytest.mark.parametrize("name", ["lane-change", "curve-drift"])
def test_the_driver_and_road_sampled_in_blocks_are_those_of_each_plant_step(name: str) -> None:
    """The car samples its driver and road a block of periods at a time; each period's
    samples are bit for bit the driver's and the road's at ``k * dt + j * plant_dt``, as
    sampled one period at a time, across a block's edge, for a scaled driver too; and the
    sensors report the driver's angle at the period's start."""
    from dataclasses import replace

    from vehicle_sim.driver import ScaledDriver
    from vehicle_sim.simulator import INPUT_BLOCK_PERIODS

    base = SCENARIOS[name]
    scenario = replace(base, driver=ScaledDriver(base.driver, gain=1.1, time_scale=0.93))
    sim = VehicleSimulator(scenario, NOMINAL, DT)
    t_sub = np.arange(sim.sub, dtype=float) * sim.plant_dt_s
    edge = INPUT_BLOCK_PERIODS
    ks = [0, 1, edge - 1, edge, edge + 1, 3 * edge + 17, 250, 5]  # and back to an earlier one
    for k in ks:
        driver, road = sim.period_inputs(k)
        t = t_sub + k * DT
        assert np.array_equal(driver, scenario.driver(t)), k
        assert np.array_equal(road, scenario.road.curvature_at(t)), k
    assert np.any(sim.period_inputs(250)[0] != 0.0)  # the lane change steers by then
    for _ in range(edge + 3):
        measured = sim.measure()
        assert measured.delta_driver_rad == float(scenario.driver(np.array([sim.t_s]))[0])
        sim.advance(None)
