"""The gateway's model of the car: the reduced 2-state model of eqs. (20)-(21).

``G_hat(s) = (f1 s + f0) / s^2`` from front-wheel angle [rad] to look-ahead offset [m]. This is
the ECU's calibration; the gateway never sees the true plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vehicle_model.params import VehicleParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ReducedModel:
    """State space of eq. (20): ``A_hat = [[0, u], [0, 0]]``, ``C_hat = [1, 0]``."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    f0: float  #: DC gain of s^2 G_hat [m/(rad s^2)]
    f1: float  #: [m/(rad s)]


def understeer_gradient(p: VehicleParams) -> float:
    """K_us = m (b Cr - a Cf) / (l Cf Cr) [rad s^2/m] (below eq. 20)."""
    return p.m * (p.b * p.Cr - p.a * p.Cf) / (p.l * p.Cf * p.Cr)


def reduced_model(p: VehicleParams, keep_mass_term: bool = True) -> ReducedModel:
    """Eqs. (20)-(21).

    ``keep_mass_term=False`` drops ``m_r u / Cr`` from f1, the paper's simplification in (21);
    by default it is kept, since it costs nothing.
    """
    f0 = 1.0 / (p.l / p.u**2 + understeer_gradient(p))  # (21)
    m_r = p.m * p.a / p.l
    lead = (p.x_la + p.b) / p.u - (m_r * p.u / p.Cr if keep_mass_term else 0.0)
    f1 = lead * f0  # (21)
    A = np.array([[0.0, p.u], [0.0, 0.0]])  # (20)
    B = np.array([[lead * f0], [f0 / p.u]])  # (20)
    C = np.array([[1.0, 0.0]])
    return ReducedModel(A=A, B=B, C=C, f0=f0, f1=f1)
