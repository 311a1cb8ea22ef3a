"""The linear vehicle-road model of eq. (8) and its transfer function, eq. (9).

States ``x = [v, r, y_la, psi_VR]``; inputs ``delta`` (front-wheel angle [rad]) and road
curvature ``w = 1/R`` [1/m]; output ``y_la`` [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vehicle_model.params import VehicleParams

FloatArray = NDArray[np.float64]



@dataclass(frozen=True)
class VehicleRoadModel:
    """``x' = A x + B delta + E w``, ``y_la = C x`` (eq. 8)."""

    A: FloatArray
    B: FloatArray  # (4, 1)
    E: FloatArray  # (4, 1)
    C: FloatArray  # (1, 4)


def bicycle_coefficients(p: VehicleParams) -> tuple[float, float, float, float, float, float]:
    """a11, a12, a21, a22, b11, b21 of the single-track model (eq. 8)."""
    a11 = -(p.Cr + p.Cf) / (p.m * p.u)
    a12 = (p.b * p.Cr - p.a * p.Cf) / (p.m * p.u) - p.u
    a21 = (p.b * p.Cr - p.a * p.Cf) / (p.Iz * p.u)
    a22 = -(p.b**2 * p.Cr + p.a**2 * p.Cf) / (p.Iz * p.u)
    b11 = p.Cf / p.m
    b21 = p.a * p.Cf / p.Iz
    return a11, a12, a21, a22, b11, b21


def vehicle_road_model(p: VehicleParams) -> VehicleRoadModel:
    """Matrices of eq. (8). Rows 3 and 4 are the look-ahead kinematics, eqs. (4) and (7)."""
    a11, a12, a21, a22, b11, b21 = bicycle_coefficients(p)
    A = np.array(
        [
            [a11, a12, 0.0, 0.0],
            [a21, a22, 0.0, 0.0],
            [1.0, p.x_la, 0.0, p.u],  # (4): y_la' = v + x_la r + u psi_VR
            [0.0, 1.0, 0.0, 0.0],  # (7): psi_VR' = r - u w  (the -u w is in E)
        ]
    )
    B = np.array([[b11], [b21], [0.0], [0.0]])
    # The seed prints E = [0, 0, 0, -u]^T. From the physics, y_la = y_cg + x_la psi_VR (the
    # curve's sagitta is constant and dropped), so differentiating along a road of curvature
    # w gives y_la' = v + u psi_VR + x_la r - x_la u w. The seed's E drops that last term,
    # which makes a car that follows a curve perfectly appear to drift by x_la u w [m/s].
    # We keep it; on straight roads (w = 0: every scenario of the paper) the two agree.
    E = np.array([[0.0], [0.0], [-p.x_la * p.u], [-p.u]])
    C = np.array([[0.0, 0.0, 1.0, 0.0]])
    return VehicleRoadModel(A=A, B=B, E=E, C=C)


def transfer_coefficients(p: VehicleParams) -> tuple[FloatArray, FloatArray]:
    """Numerator ``[m2, m1, m0]`` and denominator ``[n2, n1, n0]`` of eq. (9).

    ``G(s) = (m2 s^2 + m1 s + m0) / (s^2 (n2 s^2 + n1 s + n0))``, derived by hand from eq. (8)
    with the handling block ``[[a11, a12], [a21, a22]]`` (n2 = 1).
    """
    a11, a12, a21, a22, b11, b21 = bicycle_coefficients(p)
    # y_la = (V + x_la R) + u Psi,  s Psi = R,  so  s^2 Y = s (V + x_la R) + u R.
    # (sI - A2)^-1 b: V = ((s - a22) b11 + a12 b21)/den, R = ((s - a11) b21 + a21 b11)/den.
    n = np.array([1.0, -(a11 + a22), a11 * a22 - a12 * a21])
    v_num = np.array([b11, -a22 * b11 + a12 * b21])
    r_num = np.array([b21, -a11 * b21 + a21 * b11])
    # s (V + x_la R) + u R  ->  numerator of s^2 Y
    m = np.polyadd(np.polymul([1.0, 0.0], v_num + p.x_la * r_num), p.u * r_num)
    return np.asarray(m, dtype=float), n
