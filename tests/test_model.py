"""The vehicle-road model (eq. 8), its transfer function (eq. 9) and the reduced model (20-21)."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from vehicle_model.model import transfer_coefficients, vehicle_road_model
from vehicle_model.params import NOMINAL, TABLE1_RANGES, VehicleParams, table1_corners
from vehicle_model.reduced import reduced_model, understeer_gradient
from vehicle_sim.plant import LinearPlant, NonlinearPlant


def test_table1_nominal_values() -> None:
    p = NOMINAL
    assert (p.m, p.Iz, p.Cf, p.Cr, p.a, p.b, p.u, p.x_la) == (
        1300,
        3000,
        100_000,
        160_000,
        1,
        1.5,
        25,
        45,
    )
    assert TABLE1_RANGES["Cf"] == (50_000, 100_000)
    assert len(list(table1_corners())) == 16 * 3


def test_matrices_match_formulas_of_eq8() -> None:
    p = VehicleParams(m=1200, Iz=2800, Cf=70_000, Cr=120_000, u=20)
    mdl = vehicle_road_model(p)
    mu, Iu = p.m * p.u, p.Iz * p.u
    expected_A = [
        [-(p.Cr + p.Cf) / mu, (p.b * p.Cr - p.a * p.Cf) / mu - p.u, 0, 0],
        [(p.b * p.Cr - p.a * p.Cf) / Iu, -(p.b**2 * p.Cr + p.a**2 * p.Cf) / Iu, 0, 0],
        [1, p.x_la, 0, p.u],
        [0, 1, 0, 0],
    ]
    np.testing.assert_allclose(mdl.A, expected_A, rtol=1e-14)
    np.testing.assert_allclose(mdl.B.ravel(), [p.Cf / p.m, p.a * p.Cf / p.Iz, 0, 0])
    np.testing.assert_allclose(mdl.C, [[0, 0, 1, 0]])
    # psi_VR' = r - u w (eq. 7); y_la row carries the curve term (documented in model.py)
    np.testing.assert_allclose(mdl.E.ravel(), [0, 0, -p.x_la * p.u, -p.u])


@pytest.mark.parametrize("p", list(table1_corners()), ids=lambda p: f"{p.m}-{p.Cf}-{p.u}")
def test_transfer_function_eq9_matches_state_space(p: VehicleParams) -> None:
    mdl = vehicle_road_model(p)
    tf = ct.ss2tf(ct.ss(mdl.A, mdl.B, mdl.C, 0))
    num, den = np.ravel(tf.num[0][0]), np.ravel(tf.den[0][0])
    num, den = num / den[0], den / den[0]
    m, n = transfer_coefficients(p)
    # G = (m2 s^2 + m1 s + m0) / (s^2 (s^2 + n1 s + n0)): two integrators, eq. (9)
    np.testing.assert_allclose(den, np.polymul(n, [1, 0, 0]), rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(np.trim_zeros(num, "f"), m, rtol=1e-9)


@pytest.mark.parametrize("p", list(table1_corners()), ids=lambda p: f"{p.m}-{p.Cf}-{p.u}")
def test_dc_behaviour_of_full_and_reduced_models_agree(p: VehicleParams) -> None:
    """s^2 G(s) -> m0/n0 = f0 exactly: the two models have the same double-integrator gain.

    The 1/s coefficient of eq. (20) comes from balanced truncation, not from matching the
    asymptote, so it agrees only approximately."""
    m, n = transfer_coefficients(p)
    r = reduced_model(p)
    assert m[2] / n[2] == pytest.approx(r.f0, rel=1e-12)
    assert r.f0 == pytest.approx(1 / (p.l / p.u**2 + understeer_gradient(p)))
    # 1/s coefficient of G: d/ds [s^2 G] at 0 = (m1 n0 - m0 n1) / n0^2
    assert (m[1] * n[2] - m[2] * n[1]) / n[2] ** 2 == pytest.approx(
        r.f1, rel=0.25
    )  # up to ~20 % at Table 1 corners


def test_reduced_model_eq20_structure() -> None:
    r = reduced_model(NOMINAL)
    np.testing.assert_allclose(r.A, [[0, 25], [0, 0]])
    np.testing.assert_allclose(r.C, [[1, 0]])
    f0 = 1 / (2.5 / 625 + understeer_gradient(NOMINAL))
    np.testing.assert_allclose(r.B[1, 0], f0 / 25)
    simplified = reduced_model(NOMINAL, keep_mass_term=False)
    assert simplified.f1 == pytest.approx((45 + 1.5) / 25 * f0)  # eq. (21)'s simplification
    G = ct.ss(r.A, r.B, r.C, 0)
    np.testing.assert_allclose(np.ravel(ct.ss2tf(G).num[0][0])[-2:], [r.f1, r.f0], rtol=1e-12)


def test_nonlinear_plant_agrees_with_linear_for_small_angles() -> None:
    lin, nl = LinearPlant(NOMINAL, 1e-3), NonlinearPlant(NOMINAL, 1e-3)
    for plant in (lin, nl):
        plant.reset(0.0)
        for _ in range(3000):
            plant.step(np.radians(0.05), 0.0)
    assert nl.y_la_m == pytest.approx(lin.y_la_m, rel=1e-3)
    assert nl.y_cg_m == pytest.approx(lin.y_cg_m, rel=1e-3)


def test_steady_cornering_keeps_the_look_ahead_offset() -> None:
    """A car in steady-state cornering on the road's curve keeps y_la and y_cg constant.

    With the seed's E (no x_la u w term in the y_la row) y_la would drift at x_la u / R.
    """
    from vehicle_model.model import bicycle_coefficients

    R = 800.0
    w = 1 / R
    a11, a12, a21, a22, b11, b21 = bicycle_coefficients(NOMINAL)
    r = NOMINAL.u * w
    # 0 = a11 v + a12 r + b11 delta ;  0 = a21 v + a22 r + b21 delta  ->  (v, delta)
    v, delta = np.linalg.solve([[a11, b11], [a21, b21]], [-a12 * r, -a22 * r])
    assert delta == pytest.approx((NOMINAL.l + understeer_gradient(NOMINAL) * NOMINAL.u**2) / R)
    plant = LinearPlant(NOMINAL, 1e-3)
    plant.reset(0.0)
    plant.x[:] = [v, r, 0.0, -v / NOMINAL.u, 0.0]  # y_cg' = v + u psi_VR = 0
    for _ in range(10_000):
        plant.step(float(delta), w)
    assert abs(plant.y_la_m) < 1e-9 and abs(plant.y_cg_m) < 1e-9


@pytest.mark.parametrize("scenario", ["fig10", "curve-drift"])
@pytest.mark.parametrize(
    "p", [NOMINAL, *list(table1_corners())[::23]], ids=lambda p: f"Cf{p.Cf:g}-Cr{p.Cr:g}-u{p.u:g}"
)
def test_a_lifted_period_is_the_plant_stepped_at_1_khz(scenario: str, p: VehicleParams) -> None:
    """The simulator's linear plants advance a period in closed form (PeriodMaps); that is
    the same ZOH stepped ``sub`` times: states and the 1 kHz peak of |y_cg| agree to rounding,
    with a correction held over each period and the road's curvature inside it."""
    from vehicle_sim.scenarios import get_scenario
    from vehicle_sim.simulator import VehicleSimulator

    sim = VehicleSimulator(get_scenario(scenario), p, 0.01)
    truth, shadow = LinearPlant(p, 1e-3), LinearPlant(p, 1e-3)
    y0 = get_scenario(scenario).y0_m
    truth.reset(y0)
    shadow.reset(y0)
    peak = abs(truth.y_cg_m)
    rng = np.random.default_rng(3)
    for _ in range(300):
        command = float(rng.normal(0.0, 0.01))
        t = sim.t_s + np.arange(sim.sub) * 1e-3
        delta_d, w = sim.scenario.driver(t), sim.scenario.road.curvature_at(t)
        dc = sim.advance(command).delta_applied_rad
        for i in range(sim.sub):
            truth.step(float(delta_d[i]) + dc, float(w[i]))
            shadow.step(float(delta_d[i]), float(w[i]))
            peak = max(peak, abs(truth.y_cg_m))
        np.testing.assert_allclose(sim.car.x, truth.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sim.shadow.x, shadow.x, rtol=1e-12, atol=1e-12)
    assert abs(sim.max_abs_y_cg_m - peak) <= 1e-12 * peak
    assert np.any(w != 0.0) == (scenario == "curve-drift")
