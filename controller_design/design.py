"""The whole controller design: model, uncertainty check, H-infinity synthesis, reduction,
discretisation and certification. Needs slycot (``pip install .[design]``).

Two variants:

``paper``
    Faithful to the paper: one controller for the whole speed range, designed on the nominal
    reduced model at 25 m/s with the paper's weights and ``W_m`` of eq. (23).
``scheduled`` (the default)
    One controller per 5 m/s speed band, scheduled on the measured speed. In each band the
    design model is the reduced model at the band centre with its gain centred in the band's
    spread of DC gains, ``W_m`` is fitted to the true envelope of ``|G/G_hat - 1|`` over the
    band x Table 1, and ``W_u`` is re-shaped (see :func:`scheduled_weights`). Why: the paper's
    ``W_m`` does not bound the true error (measured: ~3.9x at 35 m/s), its DC error over the
    whole speed range exceeds 100 % (so no controller with ``T(0) = 1`` can satisfy
    ``|W_m T| < 1``), and the faithful controller destabilises some corners of Table 1.
"""

from __future__ import annotations

import importlib.metadata
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np

from controller_design.reduction import discretise, residualise_fast_modes
from controller_design.synthesis import sensitivity_peaks, synthesize
from controller_design.uncertainty import (
    OMEGA,
    BoundCheck,
    check_bound,
    fit_weight,
    plant_tf,
    relative_error_envelope,
)
from controller_design.weights import Weights, paper_weights
from gateway.controller import StateSpaceMatrices
from timing import GATEWAY_PERIOD_S
from vehicle_model.params import (
    CHECK_SPEEDS_MPS,
    NOMINAL,
    VehicleParams,
    table1_corners,
    table1_grid,
)
from vehicle_model.reduced import reduced_model

VARIANTS = ("scheduled", "paper")
DEFAULT_DT_S = GATEWAY_PERIOD_S  #: the controllers are designed for the gateway period
SCHEDULED_EDGES_MPS = (15.0, 20.0, 25.0, 30.0, 35.0)


def scheduled_weights() -> Weights:
    """The paper's weights with ``W_u = 30 (s + 0.1) / (s + 10)`` instead of ``10 (s+1)/(s+10)``.

    With the paper's ``W_u`` the driver-to-actuator channel pins ``gamma >= |W_u(0) W_d(0)| = 1``
    (see :mod:`controller_design.synthesis`), so the optimiser has no incentive to shape the
    rest of the loop, and the closed loop keeps ~8 rad/s of bandwidth where the reduced model's
    error is ~100 %. Penalising the correction 3x more at high frequency and 10x less at DC (a
    constant driver offset must be cancelled anyway) brings ``|W_m T|`` below 1 in every band.
    """
    s = ct.tf([1.0, 0.0], [1.0])
    return paper_weights().with_(W_u=30 * (s + 0.1) / (s + 10))


@dataclass
class BandDesign:
    u_lo_mps: float
    u_hi_mps: float
    u_design_mps: float
    gain_centring: float  #: design model = gain_centring * G_hat(nominal, u_design)
    G_hat: ct.StateSpace
    weights: Weights
    K_full: ct.StateSpace  #: as hinfsyn returned it
    K: ct.StateSpace  #: reduced, continuous
    K_d: ct.StateSpace  #: reduced, discrete
    gamma: float
    robust_stability_peak: float
    T_peak: float
    bound: BoundCheck


@dataclass
class CornerResult:
    params: VehicleParams
    stable_continuous: bool
    stable_discrete: bool
    max_real_pole: float
    max_abs_z: float


@dataclass
class DesignReport:
    variant: str
    dt_s: float
    bands: list[BandDesign]
    corners: list[CornerResult] = field(default_factory=list)
    paper_bound: BoundCheck | None = None

    @property
    def gamma(self) -> float:
        return max(b.gamma for b in self.bands)

    @property
    def robust_stability_peak(self) -> float:
        return max(b.robust_stability_peak for b in self.bands)

    @property
    def stable_at_all_corners(self) -> bool:
        return all(c.stable_continuous and c.stable_discrete for c in self.corners)

    @property
    def uncertainty_bound_holds(self) -> bool:
        return all(b.bound.holds for b in self.bands)

    def to_json(self) -> dict[str, Any]:
        return {
            "variant": self.variant,
            "gamma": self.gamma,
            "robust_stability_peak": self.robust_stability_peak,
            "controller_order": max(b.K_d.nstates for b in self.bands),
            "controller_order_before_reduction": max(b.K_full.nstates for b in self.bands),
            "sample_time_s": self.dt_s,
            "stable_at_all_corners": self.stable_at_all_corners,
            "stable_at_all_corners_continuous": all(c.stable_continuous for c in self.corners),
            "stable_at_all_corners_discrete": all(c.stable_discrete for c in self.corners),
            "unstable_corners": [
                _params_json(c.params)
                for c in self.corners
                if not (c.stable_continuous and c.stable_discrete)
            ],
            "corners_checked": len(self.corners),
            "uncertainty_bound_holds": self.uncertainty_bound_holds,
            "paper_W_m_bound": None if self.paper_bound is None else _bound_json(self.paper_bound),
            "bands": [
                {
                    "speed_band_mps": [b.u_lo_mps, b.u_hi_mps],
                    "design_speed_mps": b.u_design_mps,
                    "gain_centring": b.gain_centring,
                    "gamma": b.gamma,
                    "robust_stability_peak": b.robust_stability_peak,
                    "T_peak": b.T_peak,
                    "controller_order": b.K_d.nstates,
                    "uncertainty_bound": _bound_json(b.bound),
                    "W_m": b.weights.as_dict()["W_m"],
                }
                for b in self.bands
            ],
        }

    def band_for_speed(self, speed_mps: float) -> BandDesign:
        edges = [b.u_hi_mps for b in self.bands][:-1]
        return self.bands[int(np.searchsorted(edges, speed_mps, side="right"))]

    def export(self, speed_mps: float) -> dict[str, Any]:
        """The ``rda design --export`` object for the controller used at ``speed_mps``."""
        return export_band(self.band_for_speed(speed_mps), self.variant, self.dt_s)

    def bank(self) -> dict[str, Any]:
        """All bands, in the format :func:`gateway.controller.load_bank` reads."""
        return {
            "variant": self.variant,
            "sample_time_s": self.dt_s,
            "bands": [export_band(b, self.variant, self.dt_s) for b in self.bands],
            "versions": _versions(),
        }


def _params_json(p: VehicleParams) -> dict[str, float]:
    return {"m": p.m, "Iz": p.Iz, "Cf": p.Cf, "Cr": p.Cr, "u": p.u}


def _bound_json(b: BoundCheck) -> dict[str, Any]:
    return {
        "holds": b.holds,
        "worst_ratio": b.worst_ratio,
        "omega_worst_rad_s": b.omega_worst_rad_s,
        "fraction_of_frequencies_violated": b.fraction_of_frequencies_violated,
        "violating_plants": b.violating_plants,
        "plants_checked": b.plants_checked,
        "worst_plant": None if b.worst_plant is None else _params_json(b.worst_plant),
    }


def _versions() -> dict[str, str]:
    out = {}
    for dist in ("control", "slycot", "numpy", "scipy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _ss_json(K: ct.StateSpace) -> dict[str, Any]:
    return StateSpaceMatrices(
        np.asarray(K.A), np.asarray(K.B), np.asarray(K.C), np.asarray(K.D)
    ).to_json()


def export_band(b: BandDesign, variant: str, dt_s: float) -> dict[str, Any]:
    disc = _ss_json(b.K_d)
    disc["dt"] = dt_s
    return {
        "variant": variant,
        "input": "e = y_d - y_la [m]",
        "output": "delta_C [rad]",
        "speed_band_mps": [b.u_lo_mps, b.u_hi_mps],
        "design_speed_mps": b.u_design_mps,
        "continuous": _ss_json(b.K),
        "discrete": disc,
        "gamma": b.gamma,
        "robust_stability_peak": b.robust_stability_peak,
        "design_model": {"gain_centring": b.gain_centring, **_ss_json(b.G_hat)},
        "weights": b.weights.as_dict(),
        "python_control_version": _versions()["control"],
        "slycot_version": _versions()["slycot"],
    }


def _band_plants(lo: float, hi: float, points: int = 3) -> list[VehicleParams]:
    speeds = tuple(float(u) for u in np.linspace(lo, hi, 3))
    return list(table1_grid(points, speeds_mps=speeds))


def centre_gain(G_hat: ct.StateSpace, plants: Sequence[VehicleParams]) -> float:
    """The gain k that minimises the low-frequency ``max |G/(k G_hat) - 1|`` over ``plants``.

    At DC the ratio is real, ``g in [g_lo, g_hi]``; ``k = (g_lo + g_hi) / 2`` centres it.
    """
    omega = np.array([1e-3])
    gh = np.squeeze(G_hat(1j * omega))
    ratios = [float(np.real(np.squeeze(plant_tf(p)(1j * omega)) / gh)) for p in plants]
    return 0.5 * (min(ratios) + max(ratios))


def design_band(
    lo: float,
    hi: float,
    u_design: float,
    weights: Weights,
    dt_s: float,
    fit: bool,
    centre: bool,
) -> BandDesign:
    r = reduced_model(NOMINAL.replace(u=u_design))
    G0 = ct.ss(r.A, r.B, r.C, 0.0)  # (20)
    plants = _band_plants(lo, hi)
    k = centre_gain(G0, plants) if centre else 1.0
    G_hat = k * G0
    if fit:
        weights = weights.with_(W_m=fit_weight(relative_error_envelope(G_hat, plants)))
    bound = check_bound(weights.W_m, G_hat, plants)
    syn = synthesize(G_hat, weights)
    K = residualise_fast_modes(syn.K)
    rs, t_peak = sensitivity_peaks(G_hat, K, weights.W_m, OMEGA)
    return BandDesign(
        u_lo_mps=lo,
        u_hi_mps=hi,
        u_design_mps=u_design,
        gain_centring=k,
        G_hat=G_hat,
        weights=weights,
        K_full=syn.K,
        K=K,
        K_d=discretise(K, dt_s),
        gamma=syn.gamma,
        robust_stability_peak=rs,
        T_peak=t_peak,
        bound=bound,
    )


def check_corners(
    report: DesignReport, speeds_mps: tuple[float, ...] = CHECK_SPEEDS_MPS
) -> list[CornerResult]:
    """Closed-loop stability with the *full* 4th-order model (eq. 8) at every Table 1 corner,
    continuous and at the gateway rate (ZOH plant, discrete controller)."""
    out = []
    for p in table1_corners(speeds_mps):
        band = report.band_for_speed(p.u)
        G = plant_tf(p)
        cl = ct.feedback(G * band.K, 1)
        max_re = float(np.max(np.real(cl.poles())))
        cl_d = ct.feedback(ct.sample_system(G, report.dt_s, method="zoh") * band.K_d, 1)
        max_z = float(np.max(np.abs(cl_d.poles())))
        out.append(CornerResult(p, max_re < 0.0, max_z < 1.0, max_re, max_z))
    return out


def design(
    variant: str = "scheduled",
    dt_s: float = DEFAULT_DT_S,
    progress: Callable[[str], None] | None = None,
) -> DesignReport:
    """Run the whole design for ``variant`` and certify it."""
    say = progress or (lambda _msg: None)
    if variant == "paper":
        say("synthesising the paper's controller (nominal G_hat at 25 m/s, eq. 23 W_m)")
        bands = [design_band(15.0, 35.0, NOMINAL.u, paper_weights(), dt_s, fit=False, centre=False)]
        # The paper's claim, checked as stated: one G_hat, Table 1 including speed.
        bands[0].bound = check_bound(paper_weights().W_m, bands[0].G_hat, list(table1_grid(3)))
        report = DesignReport(variant, dt_s, bands)
    elif variant == "scheduled":
        bands = []
        edges = SCHEDULED_EDGES_MPS
        for lo, hi in itertools.pairwise(edges):
            say(f"synthesising band {lo:.0f}-{hi:.0f} m/s")
            bands.append(
                design_band(lo, hi, 0.5 * (lo + hi), scheduled_weights(), dt_s, True, True)
            )
        report = DesignReport(variant, dt_s, bands)
        r = reduced_model(NOMINAL)
        report.paper_bound = check_bound(
            paper_weights().W_m, ct.ss(r.A, r.B, r.C, 0.0), list(table1_grid(3))
        )
    else:
        raise ValueError(f"unknown design variant {variant!r}; expected one of {VARIANTS}")
    say("checking closed-loop stability at Table 1 corners x {15, 25, 35} m/s")
    report.corners = check_corners(report)
    return report
