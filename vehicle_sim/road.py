"""Road geometry and curvature: the one place the safe limit and the road border are set.

The lateral coordinate ``y`` is measured from the centre of a two-lane highway carriageway
(positive left). Values follow common European motorway practice:

* two lanes of 3.75 m: the carriageway edge lines are at +-3.75 m. The safe limit ``y_L``
  is placed there: the look-ahead point should stay on the carriageway;
* a 2.5 m paved hard shoulder beyond each edge line: the pavement ends at +-6.25 m;
* a car of 1.8 m width: its CG is 0.9 m from its side, so a wheel leaves the pavement when
  ``|y_cg| > 6.25 - 0.9 = 5.35 m``. That is the ``road_border_m`` a run must not pass.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class HighwayGeometry:
    lane_width_m: float = 3.75
    lanes: int = 2
    shoulder_width_m: float = 2.5
    vehicle_half_width_m: float = 0.9

    @property
    def safe_limit_m(self) -> float:
        """``y_L``: half the carriageway width [m]."""
        return 0.5 * self.lanes * self.lane_width_m

    @property
    def road_border_m(self) -> float:
        """Largest ``|y_cg|`` with all wheels on the pavement [m]."""
        return self.safe_limit_m + self.shoulder_width_m - self.vehicle_half_width_m

    def lane_centre_m(self, lane: int) -> float:
        """Centre of lane ``lane`` (0 = rightmost) [m]."""
        return -self.safe_limit_m + (lane + 0.5) * self.lane_width_m


HIGHWAY = HighwayGeometry()


@dataclass(frozen=True)
class Road:
    """Road curvature ``w = 1/R`` [1/m] as a function of time along the run."""

    description: str
    curvature: Callable[[FloatArray], FloatArray]

    def curvature_at(self, t_s: FloatArray) -> FloatArray:
        return np.asarray(self.curvature(np.asarray(t_s, dtype=float)), dtype=float)


def straight() -> Road:
    return Road("straight", lambda t: np.zeros_like(t))


def constant_curvature(radius_m: float) -> Road:
    """A curve of radius ``radius_m`` [m] (positive: turning left)."""
    return Road(f"curve R={radius_m:g} m", lambda t: np.full_like(t, 1.0 / radius_m))


def curvature_profile(times_s: FloatArray, curvature_per_m: FloatArray) -> Road:
    """Piecewise-linear curvature through the given (time, curvature) points."""
    ts = np.asarray(times_s, dtype=float)
    ws = np.asarray(curvature_per_m, dtype=float)
    return Road("curvature profile", lambda t: np.interp(t, ts, ws))
