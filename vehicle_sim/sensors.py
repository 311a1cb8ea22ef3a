"""The sensor and actuator chain: the one place its timing, noise and limits are set.

Like :mod:`vehicle_sim.road` for the road, this module documents what the car's sensors and
its steering actuator do between the truth plant and the gateway. ``rda simulate``,
``rda vehicle`` and ``rda run`` take ``--sensor NAME=VALUE`` to change one item.

The camera (a production-style forward lane camera)

* ``camera_rate_hz`` = 25 Hz: a new frame every 40 ms (the DBC's CameraLane cycle time); its
  value is held in between.
* ``camera_latency_s`` = 80 ms from exposure to bus. Production lane cameras report 50-100 ms:
  about one frame time to expose and read out the image (~33-40 ms at 25-30 fps), 20-40 ms of
  lane detection and fitting, and the wait for the next CAN slot. 80 ms sits in the upper half
  of that range, on purpose: the design is certified to 100 ms (``rda design``) and a default
  near the top of the band keeps the everyday runs honest.
* ``camera_noise_m`` = 0: optional white Gaussian noise on the reported ``y_la`` [m, one
  standard deviation, one independent draw per frame], drawn from a generator seeded with
  ``camera_seed``, so a run with noise is still reproducible, offline and on the bus alike.

The camera publishes its measurement age (exposure to publication) in ``CAM_MeasurementAge``
of the CameraLane frame, as real lane cameras do; the gateway adds the time the frame has been
latched, and the Driver Decision Estimator compares the camera sample with ``G_hat delta_C``
at the same instant (eq. 15, see :mod:`gateway.control_law`). The gateway is not configured
with the latency: a camera with another latency works unchanged.

The steering actuator (an EPS or superposition actuator adding the correction)

* ``actuator_latency_s`` = 20 ms from command to wheel: an EPS motor's current loop and the
  rack's response, two gateway periods. Not zero: the correction never acts in the period it
  was computed in on a real car either.
* ``actuator_max_angle_rad`` = 5 deg of authority and ``actuator_max_rate_rad_s`` = 40 deg/s of
  slew, as before this chain was written (:mod:`vehicle_sim.actuator`).

All times must be whole gateway periods (10 ms); :class:`vehicle_sim.simulator.VehicleSimulator`
checks that against its period. The measurement-age signal carries at most 255 ms.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rda_base.errors import ConfigError
from rda_base.units import RAD_PER_DEG


@dataclass(frozen=True)
class SensorChain:
    """The camera and the steering actuator between the truth plant and the gateway."""

    camera_rate_hz: float = 25.0  #: frames per second; the value is held between frames
    camera_latency_s: float = 0.08  #: exposure to bus [s]
    camera_noise_m: float = 0.0  #: white noise on y_la, one standard deviation [m]
    camera_seed: int = 0  #: seed of the camera noise generator
    actuator_latency_s: float = 0.02  #: command to wheel [s]
    actuator_max_angle_rad: float = 5.0 * RAD_PER_DEG  #: authority, +-
    actuator_max_rate_rad_s: float = 40.0 * RAD_PER_DEG  #: slew limit

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            lo, hi, closed_lo = SENSOR_RANGES[f.name]
            ok = (lo <= value if closed_lo else lo < value) and value <= hi
            if not (isinstance(value, int | float) and math.isfinite(value) and ok):
                bracket = "[" if closed_lo else "("
                raise ConfigError(
                    f"sensor setting {f.name}={value!r} is out of range; expected "
                    f"{bracket}{lo:g}, {hi:g}]"
                )
        if not float(self.camera_seed).is_integer():
            raise ConfigError(
                f"sensor setting camera_seed must be an integer, got {self.camera_seed}"
            )

    @property
    def camera_period_s(self) -> float:
        return 1.0 / self.camera_rate_hz

    def with_overrides(self, overrides: Mapping[str, float]) -> SensorChain:
        """A copy with ``NAME=VALUE`` overrides, naming any unknown setting clearly."""
        known = [f.name for f in dataclasses.fields(self)]
        for name in overrides:
            if name not in known:
                raise ConfigError(
                    f"unknown sensor setting {name!r}; expected one of: {', '.join(known)}"
                )
        changes: dict[str, float | int] = dict(overrides)
        if "camera_seed" in changes:
            seed = changes["camera_seed"]
            if not float(seed).is_integer():
                raise ConfigError(f"sensor setting camera_seed must be an integer, got {seed:g}")
            changes["camera_seed"] = int(seed)
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


#: (low, high, low end included?) of each setting
SENSOR_RANGES: dict[str, tuple[float, float, bool]] = {
    "camera_rate_hz": (0.0, 100.0, False),
    "camera_latency_s": (0.0, 0.25, True),
    "camera_noise_m": (0.0, 0.5, True),
    "camera_seed": (0.0, 2.0**32 - 1, True),
    "actuator_latency_s": (0.0, 0.1, True),
    "actuator_max_angle_rad": (0.0, 0.5, False),
    "actuator_max_rate_rad_s": (0.0, 10.0, False),
}

DEFAULT_CHAIN = SensorChain()


def parse_sensor(items: Iterable[str] | None, base: SensorChain = DEFAULT_CHAIN) -> SensorChain:
    """``["camera_latency_s=0.1", ...]`` (the ``--sensor`` options) -> a :class:`SensorChain`."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise ConfigError(
                f"expected --sensor NAME=VALUE with a finite number, but got {item!r}"
            )
        out[name.strip()] = value
    return base.with_overrides(out)


def periods(value_s: float, dt_s: float, what: str) -> int:
    """``value_s`` as a whole number of periods ``dt_s``; a ConfigError if it is not one.
    ``what`` names it: a sensor setting (``camera_latency_s``) or an option (``--latency-max``)."""
    n = round(value_s / dt_s)
    if abs(n * dt_s - value_s) > 1e-9:
        option = what.startswith("--")
        named = f"{what} {value_s:g} s" if option else f"sensor setting {what}={value_s:g} s"
        raise ConfigError(f"{named} must be a multiple of {dt_s:g} s")
    return n


def add_sensor_argument(parser: Any) -> None:
    """``--sensor NAME=VALUE``, shared by ``rda simulate``, ``rda vehicle`` and ``rda run``."""
    names = ", ".join(f"{k}={v:g}" for k, v in dataclasses.asdict(DEFAULT_CHAIN).items())
    parser.add_argument(
        "--sensor",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"change the camera/actuator chain (vehicle_sim/sensors.py); repeatable. "
        f"Defaults: {names}",
    )
