"""Every scenario, every method, the corners of Table 1: the correction that goes out never
leaves the gateway's speed-scheduled authority and rate (gateway/limits.py), in the offline
loop that runs the gateway's own application (gateway/ecu.py) and, vectorised, in the batch.

opendbc's car-safety habit: the limits are checked on what runs, over all of it, not on the
limiter alone (tests/test_limits.py and tests/test_modes.py do that part).
"""

from __future__ import annotations

import numpy as np
import pytest

from gateway.control_law import Method
from gateway.limits import max_angle_rad, max_rate_rad_s
from rda.batch import simulate_batch
from rda.simulation import simulate
from timing import GATEWAY_PERIOD_S
from vehicle_model.params import table1_corners
from vehicle_sim.batch import VehicleCase
from vehicle_sim.scenarios import SCENARIOS
from vehicle_sim.sensors import DEFAULT_CHAIN

#: every fourth corner of the 48: all three speeds, both ends of every parameter
CORNERS = list(table1_corners())[::4]
METHODS = [m for m in Method if m is not Method.NONE]


def _within_limits(correction_rad: np.ndarray, speed_mps: float) -> None:
    authority = max_angle_rad(speed_mps)
    step = max_rate_rad_s(speed_mps) * GATEWAY_PERIOD_S
    assert np.abs(correction_rad).max() <= authority + 1e-12
    steps = np.abs(np.diff(np.concatenate([[0.0], correction_rad])))
    assert steps.max() <= step + 1e-12


@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("method", METHODS, ids=str)
def test_every_scenario_and_method_stays_within_the_limits(scenario: str, method: Method) -> None:
    cases = [VehicleCase(p, DEFAULT_CHAIN) for p in CORNERS]
    batch = simulate_batch(SCENARIOS[scenario], cases, method, keep_traces=True)
    assert batch.traces is not None
    limited = 0
    for case, trace in zip(cases, batch.traces, strict=True):
        _within_limits(trace.delta_correction_rad, case.params.u)
        limited += int(np.any(trace.delta_correction_rad != trace.extra["delta_request_rad"]))
    # and the single run, the one `rda simulate` and the bus reproduce, at one corner
    single = simulate(SCENARIOS[scenario], method, params=CORNERS[1])
    _within_limits(single.trace.delta_correction_rad, CORNERS[1].u)
    if SCENARIOS[scenario].dangerous:
        assert limited > 0  # the premise: the limiter had work to do in this scenario
