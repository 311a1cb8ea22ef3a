"""The vehicle simulator's core, with no bus: truth plant, shadow plant, driver, road,
sensors and actuator, advanced one gateway period at a time.

The offline ``rda simulate`` and the CAN vehicle node both drive this object, so a bus run
and an offline run of the same scenario differ only by what crosses the wire.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vehicle_model.params import VehicleParams
from vehicle_sim.actuator import Actuator, ActuatorConfig, ActuatorOutput
from vehicle_sim.plant import LinearPair, LinearPlant, make_plant
from vehicle_sim.scenarios import Scenario
from vehicle_sim.sensors import DEFAULT_CHAIN, SensorChain, periods

FloatArray = NDArray[np.float64]
PLANT_DT_S = 1e-3  #: plant integration step [s] (1 kHz)
#: periods whose driver and road samples are computed at once: numpy's cost per call, not per
#: sample, was ~4 us of the car's ~33 us a period; the samples are the same either way
INPUT_BLOCK_PERIODS = 100


@dataclass(init=False)
class Measurements:
    """What the car's sensors report at the start of a gateway period."""

    t_s: float
    delta_driver_rad: float
    y_la_m: float  #: the camera's latest published (held) value, noise included
    camera_new: bool  #: did the camera publish a new frame at this instant?
    camera_age_s: float  #: age of ``y_la_m`` now: exposure to bus, plus the time held since
    speed_mps: float
    delta_applied_rad: float  #: the actuator's correction over the last period
    actuator: ActuatorOutput

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        t_s: float,
        delta_driver_rad: float,
        y_la_m: float,
        camera_new: bool,
        camera_age_s: float,
        speed_mps: float,
        delta_applied_rad: float,
        actuator: ActuatorOutput,
    ) -> None:
        self.t_s = t_s
        self.delta_driver_rad = delta_driver_rad
        self.y_la_m = y_la_m
        self.camera_new = camera_new
        self.camera_age_s = camera_age_s
        self.speed_mps = speed_mps
        self.delta_applied_rad = delta_applied_rad
        self.actuator = actuator


class VehicleSimulator:
    def __init__(
        self,
        scenario: Scenario,
        params: VehicleParams,
        dt_s: float,
        plant: str = "linear",
        plant_dt_s: float = PLANT_DT_S,
        actuator: ActuatorConfig | None = None,
        sensors: SensorChain | None = None,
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
        chain = DEFAULT_CHAIN if sensors is None else sensors
        self.sensors = chain
        self.camera_every = periods(chain.camera_period_s, dt_s, "camera_rate_hz (its period)")
        self.camera_delay = periods(chain.camera_latency_s, dt_s, "camera_latency_s")
        if actuator is None:
            actuator = ActuatorConfig(
                max_angle_rad=chain.actuator_max_angle_rad,
                max_rate_rad_s=chain.actuator_max_rate_rad_s,
                latency_periods=periods(chain.actuator_latency_s, dt_s, "actuator_latency_s"),
            )
        self.car = make_plant(plant, params, plant_dt_s)
        self.shadow = make_plant(plant, params, plant_dt_s)
        car, shadow = self.car, self.shadow
        self._linear = (
            LinearPair(car, shadow, sub)
            if isinstance(car, LinearPlant) and isinstance(shadow, LinearPlant)
            else None
        )
        self.actuator = Actuator(actuator, dt_s)
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self.car.reset(self.scenario.y0_m)
        self.shadow.reset(self.scenario.y0_m)
        self.actuator.reset()
        # The camera ran before t = 0 with the car at rest at y0: its exposures are at the
        # periods k = 0 mod camera_every, each published camera_delay periods later.
        self._exposures: deque[float] = deque(
            [self.car.y_la_m] * (self.camera_delay + 1), maxlen=self.camera_delay + 1
        )
        self._rng = np.random.default_rng(int(self.sensors.camera_seed))
        self._camera_y = self._camera_sample(self.car.y_la_m)
        # The frame published last before t = 0, at k0 = -((-delay) mod every) <= 0.
        self._published_k = -((-self.camera_delay) % self.camera_every)
        self._measured: Measurements | None = None
        self.max_abs_y_cg_m = abs(self.car.y_cg_m)
        self._t_sub: FloatArray = np.arange(self.sub, dtype=float) * self.plant_dt_s
        self._block = -1  #: which block of INPUT_BLOCK_PERIODS periods the samples are of
        self._driver_block: FloatArray = np.zeros((0, self.sub))
        self._road_block: FloatArray = np.zeros((0, self.sub))

    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    def period_inputs(self, k: int) -> tuple[FloatArray, FloatArray]:
        """The driver's angle and the road's curvature at each plant step of period ``k``,
        at ``k * dt_s + j * plant_dt_s`` (``j < sub``): the driver and the road are functions
        of time alone, so they are sampled a block of periods at a time, on the same times."""
        block = k // INPUT_BLOCK_PERIODS
        if block != self._block:
            ks = np.arange(block * INPUT_BLOCK_PERIODS, (block + 1) * INPUT_BLOCK_PERIODS)
            t: FloatArray = (ks * self.dt_s)[:, None] + self._t_sub[None, :]
            self._driver_block = self.scenario.driver(t)
            self._road_block = self.scenario.road.curvature_at(t)
            self._block = block
        i = k - block * INPUT_BLOCK_PERIODS
        return self._driver_block[i], self._road_block[i]

    def _camera_sample(self, y_la_m: float) -> float:
        noise = self.sensors.camera_noise_m
        return y_la_m + noise * float(self._rng.standard_normal()) if noise > 0 else y_la_m

    def measure(self) -> Measurements:
        """The sensors at the start of this period. The camera publishes a frame whenever an
        exposure ``camera_delay`` periods ago was on its frame grid; the very first period also
        publishes (the frame the camera last sent before the run, so both nodes start with it)."""
        k = self.k
        if self._measured is not None and self._measured.t_s == self.t_s:
            return self._measured  # measured already in this period: the same frame
        self._exposures.append(self.car.y_la_m)  # [0] is the one camera_delay periods ago
        camera_new = (k - self.camera_delay) % self.camera_every == 0
        if camera_new:
            self._camera_y = self._camera_sample(self._exposures[0])
            self._published_k = k
        camera_new = camera_new or k == 0
        age_s = (self.camera_delay + k - self._published_k) * self.dt_s
        out = self.actuator.output
        self._measured = Measurements(
            t_s=self.t_s,
            delta_driver_rad=float(self.period_inputs(k)[0][0]),  # at t_s itself
            y_la_m=self._camera_y,
            camera_new=camera_new,
            camera_age_s=age_s,
            speed_mps=self.params.u,
            delta_applied_rad=out.delta_applied_rad,
            actuator=out,
        )
        return self._measured

    def advance(self, command_rad: float | None) -> ActuatorOutput:
        """Apply this period's correction command (None: none arrived) and integrate one
        gateway period of the truth and shadow plants."""
        out = self.actuator.step(command_rad)
        delta_d, w = self.period_inputs(self.k)
        dc = out.delta_applied_rad
        if self._linear is not None:
            self.max_abs_y_cg_m = max(self.max_abs_y_cg_m, self._linear.advance(delta_d, w, dc))
        else:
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
