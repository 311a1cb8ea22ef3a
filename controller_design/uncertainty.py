"""Multiplicative model uncertainty, eqs. (22)-(23) and Fig. 7.

``G = (1 + W_m Delta) G_hat`` with ``|Delta(jw)| <= 1``. This module computes the true
envelope ``max |G/G_hat - 1|`` over a grid of Table 1's ranges, checks a weight against it,
and fits a weight of the paper's shape to it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import control as ct
import numpy as np
from numpy.typing import NDArray

from vehicle_model.model import vehicle_road_model
from vehicle_model.params import VehicleParams

FloatArray = NDArray[np.float64]

#: frequency grid for all checks [rad/s]
OMEGA = np.logspace(-3, 3, 400)


def frequency_response(sys: ct.LTI, omega: FloatArray = OMEGA) -> NDArray[np.complex128]:
    return np.asarray(np.squeeze(sys(1j * omega)), dtype=np.complex128)


def plant_tf(p: VehicleParams) -> ct.StateSpace:
    """The full 4th-order model of eq. (8), delta -> y_la."""
    mdl = vehicle_road_model(p)
    return ct.ss(mdl.A, mdl.B, mdl.C, 0.0)


@dataclass(frozen=True)
class Envelope:
    omega: FloatArray  #: [rad/s]
    relative_error: FloatArray  #: max over the grid of |G/G_hat - 1|
    worst: tuple[VehicleParams, ...]  #: the parameter set that attains it, per frequency


def relative_error_envelope(
    G_hat: ct.LTI, plants: Iterable[VehicleParams], omega: FloatArray = OMEGA
) -> Envelope:
    """Fig. 7: ``max_p |G_p(jw)/G_hat(jw) - 1|`` over the parameter sets ``plants``."""
    gh = frequency_response(G_hat, omega)
    env = np.zeros_like(omega)
    worst: list[VehicleParams | None] = [None] * len(omega)
    for p in plants:
        rel = np.abs(frequency_response(plant_tf(p), omega) / gh - 1.0)
        better = rel > env
        env = np.where(better, rel, env)
        for i in np.flatnonzero(better):
            worst[i] = p
    return Envelope(omega=omega, relative_error=env, worst=tuple(w for w in worst if w))


@dataclass(frozen=True)
class BoundCheck:
    holds: bool
    worst_ratio: float  #: max_w envelope / |W_m|; the bound holds iff <= 1
    omega_worst_rad_s: float
    fraction_of_frequencies_violated: float
    violating_plants: int  #: how many grid points exceed |W_m| somewhere
    plants_checked: int
    worst_plant: VehicleParams | None = None  #: where the ratio is largest


def check_bound(
    W_m: ct.TransferFunction,
    G_hat_for: dict[float, ct.LTI] | ct.LTI,
    plants: Iterable[VehicleParams],
    omega: FloatArray = OMEGA,
) -> BoundCheck:
    """Does ``|W_m|`` bound ``|G/G_hat - 1|`` at every plant in ``plants`` (Fig. 7)?

    ``G_hat_for`` is one design model, or a map speed -> design model for a design scheduled
    on speed (each plant is then compared with the model of its own speed band).
    """
    wm = np.abs(frequency_response(W_m, omega))
    worst_ratio = 0.0
    omega_worst = float(omega[0])
    violated = np.zeros(omega.shape, dtype=bool)
    bad = 0
    n = 0
    worst_plant: VehicleParams | None = None
    for p in plants:
        G_hat = G_hat_for if not isinstance(G_hat_for, dict) else G_hat_for[p.u]
        rel = np.abs(frequency_response(plant_tf(p), omega) / frequency_response(G_hat, omega) - 1)
        ratio = rel / wm
        n += 1
        over = ratio > 1.0
        violated |= over
        bad += bool(over.any())
        i = int(np.argmax(ratio))
        if ratio[i] > worst_ratio:
            worst_ratio, omega_worst, worst_plant = float(ratio[i]), float(omega[i]), p
    return BoundCheck(
        holds=worst_ratio <= 1.0,
        worst_ratio=worst_ratio,
        omega_worst_rad_s=omega_worst,
        fraction_of_frequencies_violated=float(violated.mean()),
        violating_plants=bad,
        plants_checked=n,
        worst_plant=worst_plant,
    )


def fit_weight(env: Envelope, margin: float = 1.05) -> ct.TransferFunction:
    """A weight of eq. (23)'s shape, ``W(s) = ((sqrt(k_hf) s + sqrt(k_dc) w_c) / (s + w_c))^2``,
    that bounds ``margin * envelope`` at every grid frequency with the least log-area.

    The DC and high-frequency levels come from the envelope; the corner ``w_c`` is searched
    and the whole weight scaled up just enough to cover the envelope everywhere.
    """
    s = ct.tf([1.0, 0.0], [1.0])
    target = margin * env.relative_error
    k_dc = float(np.max(target[:20]))
    k_hf = float(max(np.max(target[-40:]), 1e-3))
    best: tuple[float, ct.TransferFunction] | None = None
    for w_c in np.logspace(-2, 2.5, 181):
        W = ((np.sqrt(k_hf) * s + np.sqrt(k_dc) * w_c) / (s + w_c)) ** 2
        mag = np.abs(frequency_response(W, env.omega))
        W = W * max(1.0, float(np.max(target / mag)))
        area = float(np.sum(np.log(np.abs(frequency_response(W, env.omega)))))
        if best is None or area < best[0]:
            best = (area, W)
    assert best is not None
    return best[1]
