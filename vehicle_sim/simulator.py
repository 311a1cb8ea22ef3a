"""The vehicle simulator's core, with no bus: truth plant, shadow plant, driver, road,
sensors and actuator, advanced one gateway period at a time.

The offline ``rda simulate`` and the CAN vehicle node both drive this object, so a bus run
and an offline run of the same scenario differ only by what crosses the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vehicle_model.params import VehicleParams
from vehicle_sim.actuator import Actuator, ActuatorConfig, ActuatorOutput
from vehicle_sim.plant import make_plant
from vehicle_sim.scenarios import Scenario

FloatArray = NDArray[np.float64]
PLANT_DT_S = 1e-3  #: plant integration step [s] (1 kHz)


@dataclass(frozen=True)
class SensorConfig:
    camera_period_s: float = 0.04  #: the camera frame rate (25 Hz); its value is held between


@dataclass
class Measurements:
    """What the car's sensors report at the start of a gateway period."""

    t_s: float
    delta_driver_rad: float
    y_la_m: float  #: the camera's latest (held) value
    camera_new: bool  #: did the camera take a new frame at this instant?
    speed_mps: float
    delta_applied_rad: float  #: the actuator's correction over the last period
    actuator: ActuatorOutput


class VehicleSimulator:
    def __init__(
        self,
        scenario: Scenario,
        params: VehicleParams,
        dt_s: float,
        plant: str = "linear",
        plant_dt_s: float = PLANT_DT_S,
        actuator: ActuatorConfig | None = None,
        sensors: SensorConfig | None = None,
    ) -> None:
        from rda_base.errors import ConfigError

        sub = round(dt_s / plant_dt_s)
        if sub < 1 or abs(sub * plant_dt_s - dt_s) > 1e-12:
            raise ConfigError(f"plant step {plant_dt_s} s must divide the period {dt_s} s")
        self.scenario = scenario
        self.params = params
        self.dt_s = dt_s
        self.sub = sub
        self.plant_dt_s = plant_dt_s
        self.sensors = sensors or SensorConfig()
        self.camera_every = max(1, round(self.sensors.camera_period_s / dt_s))
        self.car = make_plant(plant, params, plant_dt_s)
        self.shadow = make_plant(plant, params, plant_dt_s)
        self.actuator = Actuator(actuator or ActuatorConfig(), dt_s)
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self.car.reset(self.scenario.y0_m)
        self.shadow.reset(self.scenario.y0_m)
        self.actuator.reset()
        self._camera_y = self.car.y_la_m
        self.max_abs_y_cg_m = abs(self.car.y_cg_m)
        self._t_sub: FloatArray = np.arange(self.sub, dtype=float) * self.plant_dt_s

    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    def measure(self) -> Measurements:
        camera_new = self.k % self.camera_every == 0
        if camera_new:
            self._camera_y = self.car.y_la_m
        out = self.actuator.output
        return Measurements(
            t_s=self.t_s,
            delta_driver_rad=float(self.scenario.driver(np.array([self.t_s]))[0]),
            y_la_m=self._camera_y,
            camera_new=camera_new,
            speed_mps=self.params.u,
            delta_applied_rad=out.delta_applied_rad,
            actuator=out,
        )

    def advance(self, command_rad: float | None) -> ActuatorOutput:
        """Apply this period's correction command (None: none arrived) and integrate one
        gateway period of the truth and shadow plants."""
        out = self.actuator.step(command_rad)
        t: FloatArray = self._t_sub + self.t_s
        delta_d = self.scenario.driver(t)
        w = self.scenario.road.curvature_at(t)
        dc = out.delta_applied_rad
        peak = self.max_abs_y_cg_m
        for i in range(self.sub):
            self.car.step(float(delta_d[i]) + dc, float(w[i]))
            self.shadow.step(float(delta_d[i]), float(w[i]))
            peak = max(peak, abs(self.car.y_cg_m))
        self.max_abs_y_cg_m = peak
        self.k += 1
        return out

    def duration_steps(self, duration_s: float | None = None) -> int:
        d = self.scenario.duration_s if duration_s is None else duration_s
        return math.floor(d / self.dt_s + 1e-9)
