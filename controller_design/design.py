"""The whole controller design: model, uncertainty check, synthesis, reduction,
discretisation and certification. Needs slycot (``pip install .[design]``).

Three variants:

``leadlag`` (the default)
    One lead-lag per 5 m/s speed band, designed for the loop as it runs: a 25 Hz camera with
    latency, and the actuator's latency (see :mod:`controller_design.leadlag` for why).
``paper``
    Faithful to the paper: one controller for the whole speed range, designed on the nominal
    reduced model at 25 m/s with the paper's weights and ``W_m`` of eq. (23).
``hinf-2026`` (the default until issue 8; it was called ``scheduled``)
    One H-infinity controller per 5 m/s speed band, scheduled on the measured speed. In each
    band the design model is the reduced model at the band centre with its gain centred in the
    band's spread of DC gains, ``W_m`` is fitted to the true envelope of ``|G/G_hat - 1|`` over the
    band x Table 1, and ``W_u`` is re-shaped (see :func:`scheduled_weights`). Why: the paper's
    ``W_m`` does not bound the true error (measured: ~3.9x at 35 m/s), its DC error over the
    whole speed range exceeds 100 % (so no controller with ``T(0) = 1`` can satisfy
    ``|W_m T| < 1``), and the faithful controller destabilises some corners of Table 1.
    It assumed a camera sample every 10 ms; with the real camera its margins are too small.

Every variant is certified twice: the continuous and 100 Hz loops at Table 1's corners x
{15, 25, 35} m/s (the keys since the first design), and the sampled-data loop as it runs
(:mod:`controller_design.sampled_loop`) at every corner x 15..35 m/s in 1 m/s steps.
"""

from __future__ import annotations

import importlib.metadata
import itertools
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np

from controller_design.leadlag import LEAD_RATIO, LEADLAG_BANDS, leadlag
from controller_design.reduction import discretise, residualise_fast_modes
from controller_design.sampled_loop import (
    CornerMargins,
    DiscreteController,
    LoopTiming,
    certify_plant,
    worst,
)
from controller_design.synthesis import generalized_plant, sensitivity_peaks, synthesize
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

VARIANTS = ("leadlag", "hinf-2026", "paper")
DEFAULT_VARIANT = "leadlag"
DEFAULT_DT_S = GATEWAY_PERIOD_S  #: the controllers are designed for the gateway period
SCHEDULED_EDGES_MPS = (15.0, 20.0, 25.0, 30.0, 35.0)
#: the sampled-data certification's speed grid: 15..35 m/s in 1 m/s steps [m/s]
CERTIFY_SPEEDS_MPS: tuple[float, ...] = tuple(float(u) for u in range(15, 36))
#: camera latencies the loop must be stable for: [0, CAMERA_LATENCY_MAX_S] [s]
CAMERA_LATENCY_MAX_S = 0.1
#: how far the latency sweep looks, to report the real limit (CAM_MeasurementAge's range) [s]
CAMERA_LATENCY_SWEEP_S = 0.25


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
    timing: LoopTiming = field(default_factory=LoopTiming)
    camera_latency_max_s: float = CAMERA_LATENCY_MAX_S
    sampled: list[CornerMargins] = field(default_factory=list)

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
            **self.sampled_json(),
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

    def sampled_json(self) -> dict[str, Any]:
        """The sampled-data loop's certification (:mod:`controller_design.sampled_loop`)."""
        if not self.sampled:
            return {}
        res = self.sampled
        lowest = min(r.max_stable_camera_latency_s for r in res)
        certified = lowest if lowest >= 0.0 else None  # None: unstable even without latency

        def at(key: str) -> dict[str, Any]:
            w = worst(res, key)
            return {**_params_json(w.params), "value": float(getattr(w, key))}

        return {
            "loop_timing": _timing_json(self.timing),
            "camera_latency_max_s": self.camera_latency_max_s,
            "camera_latency_sweep_s": CAMERA_LATENCY_SWEEP_S,
            "certified_camera_latency_s": certified,
            "stable_to_camera_latency_max": certified is not None
            and certified >= self.camera_latency_max_s - 1e-9,
            "stable_sampled_default_chain": all(r.spectral_radius < 1.0 for r in res),
            "max_spectral_radius": max(r.spectral_radius for r in res),
            "min_delay_margin_s": min(r.delay_margin_s for r in res),
            "min_phase_margin_deg": min(r.phase_margin_deg for r in res),
            "min_gain_margin_db": min(r.gain_margin_db for r in res),
            "min_damping_ratio": min(r.min_damping for r in res),
            "min_damping_ratio_lane_keeping": min(r.min_damping_lane_keeping for r in res),
            "max_crossover_rad_s": max(r.crossover_rad_s for r in res),
            "worst": {
                "certified_camera_latency_s": at("max_stable_camera_latency_s"),
                "delay_margin_s": at("delay_margin_s"),
                "phase_margin_deg": at("phase_margin_deg"),
                "gain_margin_db": at("gain_margin_db"),
                "damping_ratio": at("min_damping"),
                "damping_ratio_lane_keeping": at("min_damping_lane_keeping"),
            },
            "sampled_plants_checked": len(res),
            "sampled_speeds_mps": sorted({r.params.u for r in res}),
        }

    def band_for_speed(self, speed_mps: float) -> BandDesign:
        edges = [b.u_hi_mps for b in self.bands][:-1]
        return self.bands[int(np.searchsorted(edges, speed_mps, side="right"))]

    def export(self, speed_mps: float) -> dict[str, Any]:
        """The ``rda design --export`` object for the controller used at ``speed_mps``."""
        out = export_band(self.band_for_speed(speed_mps), self.variant, self.dt_s)
        out["designed_for"] = {
            **_timing_json(self.timing),
            "certified_camera_latency_s": self.sampled_json().get("certified_camera_latency_s"),
        }
        return out

    def bank(self) -> dict[str, Any]:
        """All bands, in the format :func:`gateway.controller.load_bank` reads."""
        return {
            "variant": self.variant,
            "sample_time_s": self.dt_s,
            "bands": [export_band(b, self.variant, self.dt_s) for b in self.bands],
            "designed_for": _timing_json(self.timing),
            "versions": _versions(),
        }


def _params_json(p: VehicleParams) -> dict[str, float]:
    return {"m": p.m, "Iz": p.Iz, "Cf": p.Cf, "Cr": p.Cr, "u": p.u}


def _timing_json(t: LoopTiming) -> dict[str, float]:
    return {
        "gateway_period_s": t.dt_s,
        "camera_period_s": t.camera_period_s,
        "camera_latency_s": t.camera_latency_s,
        "actuator_latency_s": t.actuator_latency_s,
    }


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


def design_leadlag_band(
    lo: float, hi: float, u_design: float, crossover: float, dt_s: float
) -> BandDesign:
    """A lead-lag band (:mod:`controller_design.leadlag`), with the figures an H-infinity band
    reports:
    ``gamma`` is the H-infinity norm its loop reaches on the Fig. 8 interconnection with the
    ``hinf-2026`` weights, and ``|W_m T|`` uses ``W_m`` fitted to the band's true error."""
    r = reduced_model(NOMINAL.replace(u=u_design))
    G_hat = ct.ss(r.A, r.B, r.C, 0.0)  # (20)
    plants = _band_plants(lo, hi)
    weights = scheduled_weights()
    weights = weights.with_(W_m=fit_weight(relative_error_envelope(G_hat, plants)))
    bound = check_bound(weights.W_m, G_hat, plants)
    K = leadlag(u_design, crossover, LEAD_RATIO)
    P = generalized_plant(G_hat, weights)
    gamma = float(ct.linfnorm(P.lft(K, 1, 1))[0])
    rs, t_peak = sensitivity_peaks(G_hat, K, weights.W_m, OMEGA)
    return BandDesign(
        u_lo_mps=lo,
        u_hi_mps=hi,
        u_design_mps=u_design,
        gain_centring=1.0,
        G_hat=G_hat,
        weights=weights,
        K_full=K,
        K=K,
        K_d=discretise(K, dt_s),
        gamma=gamma,
        robust_stability_peak=rs,
        T_peak=t_peak,
        bound=bound,
    )


#: how the certification maps :func:`certify_plant` over its plants, in order: the builtin
#: ``map`` in this process, or a pool's (``rda design`` passes one over the local cores, and
#: counts the plants as they come back)
PlantMap = Callable[..., Iterable[CornerMargins]]


def check_sampled(
    report: DesignReport,
    speeds_mps: tuple[float, ...] = CERTIFY_SPEEDS_MPS,
    latency_sweep_s: float = CAMERA_LATENCY_SWEEP_S,
    map_plants: PlantMap = map,
) -> list[CornerMargins]:
    """The lifted sampled-data loop at every Table 1 corner x ``speeds_mps``, each with the
    band controller the gateway would run at that speed. Each plant is certified on its own
    (``map_plants(certify_plant, plants, controllers, timings, sweeps)``), so any order
    preserving map gives the same list."""
    from threadpoolctl import threadpool_limits

    plants = list(table1_corners(speeds_mps))
    n = len(plants)
    controllers = [DiscreteController.of(report.band_for_speed(p.u).K_d) for p in plants]
    timing = report.timing
    # One BLAS thread: the lifted loops are small dense problems, on which OpenBLAS's threads
    # only spin. On 2 cores the default ran this 2.4 times slower (74 s against 31 s), and 2.0
    # times slower again on a pool of 2 processes, each with its threads. A pool's workers
    # start inside (forked on its first task) and keep the limit.
    with threadpool_limits(limits=1, user_api="blas"):
        return list(
            map_plants(certify_plant, plants, controllers, [timing] * n, [latency_sweep_s] * n)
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
    variant: str = DEFAULT_VARIANT,
    dt_s: float = DEFAULT_DT_S,
    progress: Callable[[str], None] | None = None,
    timing: LoopTiming | None = None,
    camera_latency_max_s: float = CAMERA_LATENCY_MAX_S,
    sampled_speeds_mps: tuple[float, ...] = CERTIFY_SPEEDS_MPS,
    map_plants: PlantMap = map,
) -> DesignReport:
    """Run the whole design for ``variant`` and certify it.

    ``timing`` is the chain the sampled-data loop is certified for (the default chain of
    :mod:`vehicle_sim.sensors` when None, at period ``dt_s``). ``map_plants``: how its
    plants are certified (:func:`check_sampled`).
    """
    say = progress or (lambda _msg: None)
    if timing is None:
        timing = LoopTiming(dt_s=dt_s)
    if variant == "leadlag":
        bands = []
        for b in LEADLAG_BANDS:
            say(
                f"lead-lag band {b.u_lo_mps:.0f}-{b.u_hi_mps:.0f} m/s, "
                f"crossover {b.crossover_rad_s:g} rad/s"
            )
            bands.append(
                design_leadlag_band(b.u_lo_mps, b.u_hi_mps, b.u_design_mps, b.crossover_rad_s, dt_s)
            )
        report = DesignReport(variant, dt_s, bands)
        r = reduced_model(NOMINAL)
        report.paper_bound = check_bound(
            paper_weights().W_m, ct.ss(r.A, r.B, r.C, 0.0), list(table1_grid(3))
        )
    elif variant == "paper":
        say("synthesising the paper's controller (nominal G_hat at 25 m/s, eq. 23 W_m)")
        bands = [design_band(15.0, 35.0, NOMINAL.u, paper_weights(), dt_s, fit=False, centre=False)]
        # The paper's claim, checked as stated: one G_hat, Table 1 including speed.
        bands[0].bound = check_bound(paper_weights().W_m, bands[0].G_hat, list(table1_grid(3)))
        report = DesignReport(variant, dt_s, bands)
    elif variant == "hinf-2026":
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
    report.timing = timing
    report.camera_latency_max_s = camera_latency_max_s
    say(
        f"certifying the sampled-data loop: {len(sampled_speeds_mps)} speeds x 16 corners, "
        f"camera latency 0..{CAMERA_LATENCY_SWEEP_S:g} s"
    )
    report.sampled = check_sampled(report, sampled_speeds_mps, map_plants=map_plants)
    return report
