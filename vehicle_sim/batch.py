"""N cars at once: the batch counterpart of :class:`vehicle_sim.simulator.VehicleSimulator`.

Every vehicle has its own true parameters, sensor chain (camera latency, noise level and seed;
actuator latency and limits) and driver variation (amplitude and timing scale of the scenario's
driver, :class:`vehicle_sim.driver.ScaledDriver`). All per-vehicle state is a numpy array with
the vehicles on the last axis; nothing else is forked: the scenarios, drivers, roads, sensor
defaults and plant matrices are the single-vehicle code's.

The plant is exact at the plant rate (1 kHz), lifted to the gateway period. With the 1 kHz ZOH
``x+ = Ad x + Bd [delta, w]`` (:func:`vehicle_sim.plant.linear_plant_matrices`, eq. 8 plus
``y_cg``), ``sub`` steps with the correction held and the driver and road sampled at each
1 kHz instant are, exactly::

    x[k+1] = Ad^sub x[k] + Gamma_c delta_applied[k] + sum_j Ad^(sub-1-j) Bd u[k, j]

The last sum (the driver's and road's input inside the period) is formed for a block of periods
at once; the recursion then costs one small matrix product per period. The peak ``|y_cg|`` at
every 1 kHz instant, which decides a departure, comes from the same maps after each block.
The shadow plant (the driver alone, eq. 11) is the same recursion without ``delta_applied``.
Only the linear plant is lifted; the nonlinear one stays single-vehicle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from rda_base.errors import ConfigError
from vehicle_model.discretise import zoh
from vehicle_model.params import VehicleParams
from vehicle_sim.actuator import ActuatorConfig
from vehicle_sim.driver import ScaledDriver
from vehicle_sim.plant import Y_CG, Y_LA, lift_period, linear_plant_matrices
from vehicle_sim.scenarios import Scenario
from vehicle_sim.sensors import SensorChain, periods
from vehicle_sim.simulator import PLANT_DT_S

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class VehicleCase:
    """One vehicle of a batch: what a single ``rda simulate`` run would be given."""

    params: VehicleParams
    sensors: SensorChain
    driver_gain: float = 1.0  #: multiplies the scenario's steering angle
    driver_time_scale: float = 1.0  #: stretches the scenario's steering in time

    def scenario(self, base: Scenario) -> Scenario:
        """``base`` with this vehicle's driver variation (the scenario a single run uses)."""
        if self.driver_gain == 1.0 and self.driver_time_scale == 1.0:
            return base
        drv = ScaledDriver(base.driver, self.driver_gain, self.driver_time_scale)
        return replace(base, driver=drv)


class BatchActuator:
    """:class:`vehicle_sim.actuator.Actuator` for N vehicles: latency FIFO (per-vehicle
    length), rate limit, saturation and the command timeout, the same operations in order."""

    def __init__(
        self,
        latency_periods: IntArray,
        max_angle_rad: FloatArray,
        max_rate_rad_s: FloatArray,
        dt_s: float,
        timeout_s: float = ActuatorConfig().timeout_s,
    ) -> None:
        self.latency = np.asarray(latency_periods, dtype=np.intp)
        self.n = self.latency.size
        self.max_angle = np.broadcast_to(np.asarray(max_angle_rad, dtype=float), (self.n,))
        self.step_max = np.broadcast_to(np.asarray(max_rate_rad_s, dtype=float) * dt_s, (self.n,))
        self.dt_s = dt_s
        self.timeout_s = timeout_s
        self._H = int(self.latency.max(initial=0)) + 1
        self._cols = np.arange(self.n)
        self.reset()

    def reset(self) -> None:
        self._pipe = np.zeros((self._H, self.n))
        self._k = 0
        self.applied = np.zeros(self.n)
        self.saturated = np.zeros(self.n, dtype=bool)
        self.rate_limited = np.zeros(self.n, dtype=bool)
        self._since_valid = np.full(self.n, np.inf)
        self._last_cmd = np.zeros(self.n)

    def step(self, command_rad: FloatArray, valid: NDArray[np.bool_] | None = None) -> FloatArray:
        """Advance one period; ``valid`` False (or a non-finite command): none arrived."""
        ok = np.isfinite(command_rad) if valid is None else valid & np.isfinite(command_rad)
        if ok.all():  # the closed loop's case: every command arrived, none timed out
            self._last_cmd = np.array(command_rad, dtype=float)
            self._since_valid.fill(0.0)
            target = self._last_cmd
        else:
            self._last_cmd = np.where(ok, command_rad, self._last_cmd)
            self._since_valid = np.where(ok, 0.0, self._since_valid + self.dt_s)
            target = np.where(self._since_valid > self.timeout_s, 0.0, self._last_cmd)
        self._pipe[self._k % self._H] = target
        target = self._pipe[(self._k - self.latency) % self._H, self._cols]
        self._k += 1
        move = target - self.applied
        self.rate_limited = np.abs(move) > self.step_max
        applied = self.applied + np.minimum(np.maximum(move, -self.step_max), self.step_max)
        self.saturated = np.abs(applied) > self.max_angle
        self.applied = np.minimum(np.maximum(applied, -self.max_angle), self.max_angle)
        return self.applied


class BatchCamera:
    """The camera of :meth:`VehicleSimulator.measure` for N vehicles: exposures every
    ``every`` periods, published ``delay`` periods later (per vehicle), held, with one seeded
    noise draw per published frame (plus one at reset), as the single camera draws them."""

    def __init__(
        self, delay: IntArray, every: int, noise_m: FloatArray, seeds: Sequence[int], steps: int
    ) -> None:
        self.delay = np.asarray(delay, dtype=np.intp)
        self.n = self.delay.size
        self.every = every
        self.noise = np.asarray(noise_m, dtype=float)
        self._H = int(self.delay.max(initial=0)) + 1
        self._cols = np.arange(self.n)
        frames = steps // every + 2
        # Vehicle i's draws, in the order its own generator gives them (size= fills in order).
        self._z = np.zeros((frames + 1, self.n))
        for i in map(int, np.flatnonzero(self.noise > 0)):
            self._z[:, i] = np.random.default_rng(int(seeds[i])).standard_normal(frames + 1)

    def reset(self, y_la_m: FloatArray) -> None:
        self._hist = np.repeat(np.asarray(y_la_m, dtype=float)[None, :], self._H, axis=0)
        self._draw = np.zeros(self.n, dtype=np.intp)
        self.y_m = self._sample(np.asarray(y_la_m, dtype=float), np.ones(self.n, dtype=bool))
        self._published_k = -((-self.delay) % self.every)

    def _sample(self, y: FloatArray, new: NDArray[np.bool_]) -> FloatArray:
        z = self._z[self._draw, self._cols]
        self._draw += new
        return np.where(self.noise > 0, y + self.noise * z, y)

    def measure(self, k: int, y_la_m: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Period ``k``'s published value (held) and its age [s], after the exposure
        ``y_la_m`` (the truth now) joins the history."""
        self._hist[k % self._H] = y_la_m
        new = (k - self.delay) % self.every == 0
        #: did the camera publish a frame this period (the first period always does)
        self.new = new | (k == 0)
        if new.any():
            exposure = self._hist[(k - self.delay) % self._H, self._cols]
            self.y_m = np.where(new, self._sample(exposure, new), self.y_m)
            self._published_k = np.where(new, k, self._published_k)
        age = np.asarray((self.delay + k - self._published_k) * dt_s, dtype=np.float64)
        return self.y_m, age


class BatchVehicles:
    """Truth and shadow plants, driver, road, camera and actuator of N vehicles.

    Use :meth:`begin_block` before a block of periods, then per period :meth:`measure` and
    :meth:`advance`, then :meth:`end_block` (which updates the 1 kHz ``y_cg`` peak).
    """

    def __init__(
        self,
        scenario: Scenario,
        cases: Sequence[VehicleCase],
        dt_s: float,
        steps: int,
        plant_dt_s: float = PLANT_DT_S,
    ) -> None:
        sub = round(dt_s / plant_dt_s)
        if sub < 1 or abs(sub * plant_dt_s - dt_s) > 1e-12:
            raise ConfigError(f"plant step {plant_dt_s} s must divide the period {dt_s} s")
        if not cases:
            raise ConfigError("a batch needs at least one vehicle")
        self.scenario, self.cases, self.dt_s = scenario, cases, dt_s
        self.sub, self.n = sub, len(cases)
        rates = {c.sensors.camera_rate_hz for c in cases}
        if len(rates) != 1:
            raise ConfigError(f"a batch shares one camera rate, got {sorted(rates)}")
        chain = cases[0].sensors
        every = periods(chain.camera_period_s, dt_s, "camera_rate_hz (its period)")
        delay = self._periods(cases, "camera_latency_s")
        self.camera = BatchCamera(
            delay,
            every,
            np.array([c.sensors.camera_noise_m for c in cases]),
            [int(c.sensors.camera_seed) for c in cases],
            steps,
        )
        self.actuator = BatchActuator(
            self._periods(cases, "actuator_latency_s"),
            np.array([c.sensors.actuator_max_angle_rad for c in cases]),
            np.array([c.sensors.actuator_max_rate_rad_s for c in cases]),
            dt_s,
        )
        self.speed_mps = np.array([c.params.u for c in cases])
        self.gain = np.array([c.driver_gain for c in cases])
        self.time_scale = np.array([c.driver_time_scale for c in cases])
        self._lift(plant_dt_s)
        self._t_sub: FloatArray = np.arange(sub, dtype=float) * plant_dt_s
        self.reset()

    def _periods(self, cases: Sequence[VehicleCase], name: str) -> IntArray:
        return np.array([periods(getattr(c.sensors, name), self.dt_s, name) for c in cases])

    # ------------------------------------------------------------------ the lifted plant
    def _lift(self, plant_dt_s: float) -> None:
        mats = [linear_plant_matrices(c.params) for c in self.cases]
        Ad, Bd = zoh(np.stack([a for a, _ in mats]), np.stack([b for _, b in mats]), plant_dt_s)
        maps = lift_period(Ad, Bd, self.sub)
        # x[k+1] = Phi x[k] + G[j] u[k, j] summed over j (input j acts sub-1-j steps)
        self._Phi = np.ascontiguousarray(maps.phi.transpose(1, 2, 0))  # (5, 5, N)
        self._Gd = np.ascontiguousarray(maps.g[..., 0].transpose(0, 2, 1))  # (sub, 5, N)
        self._Gw = np.ascontiguousarray(maps.g[..., 1].transpose(0, 2, 1))
        self._Gc = self._Gd.sum(axis=0)  # the correction, held over the period
        # y_cg after m = 1..sub steps: R[m] x[k] + sum_{j<m} H[m, j] u[k, j]
        self._R = np.ascontiguousarray(maps.power[:, :, Y_CG, :].transpose(0, 2, 1))  # (sub, 5, N)
        Hd = np.ascontiguousarray(maps.h[..., Y_CG, 0])  # (sub, sub, N)
        Hw = np.ascontiguousarray(maps.h[..., Y_CG, 1])
        self._Hd, self._Hw, self._Hc = Hd, Hw, Hd.sum(axis=1)

    def reset(self) -> None:
        y0 = self.scenario.y0_m
        self.k = 0
        self._both = np.zeros((5, 2, self.n))
        self._both[Y_LA] = self._both[Y_CG] = y0
        self.actuator.reset()
        self.camera.reset(self.x[Y_LA])
        self.max_abs_y_cg_m = np.abs(self.x[Y_CG])

    # ------------------------------------------------------------------ driver and road
    def driver(self, t_s: FloatArray) -> FloatArray:
        """The drivers' angles at times ``t_s`` (any shape, broadcast against the vehicles on
        the last axis): ``gain * delta_d(t / time_scale)``, as :class:`ScaledDriver`."""
        t = np.asarray(t_s, dtype=float)[..., None]
        # gain 1 and scale 1 give base(t) bit for bit (x / 1.0 and 1.0 * x are exact)
        return np.asarray(self.gain * self.scenario.driver(t / self.time_scale), dtype=float)

    def begin_block(self, k0: int, periods_: int) -> None:
        """Form the driver's and road's input inside each of ``periods_`` periods from ``k0``."""
        starts = np.array([(k0 + i) * self.dt_s for i in range(periods_)])  # as k * dt_s
        t = self._t_sub[None, :] + starts[:, None]
        self._ud = self.driver(t)  # (K, sub, N)
        self._w = self.scenario.road.curvature_at(t)  # (K, sub), the same road for all
        self._curved = bool(np.any(self._w != 0.0))
        F = np.einsum("jan,kjn->kan", self._Gd, self._ud)
        if self._curved:
            F += np.einsum("jan,kj->kan", self._Gw, self._w)
        self._F = F
        self._k0 = k0
        self._xs = np.empty((periods_, 5, self.n))
        self._dc = np.empty((periods_, self.n))

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Period k's driver angle, held camera value, camera age [s] and the actuator's
        correction over the last period, as :meth:`VehicleSimulator.measure` gives them."""
        # the block's first plant instant of period k is 0.0 + k dt == k dt: the same angle
        dd = self._ud[self.k - self._k0, 0]
        y_cam, age = self.camera.measure(self.k, self.x[Y_LA], self.dt_s)
        return dd, y_cam, age, self.actuator.applied

    def advance(
        self, command_rad: FloatArray, valid: NDArray[np.bool_] | None = None
    ) -> FloatArray:
        """Apply this period's commands (``valid`` False: none arrived for that vehicle) and
        advance both plants one gateway period."""
        applied = self.actuator.step(command_rad, valid)
        i = self.k - self._k0
        self._xs[i] = self.x
        self._dc[i] = applied
        F = self._F[i]
        xs = np.einsum("abn,bcn->acn", self._Phi, self._both)  # truth and shadow at once
        xs += F[:, None, :]
        xs[:, 0] += self._Gc * applied
        self._both = xs
        self.k += 1
        return applied

    @property
    def x(self) -> FloatArray:
        """The truth plant's state, ``(5, N)``."""
        return self._both[:, 0]

    @property
    def shadow(self) -> FloatArray:
        """The shadow plant's state (the driver alone), ``(5, N)``."""
        return self._both[:, 1]

    def end_block(self) -> None:
        """The truth's ``|y_cg|`` at every plant step of the block into the running peak."""
        K = self.k - self._k0
        xs, ud = self._xs[:K], self._ud[:K]
        y = np.einsum("man,kan->kmn", self._R, xs)
        y += np.einsum("mjn,kjn->kmn", self._Hd, ud)
        y += self._Hc[None] * self._dc[:K, None, :]
        if self._curved:
            y += np.einsum("mjn,kj->kmn", self._Hw, self._w[:K])
        np.maximum(self.max_abs_y_cg_m, np.abs(y).max(axis=(0, 1)), out=self.max_abs_y_cg_m)
