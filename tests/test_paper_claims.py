"""The paper's claims, as the offline simulator reproduces them (Section 5)."""

from __future__ import annotations

import pytest

from gateway.controller import load_bank
from rda.simulation import simulate
from rda_base.units import RAD_PER_DEG
from vehicle_model.params import NOMINAL, VehicleParams, table1_corners
from vehicle_sim.scenarios import SCENARIOS

BANK = load_bank()
CORNERS = list(table1_corners())


def corner_id(p: VehicleParams) -> str:
    return f"m{p.m:g}-Iz{p.Iz:g}-Cf{p.Cf:g}-Cr{p.Cr:g}-u{p.u:g}"


@pytest.mark.parametrize("name", ["fig2", "fig9", "fig10", "curve-drift"])
def test_dangerous_scenarios_leave_the_road_without_control(name: str) -> None:
    assert simulate(SCENARIOS[name], "none", bank=BANK).summary["departed"]


@pytest.mark.parametrize("p", CORNERS, ids=corner_id)
def test_fig9_asleep_proposed_never_departs_anywhere_in_table1(p: VehicleParams) -> None:
    s = simulate(SCENARIOS["fig9"], "proposed", params=p, bank=BANK).summary
    assert not s["departed"], s["max_abs_y_cg_m"]
    assert s["correction_before_first_unsafe_rad"] == 0.0


@pytest.fixture(scope="module")
def fig10() -> dict[str, dict]:
    return {
        m: simulate(SCENARIOS["fig10"], m, bank=BANK).summary
        for m in ("proposed", "direct", "indirect", "none")
    }


def test_fig10_all_three_methods_stay_on_the_road(fig10: dict[str, dict]) -> None:
    assert fig10["none"]["departed"]
    for m in ("proposed", "direct", "indirect"):
        assert not fig10[m]["departed"], m


def test_fig10_proposed_does_nothing_while_the_driver_is_safe(fig10: dict[str, dict]) -> None:
    assert fig10["proposed"]["first_unsafe_s"] is not None
    assert fig10["proposed"]["correction_before_first_unsafe_rad"] == 0.0
    assert fig10["proposed"]["max_abs_correction_rad"] > 0.0  # and it does act later


def test_fig10_direct_acts_during_the_safe_phase(fig10: dict[str, dict]) -> None:
    assert fig10["direct"]["correction_before_first_unsafe_rad"] > 1e-4


def test_fig10_proposed_leaves_less_residual_than_direct() -> None:
    """Once the manoeuvre is over (the driver's last input ends at 13 s; 25 s gives the loop
    time to settle), the proposed correction has returned to zero and the direct one has not:
    its open-loop estimate G_hat delta_d carries the model error (eq. 19). At the plot's 15 s
    both are still settling (0.07 deg against 0.06 deg with the limits), which says nothing."""
    residual = {
        m: abs(
            simulate(SCENARIOS["fig10"], m, bank=BANK, duration_s=25.0).summary[
                "residual_correction_rad"
            ]
        )
        for m in ("proposed", "direct")
    }
    assert residual["proposed"] < 1e-3 * RAD_PER_DEG
    assert residual["direct"] > 10 * residual["proposed"]


@pytest.mark.parametrize("p", CORNERS, ids=corner_id)
def test_fig10_proposed_exact_zero_before_unsafe_off_nominal(p: VehicleParams) -> None:
    s = simulate(SCENARIOS["fig10"], "proposed", params=p, bank=BANK).summary
    assert s["correction_before_first_unsafe_rad"] == 0.0
    assert not s["departed"]


SAFE_CASES = [("gentle-weave", p) for p in [NOMINAL, *CORNERS]] + [("lane-change", NOMINAL)]


@pytest.mark.parametrize(
    ("name", "p"), SAFE_CASES, ids=lambda v: v if isinstance(v, str) else corner_id(v)
)
def test_safe_driver_gets_exactly_zero_correction(name: str, p: VehicleParams) -> None:
    """The lane change is safe only for the nominal car: on a light car with stiff front
    tyres at 35 m/s the same steering takes the look-ahead point past y_L."""
    res = simulate(SCENARIOS[name], "proposed", params=p, bank=BANK)
    assert abs(res.trace.y_la_desired_true_m).max() < res.summary["y_L_m"]  # the premise
    assert (res.trace.delta_correction_rad == 0.0).all()
    assert res.summary["intervention_time_s"] == 0.0


def test_nonlinear_truth_plant_also_kept_on_the_road() -> None:
    s = simulate(SCENARIOS["fig9"], "proposed", bank=BANK, plant="nonlinear").summary
    assert not s["departed"]
    assert s["correction_before_first_unsafe_rad"] == 0.0
