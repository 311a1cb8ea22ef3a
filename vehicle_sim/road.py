"""Road curvature along a run: straight roads and constant curves.

The cross-section (lane widths, the safe limit ``y_L``, the road border) is in
:mod:`vehicle_model.highway`, which the ECU and the car both know.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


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

