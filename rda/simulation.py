"""The offline closed loop, ``rda simulate``: the vehicle simulator's core and the control law
in one process, exchanging plain numbers once per gateway period (zero-order hold).

The truth plant runs at ``plant_dt_s`` (1 kHz by default); a shadow plant driven by the
driver alone gives the driver's true desired path ``y_la_d`` (eq. 11).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import ControllerBank, load_bank
from rda.trace import Trace, summarize
from rda_base.errors import UsageError
from vehicle_model.highway import HIGHWAY
from vehicle_model.params import NOMINAL, VehicleParams
from vehicle_sim.actuator import ActuatorConfig
from vehicle_sim.scenarios import Scenario
from vehicle_sim.sensors import SensorChain
from vehicle_sim.simulator import PLANT_DT_S, VehicleSimulator


@dataclass
class SimResult:
    scenario: Scenario
    method: Method
    params: VehicleParams
    trace: Trace
    summary: dict[str, Any]


class TraceRecorder:
    """Collects one row per gateway period."""

    def __init__(self, steps: int) -> None:
        self.names = ("t", "dd", "dc", "ycg", "yla", "est", "true", "ycg_true", "applied", "cam")
        self.cols = {k: np.full(steps, np.nan) for k in self.names}
        self.k = 0

    def add(self, **row: float) -> None:
        for name, value in row.items():
            self.cols[name][self.k] = value
        self.k += 1

    def trace(self) -> Trace:
        c = {k: v[: self.k] for k, v in self.cols.items()}
        return trace_from_columns(c["t"], c)


def trace_from_columns(t_s: Any, c: dict[str, Any]) -> Trace:
    """A :class:`Trace` from the recorder's short column names (the offline and batch loops)."""
    return Trace(
        t_s=t_s,
        delta_driver_rad=c["dd"],
        delta_correction_rad=c["dc"],
        y_cg_m=c["ycg"],
        y_la_m=c["yla"],
        y_la_desired_est_m=c["est"],
        y_la_desired_true_m=c["true"],
        extra={
            "y_cg_desired_true_m": c["ycg_true"],
            "delta_applied_rad": c["applied"],
            "y_la_camera_m": c["cam"],  # what the gateway got: latency, hold, noise
        },
    )


def simulate(
    scenario: Scenario,
    method: Method | str = Method.PROPOSED,
    params: VehicleParams = NOMINAL,
    bank: ControllerBank | None = None,
    plant: str = "linear",
    plant_dt_s: float = PLANT_DT_S,
    duration_s: float | None = None,
    actuator: ActuatorConfig | None = None,
    sensors: SensorChain | None = None,
    y_L_m: float = HIGHWAY.safe_limit_m,
    road_border_m: float = HIGHWAY.road_border_m,
) -> SimResult:
    """Simulate ``scenario`` in closed loop.

    ``params`` are the *true* plant's; the law's estimator keeps the nominal reduced model.
    ``sensors`` is the camera and actuator chain (:mod:`vehicle_sim.sensors`; its default when
    None); ``actuator``, if given, replaces the chain's actuator settings.
    """
    wall0 = time.perf_counter()
    bank = bank or load_bank()
    method = Method(method)
    duration = scenario.duration_s if duration_s is None else duration_s
    if not duration > 0:
        raise UsageError(f"duration must be > 0 s, got {duration}")
    sim = VehicleSimulator(scenario, params, bank.dt_s, plant, plant_dt_s, actuator, sensors)
    law = ControlLaw(bank, LawConfig(method=method, y_L_m=y_L_m))
    steps = sim.duration_steps(duration)
    rec = TraceRecorder(steps)
    for _ in range(steps):
        m = sim.measure()
        delta_c = law.step(
            m.y_la_m, m.delta_driver_rad, m.delta_applied_rad, m.speed_mps, m.camera_age_s
        )
        assert isinstance(delta_c, float)
        rec.add(
            t=m.t_s,
            dd=m.delta_driver_rad,
            dc=delta_c,
            ycg=sim.car.y_cg_m,
            yla=sim.car.y_la_m,
            est=float(law.y_la_desired_est_m[0]),
            true=sim.shadow.y_la_m,
            ycg_true=sim.shadow.y_cg_m,
            applied=m.delta_applied_rad,
            cam=m.y_la_m,
        )
        sim.advance(delta_c)
    trace = rec.trace()
    summary = summarize(trace, y_L_m, road_border_m, max_abs_y_cg_m=sim.max_abs_y_cg_m)
    summary.update(
        scenario=scenario.name,
        method=method.value,
        plant=plant,
        params=params_json(params),
        controller=bank.variant,
        sensors=dataclasses.asdict(sim.sensors),
        wall_time_s=time.perf_counter() - wall0,
    )
    return SimResult(scenario, method, params, trace, summary)


def params_json(p: VehicleParams) -> dict[str, float]:
    return {"m": p.m, "Iz": p.Iz, "Cf": p.Cf, "Cr": p.Cr, "u": p.u}
