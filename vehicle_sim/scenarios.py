"""Named scenarios: a driver, a road, a duration and a start position.

``rda simulate --list`` shows them. The dangerous ones (fig2, fig9, fig10) leave the road
with ``--method none``; the safe ones keep the driver's path inside ``+-y_L``.
"""

from __future__ import annotations

from dataclasses import dataclass

from rda_base.errors import ScenarioError
from rda_base.units import RAD_PER_DEG
from vehicle_model.highway import HIGHWAY
from vehicle_sim.driver import (
    ConstantStep,
    Driver,
    HoldThenCounterSteer,
    HoldThenReturn,
    LaneChange,
    ProfileDriver,
)
from vehicle_sim.road import Road, constant_curvature, straight


@dataclass(frozen=True)
class Scenario:
    name: str
    summary: str  #: one line for --list
    driver: Driver
    road: Road
    duration_s: float
    y0_m: float = 0.0  #: initial lateral offset of the car (y_cg = y_la) [m]
    dangerous: bool = True  #: does the driver's own path leave the road?


def _scenarios() -> dict[str, Scenario]:
    curve_r = 800.0
    items = [
        Scenario(
            "fig2",
            "distracted driver (Fig. 2): 1 deg for 5 s, then counter-steers -1 deg",
            HoldThenCounterSteer(1.0 * RAD_PER_DEG, 5.0, -1.0 * RAD_PER_DEG),
            straight(),
            6.0,
        ),
        Scenario(
            "fig9",
            "driver falling asleep (Fig. 9): a 0.2 deg steering step at 1 s, held",
            ConstantStep(0.2 * RAD_PER_DEG, 1.0),
            straight(),
            15.0,
        ),
        Scenario(
            "fig10",
            "Fig. 10: 0.06 deg until 9 s, then back toward the centre (-0.6 deg 2 s, +0.3 deg 2 s)",
            # The paper's plot reads ~0.1-0.2 deg, but with Table 1's car at 25 m/s 0.1 deg
            # held for 9 s puts the driver's path 8 m off the road, too far to come back in
            # 15 s. 0.06 deg leaves the road by ~0.4 m and is back inside y_L by ~11 s.
            HoldThenReturn(
                0.06 * RAD_PER_DEG, 9.0, -0.6 * RAD_PER_DEG, 2.0, 0.3 * RAD_PER_DEG, 2.0
            ),
            straight(),
            15.0,
        ),
        Scenario(
            "lane-change",
            "safe but aggressive lane change, right lane to left lane in 4 s",
            LaneChange(0.72 * RAD_PER_DEG, 2.0, 4.0),
            straight(),
            10.0,
            y0_m=HIGHWAY.lane_centre_m(0),
            dangerous=False,
        ),
        Scenario(
            "gentle-weave",
            "safe: small slow steering weave that stays well inside the lane",
            LaneChange(0.05 * RAD_PER_DEG, 1.0, 6.0),
            straight(),
            10.0,
            dangerous=False,
        ),
        Scenario(
            "curve-drift",
            f"asleep in a left curve (R={curve_r:g} m): steering frozen 20% short of the curve",
            ConstantStep(0.0, 0.0),  # replaced below with the curve's steady-state steer
            constant_curvature(curve_r),
            15.0,
        ),
    ]
    out = {s.name: s for s in items}
    # Steady-state steer for the curve: delta = (l + K_us u^2) / R; the driver gives 80 %.
    from vehicle_model.params import NOMINAL
    from vehicle_model.reduced import understeer_gradient

    need = (NOMINAL.l + understeer_gradient(NOMINAL) * NOMINAL.u**2) / curve_r
    cd = out["curve-drift"]
    out["curve-drift"] = Scenario(
        cd.name, cd.summary, ConstantStep(0.8 * need, 0.0), cd.road, cd.duration_s
    )
    return out


SCENARIOS = _scenarios()


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(
            f"unknown scenario {name!r}; expected one of: {', '.join(SCENARIOS)}"
        ) from None


def profile_scenario(driver: ProfileDriver, duration_s: float | None = None) -> Scenario:
    """A scenario from a CSV steering profile on a straight road."""
    return Scenario(
        f"csv:{driver.source}",
        driver.description,
        driver,
        straight(),
        duration_s if duration_s is not None else driver.times_s[-1],
    )
