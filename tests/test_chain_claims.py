"""The paper's claims with the camera and actuator chain as it runs, and the command inside the
actuator's authority: at all 48 corners (16 Table 1 corners x {15, 25, 35} m/s), with the
default chain (80 ms camera latency) and again with a 100 ms camera.

tests/test_paper_claims.py checks the claims with the default chain too; this adds the 100 ms
camera and the authority claim (the loop never leans on the actuator's saturation), and what
camera noise does to the exact-zero claim.
"""

from __future__ import annotations

import numpy as np
import pytest

from dbc.frames import GatewayMode
from gateway.controller import load_bank
from gateway.limits import DEFAULT_LIMITS, ROBUST_LIMITS, SteeringLimits, max_angle_rad
from gateway.modes import ModeConfig
from rda.simulation import SimResult, simulate
from tests.test_paper_claims import corner_id
from vehicle_model.params import NOMINAL, TABLE1_RANGES, VehicleParams, table1_corners
from vehicle_sim.scenarios import SCENARIOS
from vehicle_sim.sensors import DEFAULT_CHAIN, SensorChain

BANK = load_bank()
CORNERS = list(table1_corners())
LATENCIES_S = (DEFAULT_CHAIN.camera_latency_s, 0.1)
AUTHORITY_RAD = DEFAULT_CHAIN.actuator_max_angle_rad  # +-5 deg


def run(
    name: str,
    method: str,
    p: VehicleParams,
    latency_s: float,
    limits: SteeringLimits = DEFAULT_LIMITS,
    **chain: float,
) -> SimResult:
    sensors = SensorChain(camera_latency_s=latency_s, **chain)  # type: ignore[arg-type]
    res = simulate(
        SCENARIOS[name], method, params=p, bank=BANK, sensors=sensors,
        mode_config=ModeConfig(limits=limits),
    )  # fmt: skip
    assert_no_false_alarm(res)
    return res


def assert_no_false_alarm(res: SimResult) -> None:
    """Once ACTIVE, the gateway stays ACTIVE: none of its input checks (E2E, plausibility, the
    frozen-camera check of gateway/stuck_camera.py) fires on a healthy car at any corner."""
    modes = res.trace.extra["gateway_mode"]
    active = np.flatnonzero(modes == int(GatewayMode.ACTIVE))
    assert active.size, "never ACTIVE"
    left = modes[active[0]:] != int(GatewayMode.ACTIVE)
    assert not left.any(), f"left ACTIVE at t = {res.trace.t_s[active[0] + np.argmax(left)]} s"


@pytest.mark.parametrize("latency_s", LATENCIES_S)
@pytest.mark.parametrize("p", CORNERS, ids=corner_id)
def test_fig9_with_latency(p: VehicleParams, latency_s: float) -> None:
    s = run("fig9", "proposed", p, latency_s).summary
    assert not s["departed"], s["max_abs_y_cg_m"]
    assert s["correction_before_first_unsafe_rad"] == 0.0
    assert s["max_abs_correction_rad"] <= max_angle_rad(p.u) + 1e-12  # the gateway's limit


@pytest.mark.parametrize("latency_s", LATENCIES_S)
@pytest.mark.parametrize("p", CORNERS, ids=corner_id)
def test_fig10_with_latency(p: VehicleParams, latency_s: float) -> None:
    for method in ("proposed", "direct", "indirect"):
        res = run("fig10", method, p, latency_s)
        s = res.summary
        # every command inside the gateway's speed-scheduled authority (gateway/limits.py)
        assert s["max_abs_correction_rad"] <= max_angle_rad(p.u) + 1e-12, method
        if method == "indirect" and _indirect_needs_more_than_the_authority(p):
            continue  # test_indirect_leaves_the_road_where_it_needs_more_than_the_authority
        assert not s["departed"], (method, s["max_abs_y_cg_m"])
        # the law's own request stays inside the actuator's 5 deg: no leaning on saturation
        assert np.abs(res.trace.extra["delta_request_rad"]).max() < AUTHORITY_RAD, method
        if method == "proposed":
            assert s["correction_before_first_unsafe_rad"] == 0.0


@pytest.mark.parametrize("name", ["fig9", "fig10"])
@pytest.mark.parametrize("p", CORNERS, ids=corner_id)
def test_robust_limits_keep_the_proposed_law_on_the_road(name: str, p: VehicleParams) -> None:
    """The candidate limits that hold the lateral budget on every Table 1 car (ROBUST_LIMITS,
    about half the authority above 25 m/s: gateway/limits.py, "Which car"): the proposed law
    still keeps fig9 and fig10 on the road at all 48 corners, with the exact zero before the
    driver's path is unsafe, every output within those limits."""
    res = run(name, "proposed", p, DEFAULT_CHAIN.camera_latency_s, limits=ROBUST_LIMITS)
    s = res.summary
    assert not s["departed"], s["max_abs_y_cg_m"]
    assert s["correction_before_first_unsafe_rad"] == 0.0
    assert s["max_abs_correction_rad"] <= max_angle_rad(p.u, ROBUST_LIMITS) + 1e-12


def _indirect_needs_more_than_the_authority(p: VehicleParams) -> bool:
    """Table 1's most responsive cars at 35 m/s: Cf at its top, Cr at its bottom (the least
    understeer, gateway.limits.least_understeer_params)."""
    return p.u == 35.0 and p.Cf == TABLE1_RANGES["Cf"][1] and p.Cr == TABLE1_RANGES["Cr"][0]


@pytest.mark.parametrize("latency_s", LATENCIES_S)
@pytest.mark.parametrize(
    "p", [p for p in CORNERS if _indirect_needs_more_than_the_authority(p)], ids=corner_id
)
def test_indirect_leaves_the_road_where_it_needs_more_than_the_authority(
    p: VehicleParams, latency_s: float
) -> None:
    """A finding, kept as a test so it cannot change unseen: the indirect baseline (Fig. 3)
    asks for 4-6 deg at these corners, the ISO 11270 budget allows 0.54 deg at 35 m/s on the
    most responsive car, and the car leaves the road. The paper's estimators (proposed, direct)
    stay on it."""
    res = run("fig10", "indirect", p, latency_s)
    assert np.abs(res.trace.extra["delta_request_rad"]).max() > 3 * max_angle_rad(p.u)
    assert res.summary["departed"]


@pytest.mark.parametrize("latency_s", LATENCIES_S)
@pytest.mark.parametrize("p", CORNERS, ids=corner_id)
def test_safe_driver_gets_exactly_zero_with_latency(p: VehicleParams, latency_s: float) -> None:
    res = run("gentle-weave", "proposed", p, latency_s)
    assert np.abs(res.trace.y_la_desired_true_m).max() < res.summary["y_L_m"]  # the premise
    assert (res.trace.delta_correction_rad == 0.0).all()


def test_old_controller_leans_on_saturation_with_a_real_camera() -> None:
    """Why the design changed: hinf-2026 with a 60 ms camera asks for far beyond +-5 deg (the
    gateway's limits keep what goes out within 1.47 deg at 25 m/s)."""
    old = load_bank("hinf-2026")
    res = simulate(
        SCENARIOS["fig9"], "proposed", bank=old, sensors=SensorChain(camera_latency_s=0.06)
    )
    assert np.abs(res.trace.extra["delta_request_rad"]).max() > 2 * AUTHORITY_RAD
    assert res.summary["max_abs_correction_rad"] <= max_angle_rad(NOMINAL.u) + 1e-12


# ------------------------------------------------------------------------------- camera noise
# The claim with noise: the DDE's estimate is the noisy camera sample minus G_hat delta_C, so
# the correction stays exactly 0.0 for as long as every noisy sample is inside +-y_L; the first
# non-zero correction comes no earlier than the first camera sample outside. It is no longer
# tied to the driver's *true* path: near the limit, noise can start the correction before the
# true path is unsafe. A driver whose path keeps a margin of many sigmas from y_L still gets
# exactly 0.0 (here: the gentle weave, max |y_la| ~1.2 m, 2.5 m from y_L, with sigma 0.1 m).
NOISE_M = 0.1


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", ["fig10", "fig9"])
def test_with_noise_zero_until_the_camera_sample_leaves_the_safe_region(
    name: str, seed: int
) -> None:
    res = run(name, "proposed", NOMINAL, DEFAULT_CHAIN.camera_latency_s,
              camera_noise_m=NOISE_M, camera_seed=seed)  # fmt: skip
    tr, y_L = res.trace, res.summary["y_L_m"]
    outside = np.abs(tr.extra["y_la_camera_m"]) > y_L
    assert outside.any()
    first_outside = int(np.argmax(outside))
    assert np.all(tr.delta_correction_rad[:first_outside] == 0.0)
    assert not res.summary["departed"]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("p", [NOMINAL, *CORNERS[:16]], ids=corner_id)
def test_with_noise_a_driver_far_inside_still_gets_exactly_zero(
    p: VehicleParams, seed: int
) -> None:
    res = run("gentle-weave", "proposed", p, DEFAULT_CHAIN.camera_latency_s,
              camera_noise_m=NOISE_M, camera_seed=seed)  # fmt: skip
    margin = res.summary["y_L_m"] - np.abs(res.trace.y_la_desired_true_m).max()
    assert margin > 10 * NOISE_M  # the premise: many sigmas from the limit
    assert (res.trace.delta_correction_rad == 0.0).all()


def test_with_noise_near_the_limit_the_correction_can_start_early() -> None:
    """The exact-zero claim against the *true* path does not survive noise near y_L: fig10's
    driver path runs just outside y_L, so some seed starts the correction before it."""
    early = 0
    for seed in range(10):
        s = run("fig10", "proposed", NOMINAL, DEFAULT_CHAIN.camera_latency_s,
                camera_noise_m=0.2, camera_seed=seed).summary  # fmt: skip
        early += s["correction_before_first_unsafe_rad"] > 0.0
    assert early > 0
