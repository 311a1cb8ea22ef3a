"""Driver steering models: the driver's front-wheel angle ``delta_d(t)`` [rad].

Each model is vectorised over time and carries a one-line description.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rda_base.errors import ScenarioError
from rda_base.units import RAD_PER_DEG

FloatArray = NDArray[np.float64]


class Driver:
    description = "driver"

    def __call__(self, t_s: FloatArray) -> FloatArray:
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantStep(Driver):
    """A steering step held for ever: a driver falling asleep (Fig. 9)."""

    angle_rad: float
    start_s: float = 0.0

    @property
    def description(self) -> str:  # type: ignore[override]
        return f"step of {self.angle_rad / RAD_PER_DEG:g} deg at {self.start_s:g} s, held"

    def __call__(self, t_s: FloatArray) -> FloatArray:
        return np.where(np.asarray(t_s) >= self.start_s, self.angle_rad, 0.0)


@dataclass(frozen=True)
class HoldThenCounterSteer(Driver):
    """Hold ``angle`` for ``hold_s``, then steer the opposite way (Fig. 2)."""

    angle_rad: float
    hold_s: float
    counter_rad: float

    @property
    def description(self) -> str:  # type: ignore[override]
        return (
            f"{self.angle_rad / RAD_PER_DEG:g} deg for {self.hold_s:g} s, "
            f"then {self.counter_rad / RAD_PER_DEG:g} deg"
        )

    def __call__(self, t_s: FloatArray) -> FloatArray:
        return np.where(np.asarray(t_s) < self.hold_s, self.angle_rad, self.counter_rad)


@dataclass(frozen=True)
class HoldThenReturn(Driver):
    """Hold a small angle, then steer back toward the centre and straighten (Fig. 10).

    ``angle`` until ``hold_s``; ramps of ``ramp_s`` to ``return_rad`` held for ``return_s``,
    to ``straighten_rad`` held for ``straighten_s`` (to take the heading back out), then to
    straight ahead.
    """

    angle_rad: float
    hold_s: float
    return_rad: float
    return_s: float
    straighten_rad: float = 0.0
    straighten_s: float = 0.0
    ramp_s: float = 0.5

    @property
    def description(self) -> str:  # type: ignore[override]
        return (
            f"{self.angle_rad / RAD_PER_DEG:g} deg until {self.hold_s:g} s, then "
            f"{self.return_rad / RAD_PER_DEG:g} deg for {self.return_s:g} s back toward the centre"
        )

    def __call__(self, t_s: FloatArray) -> FloatArray:
        t0, r = self.hold_s, self.ramp_s
        t1 = t0 + r + self.return_s
        t2 = t1 + r + self.straighten_s
        pts_t = [0.0, t0, t0 + r, t1, t1 + r, t2, t2 + r]
        a, b, c = self.angle_rad, self.return_rad, self.straighten_rad
        pts_v = [a, a, b, b, c, c, 0.0]
        return np.asarray(np.interp(np.asarray(t_s, dtype=float), pts_t, pts_v), dtype=float)


@dataclass(frozen=True)
class LaneChange(Driver):
    """A single lane change: one full sine period of steering of ``amplitude`` over
    ``duration_s`` starting at ``start_s``, which moves the car sideways and leaves its
    heading unchanged."""

    amplitude_rad: float
    start_s: float
    duration_s: float

    @property
    def description(self) -> str:  # type: ignore[override]
        return (
            f"lane change: +-{self.amplitude_rad / RAD_PER_DEG:g} deg sine "
            f"over {self.duration_s:g} s "
            f"at {self.start_s:g} s"
        )

    def __call__(self, t_s: FloatArray) -> FloatArray:
        tau = (np.asarray(t_s, dtype=float) - self.start_s) / self.duration_s
        inside = (tau >= 0.0) & (tau <= 1.0)
        return np.where(inside, self.amplitude_rad * np.sin(2 * np.pi * tau), 0.0)


@dataclass(frozen=True)
class ProfileDriver(Driver):
    """A steering profile read from a CSV file, linearly interpolated."""

    times_s: tuple[float, ...]
    angles_rad: tuple[float, ...]
    source: str = "profile"

    @property
    def description(self) -> str:  # type: ignore[override]
        return f"steering profile from {self.source} ({len(self.times_s)} points)"

    def __call__(self, t_s: FloatArray) -> FloatArray:
        return np.asarray(
            np.interp(np.asarray(t_s, dtype=float), self.times_s, self.angles_rad), dtype=float
        )


@dataclass(frozen=True)
class ScaledDriver(Driver):
    """Another driver, ``gain`` times as strong and ``time_scale`` times as slow:
    ``gain * base(t / time_scale)``. The Monte-Carlo campaign's driver variation."""

    base: Driver
    gain: float = 1.0
    time_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and math.isfinite(self.time_scale)):
            raise ScenarioError("driver gain and time scale must be finite")
        if not self.time_scale > 0:
            raise ScenarioError(f"driver time scale must be > 0, got {self.time_scale:g}")

    @property
    def description(self) -> str:  # type: ignore[override]
        return f"{self.base.description}, x{self.gain:g} in angle, x{self.time_scale:g} in time"

    def __call__(self, t_s: FloatArray) -> FloatArray:
        return np.asarray(self.gain * self.base(np.asarray(t_s) / self.time_scale), dtype=float)


#: accepted CSV columns: time, and the angle in rad or deg
PROFILE_TIME = "t_s"
PROFILE_ANGLES = {"delta_driver_rad": 1.0, "delta_driver_deg": RAD_PER_DEG}


def load_profile(path: str | Path) -> ProfileDriver:
    """Read ``t_s,delta_driver_rad`` (or ``delta_driver_deg``) rows from a CSV file.

    Raises
    ------
    ScenarioError
        If the file is missing, the header lacks the columns, a value is not a finite
        number, or the times are not strictly increasing.
    """
    path = Path(path)
    expected = f"a header '{PROFILE_TIME},delta_driver_rad' (or delta_driver_deg)"
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            angle_col = next((c for c in PROFILE_ANGLES if c in fields), None)
            if PROFILE_TIME not in fields or angle_col is None:
                raise ScenarioError(f"steering profile {path}: expected {expected}, got {fields}")
            times, angles = [], []
            for lineno, row in enumerate(reader, start=2):
                try:
                    t = float(row[PROFILE_TIME])
                    a = float(row[angle_col]) * PROFILE_ANGLES[angle_col]
                except (TypeError, ValueError):
                    raise ScenarioError(
                        f"steering profile {path}, line {lineno}: expected two numbers, "
                        f"got {row.get(PROFILE_TIME)!r}, {row.get(angle_col)!r}"
                    ) from None
                if not (math.isfinite(t) and math.isfinite(a)):
                    raise ScenarioError(f"steering profile {path}, line {lineno}: not finite")
                times.append(t)
                angles.append(a)
    except FileNotFoundError:
        raise ScenarioError(f"steering profile {path} does not exist") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ScenarioError(f"steering profile {path} cannot be read: {exc}") from None
    if len(times) < 2:
        raise ScenarioError(f"steering profile {path}: expected at least 2 rows, got {len(times)}")
    if any(b <= a for a, b in itertools.pairwise(times)):
        raise ScenarioError(f"steering profile {path}: times must be strictly increasing")
    return ProfileDriver(tuple(times), tuple(angles), source=path.name)
