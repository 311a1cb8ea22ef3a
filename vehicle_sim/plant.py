"""The "truth" plant the vehicle simulator integrates, linear (eq. 8) or nonlinear (eq. 3).

Both carry one extra state, the CG's lateral offset ``y_cg`` from the road centreline, which
is what decides whether the car has left the road: ``y_cg' = v + u psi_VR`` (linear) or
``u sin psi_VR + v cos psi_VR`` (nonlinear).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vehicle_model.discretise import zoh
from vehicle_model.model import bicycle_coefficients, vehicle_road_model
from vehicle_model.params import VehicleParams

FloatArray = NDArray[np.float64]
Y_LA, Y_CG = 2, 4  #: rows of the linear plant's state [v, r, y_la, psi_VR, y_cg]


class Plant(Protocol):
    params: VehicleParams
    dt_s: float

    def reset(self, y0_m: float = 0.0) -> None: ...

    def step(self, delta_rad: float, curvature_per_m: float) -> None: ...

    @property
    def y_la_m(self) -> float: ...

    @property
    def y_cg_m(self) -> float: ...


def linear_plant_matrices(params: VehicleParams) -> tuple[FloatArray, FloatArray]:
    """``A`` (5x5) and ``B`` (5x2, inputs ``[delta, w]``) of eq. (8) plus ``y_cg``."""
    mdl = vehicle_road_model(params)
    A = np.zeros((5, 5))
    A[:4, :4] = mdl.A
    A[4, :] = [1.0, 0.0, 0.0, params.u, 0.0]  # y_cg' = v + u psi_VR
    B = np.zeros((5, 2))
    B[:4, 0:1] = mdl.B
    B[:4, 1:2] = mdl.E
    return A, B


@dataclass(frozen=True)
class PeriodMaps:
    """``sub`` exact plant steps of a stack of ``N`` linear plants, lifted to one period.

    With the plant's ZOH ``x+ = Ad x + Bd u`` and ``u[j] = [delta_j, w_j]`` held over plant
    step ``j`` of the period, exactly (products of the same ``Ad`` and ``Bd``)::

        x after the period     = Ad^sub x + sum_j Ad^(sub-1-j) Bd u[j]     = phi x + sum_j g[j] u[j]
        x after m = 1..sub steps = Ad^m x + sum_(j<m) Ad^(m-1-j) Bd u[j]   = power[m-1] x + ...

    Shapes: ``phi`` (N, 5, 5); ``g`` (sub, N, 5, 2); ``power`` (sub, N, 5, 5);
    ``h`` (sub, sub, N, 5, 2) with ``h[m-1, j] = Ad^(m-1-j) Bd`` for ``j < m``, else zero.
    """

    phi: FloatArray
    g: FloatArray
    power: FloatArray
    h: FloatArray


def lift_period(Ad: FloatArray, Bd: FloatArray, sub: int) -> PeriodMaps:
    """:class:`PeriodMaps` of plants ``Ad`` (N, 5, 5), ``Bd`` (N, 5, 2) over ``sub`` steps."""
    powers = [np.broadcast_to(np.eye(Ad.shape[-1]), Ad.shape).copy()]
    for _ in range(sub):
        powers.append(powers[-1] @ Ad)
    P = np.stack(powers)  # (sub+1, N, 5, 5): Ad^j
    PB = P[:sub] @ Bd[None]  # (sub, N, 5, 2): Ad^j Bd
    h = np.zeros((sub, *PB.shape))
    for m in range(1, sub + 1):
        for j in range(m):
            h[m - 1, j] = PB[m - 1 - j]
    return PeriodMaps(phi=P[sub], g=PB[::-1].copy(), power=P[1:], h=h)


class LinearPlant:
    """Eq. (8) plus ``y_cg``, stepped exactly (zero-order hold on the inputs)."""

    def __init__(self, params: VehicleParams, dt_s: float) -> None:
        self.params = params
        self.dt_s = dt_s
        A, B = linear_plant_matrices(params)
        # exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]], on numpy alone (no scipy at start-up)
        self._Ad, self._Bd = zoh(A, B, dt_s)
        self.x = np.zeros(5)

    def reset(self, y0_m: float = 0.0) -> None:
        self.x[:] = 0.0
        self.x[2] = y0_m
        self.x[4] = y0_m

    def step(self, delta_rad: float, curvature_per_m: float) -> None:
        self.x = self._Ad @ self.x + self._Bd @ np.array([delta_rad, curvature_per_m])

    @property
    def y_la_m(self) -> float:
        return float(self.x[Y_LA])

    @property
    def y_cg_m(self) -> float:
        return float(self.x[Y_CG])


class LinearPair:
    """A car's truth plant and its shadow (the driver alone), both :class:`LinearPlant` of the
    same car, advanced one period of ``sub`` plant steps at a time in closed form
    (:class:`PeriodMaps`, N = 1): the same ZOH steps, summed exactly, in a few products."""

    def __init__(self, truth: LinearPlant, shadow: LinearPlant, sub: int) -> None:
        if not (np.array_equal(truth._Ad, shadow._Ad) and np.array_equal(truth._Bd, shadow._Bd)):
            raise ValueError("expected the truth and the shadow plant of one car")
        self.truth, self.shadow = truth, shadow
        maps = lift_period(truth._Ad[None], truth._Bd[None], sub)
        self._phi = maps.phi[0]  # (5, 5)
        self._gd = maps.g[:, 0, :, 0].T.copy()  # (5, sub): the driver's angle at each step
        self._gw = maps.g[:, 0, :, 1].T.copy()  # ... the road's curvature
        self._gc = self._gd.sum(axis=1)  # the correction, held over the period
        self._r = maps.power[:, 0, Y_CG, :].copy()  # (sub, 5): y_cg after 1..sub steps
        self._hd = maps.h[:, :, 0, Y_CG, 0].copy()  # (sub, sub)
        self._hw = maps.h[:, :, 0, Y_CG, 1].copy()
        self._hc = self._hd.sum(axis=1)

    def advance(self, delta_d: FloatArray, w: FloatArray, correction_rad: float) -> float:
        """One period: the driver's angle ``delta_d`` and the road's curvature ``w`` at each
        plant step, the correction held over it (the truth only). Returns the largest
        ``|y_cg|`` of the truth after each of the steps."""
        car, shadow = self.truth.x, self.shadow.x
        drive = self._gd @ delta_d
        y_cg = self._r @ car
        y_cg += self._hd @ delta_d
        y_cg += self._hc * correction_rad
        if w.any():
            drive += self._gw @ w
            y_cg += self._hw @ w
        self.truth.x = self._phi @ car + drive + self._gc * correction_rad
        self.shadow.x = self._phi @ shadow + drive
        return float(np.abs(y_cg).max())


class NonlinearPlant:
    """The single-track handling model with the look-ahead kinematics of eq. (3), RK4.

    States ``[v, r, y_la, psi_V, psi_R, y_cg]`` with ``psi_V' = r`` and ``psi_R' = -u w``
    (eqs. 6-7), so ``psi_VR = psi_V + psi_R`` matches the linear model.
    """

    def __init__(self, params: VehicleParams, dt_s: float) -> None:
        self.params = params
        self.dt_s = dt_s
        self._coef = bicycle_coefficients(params)
        self.x = np.zeros(6)

    def reset(self, y0_m: float = 0.0) -> None:
        self.x[:] = 0.0
        self.x[2] = y0_m
        self.x[5] = y0_m

    def _f(self, x: tuple[float, ...], delta: float, w: float) -> tuple[float, ...]:
        # Plain floats: six states do not pay numpy's per-call overhead.
        a11, a12, a21, a22, b11, b21 = self._coef
        u, x_la = self.params.u, self.params.x_la
        v, r, _, psi_v, psi_r, _ = x
        s_v, c_v, s_r, c_r = math.sin(psi_v), math.cos(psi_v), math.sin(psi_r), math.cos(psi_r)
        # (3), plus the look-ahead point's own motion along a curved road (see model.py: E)
        y_la_dot = (-v * s_v + u * c_v) * s_r + (u * s_v + v * c_v + x_la * r) * c_r
        y_la_dot -= x_la * u * w
        psi = psi_v + psi_r
        return (
            a11 * v + a12 * r + b11 * delta,
            a21 * v + a22 * r + b21 * delta,
            y_la_dot,
            r,
            -u * w,  # (7)
            u * math.sin(psi) + v * math.cos(psi),
        )

    def step(self, delta_rad: float, curvature_per_m: float) -> None:
        h = self.dt_s
        x = tuple(float(q) for q in self.x)
        d, w = delta_rad, curvature_per_m
        k1 = self._f(x, d, w)
        k2 = self._f(tuple(a + 0.5 * h * b for a, b in zip(x, k1, strict=True)), d, w)
        k3 = self._f(tuple(a + 0.5 * h * b for a, b in zip(x, k2, strict=True)), d, w)
        k4 = self._f(tuple(a + h * b for a, b in zip(x, k3, strict=True)), d, w)
        self.x = np.array(
            [
                a + (h / 6.0) * (p + 2 * q + 2 * r + s)
                for a, p, q, r, s in zip(x, k1, k2, k3, k4, strict=True)
            ]
        )

    @property
    def y_la_m(self) -> float:
        return float(self.x[2])

    @property
    def y_cg_m(self) -> float:
        return float(self.x[5])


PLANTS = {"linear": LinearPlant, "nonlinear": NonlinearPlant}


def make_plant(kind: str, params: VehicleParams, dt_s: float) -> Plant:
    try:
        cls = PLANTS[kind]
    except KeyError:
        from rda_base.errors import ConfigError

        raise ConfigError(f"unknown plant {kind!r}; expected one of: {', '.join(PLANTS)}") from None
    plant: Plant = cls(params, dt_s)  # type: ignore[assignment]  # both satisfy Plant
    return plant
