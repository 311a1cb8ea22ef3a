"""The sampled-data certificate describes the loop the simulator runs.

``controller_design.sampled_loop`` certifies the controller bank with its *own* model of the
loop: the eq. (8) plant ZOH at the 10 ms gateway period, the 25 Hz camera with its latency and
hold, the actuator's latency, the band controller (``monodromy``: the map over one camera
period). ``rda design`` reports its spectral radius, gain margin and latency limit per plant.
The simulator (``rda.simulation.simulate``) runs the gateway's real code (inputs, DDE, law,
mode machine, limits) against a 1 kHz bicycle model with the sensor chain of
``vehicle_sim.sensors``. None of those figures means anything for the simulator unless the two
are the same loop. This module fails when they are not: an off-by-one period in the camera's
latency, the actuator's latency counted twice, a hold in the wrong place, on either side. (Both
sides run the packaged bank here; tests/test_design.py keeps it the design's.)

The regime: the ``proposed`` law with a driver who holds a steering step (fig9's "falling
asleep"), so that the DDE's estimate of the driver's path leaves ``+-y_L`` and stays out
(it only grows): the reference is then the constant border and the loop is linear and closed
(``e = y_L - y_la,held``), exactly the loop the certificate linearises. The gateway's lateral
budget and the actuator's slew cap are lifted out of the way (they are not part of the
certificate; the 5 deg authority stays, and an unstable run is only read before it nears it),
the controller's gain is scaled by ``k`` in the bank the gateway loads (``C`` and ``D``, as the
certificate's ``gain`` does), and every record first asserts that the run stayed in that regime
(ACTIVE, no output limited, the DDE's estimate outside the band).

In that regime the simulator's correction, sampled once per camera period, is a sum of the
lifted loop's modes ``z_i^n`` plus a constant (the driver's constant step). The matrix pencil
of its differences recovers the ``z_i`` from the simulation alone (the dominant three to 1e-7
or better today); they are compared with the eigenvalues of the certificate's ``monodromy``.
One period more of camera or actuator latency moves those poles by 3e-4 to 1e-2 (and the gain
margin by ~0.6 dB, 7 %); the tolerance, ``POLE_TOL``, is 5e-5.

The plants: the worst gain margin and the worst damping ``rda design --json`` names (both at
35 m/s) and its worst delay margin (19 m/s, the 15-20 m/s band).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from controller_design.sampled_loop import (
    DiscreteController,
    LoopTiming,
    gain_margin_db,
    monodromy,
    spectral_radius,
)
from dbc.frames import GatewayMode
from gateway.controller import ControllerBank, StateSpaceMatrices, load_bank
from gateway.limits import DEFAULT_LIMITS
from gateway.modes import ModeConfig
from rda.simulation import SimResult, simulate
from rda_base.units import RAD_PER_DEG
from vehicle_model.highway import HIGHWAY
from vehicle_model.params import NOMINAL, VehicleParams
from vehicle_sim.driver import ConstantStep
from vehicle_sim.road import straight
from vehicle_sim.scenarios import Scenario
from vehicle_sim.sensors import DEFAULT_CHAIN

BANK = load_bank()
#: the loop the certificate is computed for (what ``rda design`` uses)
TIMING = LoopTiming(dt_s=BANK.dt_s)
#: the rate cap out of the way, on the car's actuator (its range's top) and in the gateway
FAST_RATE_RAD_S = 10.0
#: the simulator's chain, its default timing; only the actuator's slew cap lifted (its 5 deg
#: authority stays: the gateway finds an actuator beyond it implausible anyway)
CHAIN = dataclasses.replace(DEFAULT_CHAIN, actuator_max_rate_rad_s=FAST_RATE_RAD_S)
#: the gateway's lateral budget out of the way (as benchmarks/curve_drift_limits.py lifts it)
LIFTED = ModeConfig(
    limits=dataclasses.replace(
        DEFAULT_LIMITS,
        max_lateral_accel_mps2=1e3,
        max_lateral_jerk_mps3=1e3,
        actuator_max_rate_rad_s=FAST_RATE_RAD_S,
    )
)
#: rda design --json (leadlag bank): worst gain margin (8.11 dB), worst damping (0.30),
#: worst delay margin (0.279 s)
PLANTS = {
    "gain-margin-worst": NOMINAL.replace(m=1100.0, Iz=2550.0, Cf=100000.0, Cr=80000.0, u=35.0),
    "damping-worst": NOMINAL.replace(m=1500.0, Iz=2550.0, Cf=50000.0, Cr=80000.0, u=35.0),
    "delay-margin-worst": NOMINAL.replace(m=1100.0, Iz=3450.0, Cf=100000.0, Cr=80000.0, u=19.0),
}
POLE_TOL = 5e-5  #: |z_sim - z_cert| per camera period
#: the driver: a held step from t = 0, the car starting just outside the band: the law acts as
#: soon as the gateway is ACTIVE (0.2 s), with a small first error, so that an unstable loop
#: takes seconds to reach the actuator's 5 deg
DRIVER_STEP_RAD = 0.05 * RAD_PER_DEG
START_OUTSIDE_M = 0.01
SETTLE_S = 1.0  #: from the law's first correction to the first sample (fast modes die out)
WINDOW_S = 8.0  #: at most this long a record per run
MARGIN_S = 0.3  #: cut before the first period out of the linear regime (an unstable run)


def controller(p: VehicleParams) -> DiscreteController:
    """The packaged band controller the gateway runs at ``p.u``."""
    d = BANK.bands[int(BANK.band_index(p.u))].discrete
    return DiscreteController(d.A, d.B, d.C, d.D)


def scaled_bank(k: float) -> ControllerBank:
    bands = tuple(
        dataclasses.replace(
            b,
            discrete=StateSpaceMatrices(
                b.discrete.A, b.discrete.B, k * b.discrete.C, k * b.discrete.D
            ),
        )
        for b in BANK.bands
    )
    return dataclasses.replace(BANK, bands=bands)


def certified_poles(
    p: VehicleParams, k: float, timing: LoopTiming = TIMING
) -> NDArray[np.complex128]:
    z = np.linalg.eigvals(monodromy(p, controller(p), timing, gain=k))
    return np.asarray(z, dtype=np.complex128)


def certified_stable(p: VehicleParams, k: float, timing: LoopTiming) -> bool:
    return spectral_radius(monodromy(p, controller(p), timing, gain=k)) < 1.0


def gain_margin(p: VehicleParams) -> float:
    return float(10.0 ** (gain_margin_db(p, controller(p), TIMING) / 20.0))


def run(p: VehicleParams, k: float, camera_latency_s: float | None = None) -> SimResult:
    chain = CHAIN
    if camera_latency_s is not None:
        chain = dataclasses.replace(chain, camera_latency_s=camera_latency_s)
    scenario = Scenario(
        "cert",
        "held steering step, outside the band",
        ConstantStep(DRIVER_STEP_RAD, 0.0),
        straight(),
        10.0,
        y0_m=HIGHWAY.safe_limit_m + START_OUTSIDE_M,
    )
    return simulate(
        scenario, "proposed", params=p, bank=scaled_bank(k), sensors=chain, mode_config=LIFTED
    )


def linear_record(res: SimResult) -> NDArray[np.float64]:
    """The correction once per camera period while the loop is linear and closed; asserts the
    regime (ACTIVE, nothing limited, the DDE's estimate outside the band)."""
    tr = res.trace
    dc = tr.delta_correction_rad
    on = int(np.argmax(dc != 0.0))
    assert dc[on] != 0.0, "the law never acted: the driver's path did not leave the band"
    mode = tr.extra["gateway_mode"]
    linear = (
        (mode == float(GatewayMode.ACTIVE))
        & (tr.extra["delta_request_rad"] == dc)
        & (np.abs(tr.y_la_desired_est_m) > HIGHWAY.safe_limit_m)
    )
    out = on + int(np.argmax(~linear[on:])) if not linear[on:].all() else len(dc)
    every = TIMING.camera_every
    start = on + round(SETTLE_S / TIMING.dt_s)
    stop = min(out - round(MARGIN_S / TIMING.dt_s), start + round(WINDOW_S / TIMING.dt_s))
    assert stop - start >= 2.0 / TIMING.dt_s, (
        f"only {(stop - start) * TIMING.dt_s:.2f} s of linear loop"
    )
    return np.asarray(dc[start:stop:every], dtype=float)


def pencil_poles(x: NDArray[np.float64], tol: float = 1e-10) -> NDArray[np.complex128]:
    """The modes ``z_i`` of ``x_n = c + sum a_i z_i^n`` (noise free), from the matrix pencil
    of its differences, largest first; the model order is the Hankel matrix's numerical rank."""
    d = np.diff(x)
    P = len(d) // 2
    Y = np.array([d[i : i + P + 1] for i in range(len(d) - P)])
    _, s, Vh = np.linalg.svd(Y, full_matrices=False)
    order = int(np.sum(s > tol * s[0]))
    V = Vh[:order].T
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:])
    return np.asarray(z[np.argsort(-np.abs(z))], dtype=np.complex128)


def assert_same_poles(sim: NDArray[np.complex128], cert: NDArray[np.complex128], what: str) -> None:
    """The simulated loop's dominant poles (the three largest: the slowest modes, the ones that
    decide stability and the envelope) are the certificate's, and so is its spectral radius.
    (The weaker modes are identified too, less precisely: 1e-6 to 1e-3.)"""
    assert len(sim) >= 3, f"{what}: only {len(sim)} modes identified"
    T = TIMING.camera_period_s
    for z in sim[:3]:
        nearest = cert[np.argmin(np.abs(cert - z))]
        assert abs(z - nearest) < POLE_TOL, (
            f"{what}: the simulated loop has a pole {abs(z):.6f} per camera period at "
            f"{np.angle(z) / T:+.4f} rad/s; the certificate's nearest is {abs(nearest):.6f} at "
            f"{np.angle(nearest) / T:+.4f} rad/s"
        )
    rho_sim, rho_cert = float(np.abs(sim[0])), spectral_radius_of(cert)
    assert abs(rho_sim - rho_cert) < POLE_TOL, (
        f"{what}: rho simulated {rho_sim:.6f}, certified {rho_cert:.6f}"
    )


def spectral_radius_of(z: NDArray[np.complex128]) -> float:
    return float(np.max(np.abs(z)))


def growth_per_period(x: NDArray[np.float64]) -> float:
    """Plain envelope measure, no model: the ratio of the peak |change| of the correction over
    the record's last second to its first, per camera period."""
    d = np.abs(np.diff(x))
    n = round(1.0 / TIMING.camera_period_s)
    return float((d[-n:].max() / d[:n].max()) ** (1.0 / (len(d) - n)))


@pytest.mark.parametrize("name", list(PLANTS))
def test_simulated_loop_has_the_certified_poles_and_gain_margin(name: str) -> None:
    """At k = 1, 0.8 g_m and 1.25 g_m (g_m: the certificate's gain margin at this plant) the
    simulated loop's modes are the certificate's, its decay per camera period is the
    certificate's spectral radius, and it decays below the margin and grows above it."""
    p = PLANTS[name]
    g_m = gain_margin(p)
    assert 1.5 < g_m < 5.0, f"{name}: gain margin {g_m:.3f}; the plants were chosen for 2.5-4"
    for factor, stable in ((None, True), (0.8, True), (1.25, False)):
        k = 1.0 if factor is None else factor * g_m
        x = linear_record(run(p, k))
        cert = certified_poles(p, k)
        what = f"{name}, gain {k:.3f} ({'1' if factor is None else f'{factor} g_m'})"
        assert_same_poles(pencil_poles(x), cert, what)
        assert (spectral_radius_of(cert) < 1.0) is stable
        g = growth_per_period(x)
        assert (g < 1.0) is stable, f"{what}: envelope ratio {g:.4f} per camera period"


def test_the_gain_margin_is_sharp_in_the_simulator() -> None:
    """5 % either side of the certified gain margin at the worst plant: decays below, grows
    above (one period of latency moves the margin by ~7 %)."""
    p = PLANTS["gain-margin-worst"]
    g_m = gain_margin(p)
    for factor, stable in ((0.95, True), (1.05, False)):
        rho = float(np.abs(pencil_poles(linear_record(run(p, factor * g_m)))[0]))
        assert (rho < 1.0) is stable, f"{factor} g_m: simulated rho {rho:.5f}"


def test_camera_latency_limit_is_the_simulators() -> None:
    """The certificate's latency figures, in the simulator at the worst gain-margin plant: stable
    with the nominal gain at 100 ms (the certified maximum) and at 250 ms (the sweep's and the
    simulator's top), with the certified poles; and with the gain raised to 2.2, where the
    certificate's own latency limit falls inside the simulator's range, stable at that limit and
    unstable one period beyond it."""
    p = PLANTS["gain-margin-worst"]
    for latency in (0.10, 0.25):
        z = pencil_poles(linear_record(run(p, 1.0, latency)))
        assert_same_poles(
            z, certified_poles(p, 1.0, TIMING.with_camera_latency(latency)), f"{latency} s"
        )
        assert bool(abs(z[0]) < 1.0), f"{latency} s: simulated rho {abs(z[0]):.5f}"

    k = 2.2
    dt = TIMING.dt_s
    last_ok = next(  # the certificate's largest stable latency at this gain, in periods
        n for n in range(26) if not certified_stable(p, k, TIMING.with_camera_latency((n + 1) * dt))
    )
    assert last_ok * dt < 0.25, "the certificate's limit must fall inside the simulator's range"
    for n, stable in ((last_ok, True), (last_ok + 1, False)):
        latency = round(n * dt, 10)
        z = pencil_poles(linear_record(run(p, k, latency)))
        assert_same_poles(
            z, certified_poles(p, k, TIMING.with_camera_latency(latency)), f"gain {k}, {latency} s"
        )
        assert bool(abs(z[0]) < 1.0) is stable, (
            f"gain {k}, {latency} s: simulated rho {abs(z[0]):.5f}"
        )
